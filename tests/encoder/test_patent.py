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
    rig = dataclasses.replace(preset("patent-dual"), rated_speed_deg_s=100.0, rated_accel_deg_s2=400.0)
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
