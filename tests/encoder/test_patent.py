"""The patent's method on its own (gridvision.encoder.patent): closed forms against exact node
positions, and a tracked run with every least-squares routine disabled."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.encoder import extract, patent, solvers
from gridvision.encoder.tracking import RecoverConfig, Tracker
from gridvision.motion.trajectory import random_cone, table2
from gridvision.render import RigRenderer
from gridvision.rig.spec import Window, preset

from tolerances import NOISE_FREE_MAX_DEG, ROUNDTRIP_RAD


def _exact_nodes(rig, cam, R, half=3):
    """Nodes around the optical centre projected exactly (no image): the forward model."""
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    p = R.T @ cam.q_stator
    a, b = np.arctan2(np.hypot(p[1], p[2]), p[0]), np.arctan2(p[2], p[1])
    k0, j0 = int(np.floor(a / da)), int(np.floor(b / db))
    ks, js = np.meshgrid(np.arange(k0 - half, k0 + half + 1), np.arange(j0 - half, j0 + half + 1), indexing="ij")
    ks, js = ks.ravel(), js.ravel()
    keep = (ks >= 1) & (ks <= g.n_alpha_lines)
    ks, js = ks[keep], js[keep]
    d_rotor = np.stack([np.cos(ks * da), np.sin(ks * da) * np.cos(js * db), np.sin(ks * da) * np.sin(js * db)], 1)
    uv, _ = cam.project(d_rotor @ R.T * rig.radius_mm)
    inside = (uv[:, 0] > 0) & (uv[:, 0] < cam.width_px - 1) & (uv[:, 1] > 0) & (uv[:, 1] < cam.height_px - 1)
    return extract.Nodes(uv[inside], ks[inside], js[inside] % g.n_beta_lines, np.full(inside.sum(), 0.02))


def test_closed_forms_recover_the_pose_from_exact_nodes_even_from_a_rough_prediction():
    rig = preset("patent-dual")
    cams = {c.name: c for c in rig.cameras}
    rng = np.random.default_rng(4)
    for R in random_cone(40, 40.0, seed=8).R_stator_from_rotor:
        nodes = {n: _exact_nodes(rig, c, R) for n, c in cams.items()}
        # the prediction is off by a fraction of a cell: the element, the side of the
        # beta-line and the new element come from the nodes, not from it
        R_pred = Rotation.from_rotvec(rng.normal(0, np.deg2rad(0.4), 3)).as_matrix() @ R
        sol = patent.solve(rig, cams, nodes, {}, R_pred, bias_px=0.06, k_sigma=5.0)
        assert sol.R_stator_from_rotor is not None, sol.reason
        err = (Rotation.from_matrix(sol.R_stator_from_rotor) * Rotation.from_matrix(R).inv()).magnitude()
        assert err < 1e4 * ROUNDTRIP_RAD  # exact inputs: exact pose (closed forms, float64)
        assert sol.spin_disagreement_rad < 1e4 * ROUNDTRIP_RAD
        assert np.isfinite(sol.protection_rad) and sol.protection_rad > 0


def test_a_sensor_off_the_patent_placement_is_refused_with_the_reason():
    rig = preset("patent-dual")
    s = tuple(dataclasses.replace(x, roll_deg=10.0) for x in rig.sensors)
    rig = dataclasses.replace(rig, sensors=s)
    cams = {c.name: c for c in rig.cameras}
    R = np.eye(3)
    sol = patent.solve(rig, cams, {n: _exact_nodes(rig, c, R) for n, c in cams.items()}, {}, R, 0.06, 5.0)
    assert sol.R_stator_from_rotor is None and "XY-plane" in sol.reason


@pytest.fixture
def no_least_squares(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("a least-squares routine was called")

    monkeypatch.setattr(solvers, "fit_rotation", refuse)
    monkeypatch.setattr(solvers, "wahba", refuse)


def test_the_patent_solver_tracks_table2_with_no_least_squares_step(no_least_squares):
    from gridvision.io.fields import with_interlaced

    # declared progressive: the judge's combing test fits each field by least squares, and the
    # renders are one exposure each
    rig = dataclasses.replace(
        with_interlaced(preset("patent-dual"), "progressive"), rated_speed_deg_s=100.0, rated_accel_deg_s2=400.0
    )
    traj = table2(("XYz",), frame_rate_hz=30.0)
    r = RigRenderer(rig)
    w0 = Rotation.from_matrix(traj.R_stator_from_rotor[1] @ traj.R_stator_from_rotor[0].T).as_rotvec() / (
        traj.t_s[1] - traj.t_s[0]
    )
    trk = Tracker(
        rig, RecoverConfig(solver="patent", window="full"), init_R=traj.R_stator_from_rotor[0], init_w_rad_s=w0
    )
    worst = 0.0
    for i in range(0, min(len(traj), 90)):  # consecutive frames: 30 fps
        frames = {k: (v, Window.full(192, 165)) for k, v in r.render(traj.R_stator_from_rotor[i], i).items()}
        est = trk.step(frames, traj.t_s[i])
        assert est.status == "ok" and est.solver == "patent", (i, est.reason)
        err = np.rad2deg(
            (
                Rotation.from_matrix(est.R_stator_from_rotor) * Rotation.from_matrix(traj.R_stator_from_rotor[i]).inv()
            ).magnitude()
        )
        assert err <= est.protection_deg
        worst = max(worst, err)
    assert worst < NOISE_FREE_MAX_DEG


def test_the_fixture_really_blocks_least_squares(no_least_squares):
    # the guard of the test above: the least-squares solver does call what is blocked
    rig = preset("patent-dual")
    r = RigRenderer(rig)
    frames = {k: (v, Window.full(192, 165)) for k, v in r.render(np.eye(3)).items()}
    with pytest.raises(AssertionError, match="least-squares"):
        Tracker(rig, RecoverConfig(solver="lsq"), init_R=np.eye(3)).step(frames, 0.0)


def test_the_side_of_the_beta_line_is_read_with_margin_or_cannot_matter():
    """Why no row names the ``side`` symmetry: the patent's side choice (FIG. 2E, eq. 19) is
    read off the farther of the two beta-lines around the optical centre, so on random poses
    the centre lies well off that line in the image (hundreds of node sigmas); and where it is
    close (only the near line found), reading the side wrong moves beta_Q by twice its angular
    distance from the line, an error that vanishes with the distance -- never one beta cell."""
    rig = preset("patent-dual")
    cams = {c.name: c for c in rig.cameras}
    margins = []
    for R in random_cone(60, 40.0, seed=21).R_stator_from_rotor:
        for name, cam in cams.items():
            nd = _exact_nodes(rig, cam, R)
            got = patent._pick_b1_b3(rig, cam, nd, R)
            assert got is not None
            i1, i3, k1, jj, side = got
            b1, b3 = nd.uv_px[i1], nd.uv_px[i3]
            c = np.array([cam.cx_px, cam.cy_px])
            t = (b3 - b1) / np.linalg.norm(b3 - b1)
            margins.append(abs(t[0] * (c - b1)[1] - t[1] * (c - b1)[0]))  # centre's distance from the line, px
            # the side read is the true one: the centre's true beta against the line's (independent geometry)
            p = R.T @ cam.q_stator
            beta_c = np.arctan2(p[2], p[1])
            db = np.deg2rad(rig.grid.d_beta_deg)
            d = (beta_c - jj * db + np.pi) % (2 * np.pi) - np.pi
            assert np.sign(-side) == np.sign(d), (name, d, side)
    # a node sits to about 0.02-0.05 px (docs/protection.md): the margin is hundreds of sigmas
    assert min(margins) > 10.0, min(margins)  # measured: 15.2 px at least, median 26
    # near the line the side does not matter: flipping it moves beta_Q by 2 dbeta, dbeta -> 0
    da = np.deg2rad(rig.grid.d_alpha_deg)
    aQ = 10.3 * da
    for dbeta in (1e-3, 1e-4, 1e-5):
        xi = []
        for ab in (10 * da, 11 * da):  # nodes b1, b3 on the beta-line 0; Q dbeta off it
            q = np.array([np.cos(aQ), np.sin(aQ) * np.cos(dbeta), np.sin(aQ) * np.sin(dbeta)])
            b = np.array([np.cos(ab), np.sin(ab), 0.0])
            xi.append(np.arccos(q @ b))
        _, b_plus = solvers.patent_alpha_beta_of_centre(10 * da, 11 * da, xi[0], xi[1], 0.0, +1.0)
        _, b_minus = solvers.patent_alpha_beta_of_centre(10 * da, 11 * da, xi[0], xi[1], 0.0, -1.0)
        assert abs(b_plus - b_minus) == pytest.approx(2 * dbeta, rel=1e-3, abs=1e-7)
