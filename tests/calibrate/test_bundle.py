"""calibrate.bundle piece by piece, fast: the parameter vector and the rig, the line residual,
thinning and frame subsets, the adjustment's helpers (priors, gauge rows, the grouped Jacobian,
the Huber cost, the damped step, the posterior) against dense or hand computations, the
adjustment on small synthetic recordings, and associate / calibrate on a few rendered frames.
The end-to-end figures of a full calibration are tests/calibrate/test_calibrate.py's."""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.calibrate import bundle as B
from gridvision.calibrate.bundle import PARAMETERS, PRIOR_SIGMA, Association
from gridvision.core.conventions import rotor_alpha_beta_from_direction
from gridvision.motion.trajectory import wander
from gridvision.rig.camera import Camera
from gridvision.rig.spec import BlurSpec, NoiseSpec, preset

NOMINAL = preset("patent-dual")
TRUE = dataclasses.replace(preset("patent-dual-misbuilt"), noise=NoiseSpec(), blur=BlurSpec())
MMPP = 0.1  # surface mm per px in the synthetic associations


def _direction(a, b):
    return np.stack([np.cos(a), np.sin(a) * np.cos(b), np.sin(a) * np.sin(b)], -1)


def _synthetic(rig, R_frames, per_line=3, seed=0, start=None):
    """Points exactly on the grid's lines where ``rig``'s cameras image them (Camera.project)
    at the poses ``R_frames``, each with its line: independent of the bundle's residual code."""
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    rng = np.random.default_rng(seed)
    cols = {k: [] for k in ("frame", "sensor", "uv", "family", "index")}
    for f, R in enumerate(R_frames):
        for s, cam in enumerate(rig.cameras):
            a0, b0 = rotor_alpha_beta_from_direction(R.T @ cam.q_stator)
            for fam in (0, 1):
                for k in range(-3, 4):
                    t = rng.uniform(-0.3, 0.3, per_line)
                    if fam == 0:
                        idx = int(np.round(a0 / da)) + k
                        a, b = np.full(per_line, idx * da), b0 + t / np.sin(idx * da)
                    else:
                        idx = (int(np.round(b0 / db)) + k) % g.n_beta_lines
                        a, b = a0 + t, np.full(per_line, idx * db)
                    p = rig.radius_mm * _direction(a, b) @ R.T
                    vis = cam.visible(p)
                    n = int(vis.sum())
                    cols["frame"].append(np.full(n, f))
                    cols["sensor"].append(np.full(n, s))
                    cols["uv"].append(cam.project(p[vis])[0])
                    cols["family"].append(np.full(n, fam))
                    cols["index"].append(np.full(n, idx))
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    m = len(R_frames)
    return Association(
        cat["frame"],
        cat["sensor"],
        cat["uv"].reshape(-1, 2),
        cat["family"],
        cat["index"],
        np.full(len(cat["frame"]), MMPP),
        np.asarray(R_frames if start is None else start),
        np.arange(m),
        np.zeros(m),
    )


def _poses(n, seed=5):
    return wander(duration_s=2.0, frame_rate_hz=n / 2.0, tilt_deg=30.0, spin_deg=90.0, seed=seed).R_stator_from_rotor


def _x(rig):
    return np.stack([B._sensor_params(c) for c in rig.cameras])


# --------------------------------------------------------------------------- parameters <-> rig


def test_the_parameter_vector_of_a_sensor_and_back():
    s = dataclasses.replace(
        NOMINAL.sensors[1],
        mount_rotation_deg=(0.5, -1.0, 2.0),
        mount_offset_mm=(0.1, 0.2, -0.3),
        focal_px=(590.0, 505.0),
        principal_point_px=(96.0, 81.0),
        distortion=(-0.1, 0.02, 0.001),
    )
    cam = Camera(s, NOMINAL.radius_mm)
    want = [0.5, -1.0, 2.0, 0.1, 0.2, -0.3, 590.0, 505.0, 96.0, 81.0, -0.1, 0.02, 0.001, 0.0, 0.0]
    np.testing.assert_array_equal(B._sensor_params(cam), want)
    # fisheye: four coefficients, the vector's last slot zero
    fe = Camera(dataclasses.replace(s, lens="fisheye", distortion=(0.01, 0.02, 0.03, 0.04)), NOMINAL.radius_mm)
    np.testing.assert_array_equal(B._sensor_params(fe)[10:], [0.01, 0.02, 0.03, 0.04, 0.0])
    x = np.arange(1.0, 16.0) / 10
    back = B._with_params(fe.spec, x)
    assert back.mount_rotation_deg == (0.1, 0.2, 0.3) and back.mount_offset_mm == (0.4, 0.5, 0.6)
    assert back.focal_px == (0.7, 0.8) and back.principal_point_px == (0.9, 1.0)
    assert back.distortion == (1.1, 1.2, 1.3, 1.4)
    assert all(type(v) is float for v in (*back.mount_rotation_deg, *back.focal_px, *back.distortion))
    assert B._with_params(s, x).distortion == (1.1, 1.2, 1.3, 1.4, 1.5)
    # calibrated_rig replaces the named sensors only
    x2 = B._sensor_params(cam)
    rig = B.calibrated_rig(NOMINAL, {"Q2": x2})
    assert rig.sensors[0] == NOMINAL.sensors[0]
    np.testing.assert_allclose(B._sensor_params(rig.camera("Q2")), x2)
    assert rig.grid == NOMINAL.grid and rig.radius_mm == NOMINAL.radius_mm


def test_free_mask_fixes_the_named_parameters_and_the_fisheye_k3_slot():
    rig = dataclasses.replace(
        NOMINAL, sensors=(NOMINAL.sensors[0], dataclasses.replace(NOMINAL.sensors[1], lens="fisheye"))
    )
    m = B._free_mask(rig, ("fx", "k3"))
    assert m.shape == (2, 15) and m.dtype == bool
    want = np.ones((2, 15), bool)
    want[:, PARAMETERS.index("fx")] = False
    want[:, 14] = False
    np.testing.assert_array_equal(m, want)
    m = B._free_mask(rig, ())
    assert m[0].all() and m[1, :14].all() and not m[1, 14]


# --------------------------------------------------------------------------- residuals


def test_line_residual_is_the_surface_distance_from_the_line_over_mm_per_px():
    g = NOMINAL.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    R = NOMINAL.radius_mm
    e = np.array([1e-3, -2e-3, 5e-4, -1e-3])
    a = np.array([3 * da + e[0], 5 * da + e[1], 4 * da, 2 * da])
    # beta-lines: line 7 off by e[2]; line 0 reached from just below 2 pi (wrapped: -1e-3)
    b = np.array([0.4, 1.1, 7 * db + e[2], 2 * np.pi + e[3]])
    fam = np.array([0, 0, 1, 1])
    idx = np.array([3, 5, 7, 0])
    mmpp = np.array([0.1, 0.2, 0.05, 0.1])
    want = np.array([R * e[0] / 0.1, R * e[1] / 0.2, R * np.sin(a[2]) * e[2] / 0.05, R * np.sin(a[3]) * e[3] / 0.1])
    got = B._line_residuals_px(_direction(a, b), fam, idx, mmpp, g, R)
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-9)


def test_point_residuals_vanish_for_the_rig_that_made_the_points_and_move_with_its_sensor():
    R = _poses(3)
    assoc = _synthetic(TRUE, R)
    x = _x(TRUE)
    r = B._point_residuals(TRUE, assoc, x, assoc.R_stator_from_rotor)
    assert r.shape == (len(assoc),) and np.abs(r).max() < 1e-9
    np.testing.assert_allclose(B._residuals_for(TRUE, assoc), r, atol=1e-12)
    assert np.sqrt(np.mean(B._residuals_for(NOMINAL, assoc) ** 2)) > 0.5  # the nominal rig is off
    # a principal point moved on sensor 0 moves sensor 0's residuals only
    x2 = x.copy()
    x2[0, 8] += 1.0
    r2 = B._point_residuals(TRUE, assoc, x2, assoc.R_stator_from_rotor)
    s0 = assoc.sensor == 0
    assert np.abs(r2[s0]).max() > 0.1 and np.abs(r2[~s0]).max() < 1e-9
    # a sensor with no points: zero residuals, no error
    only1 = dataclasses.replace(assoc, sensor=np.ones(len(assoc), int))
    r1 = B._point_residuals(TRUE, only1, x, assoc.R_stator_from_rotor)
    assert np.isfinite(r1).all() and np.abs(r1[s0]).max() > 0.1  # sensor 0's points seen through camera 1


# --------------------------------------------------------------------------- thinning and subsets


def _counted(groups, m=None):
    """An association with ``n`` points for each (frame, sensor, n) of ``groups``; uv[:, 0] is
    each point's own number, so that every array can be checked to stay aligned."""
    fr, se = [], []
    for f, s, n in groups:
        fr += [f] * n
        se += [s] * n
    n = len(fr)
    m = m or max(fr) + 1
    k = np.arange(n, dtype=float)
    return Association(
        np.array(fr),
        np.array(se),
        np.stack([k, -k], 1),
        k.astype(int) % 2,
        k.astype(int) + 100,
        k + 0.5,
        np.repeat(np.eye(3)[None], m, 0) * np.arange(1, m + 1)[:, None, None],
        np.arange(m) + 10,
        np.arange(m) / 10,
    )


def _aligned(a):
    k = a.uv_px[:, 0]
    assert np.array_equal(a.uv_px[:, 1], -k) and np.array_equal(a.family, k.astype(int) % 2)
    assert np.array_equal(a.index, k.astype(int) + 100) and np.array_equal(a.mm_per_px, k + 0.5)


def test_thin_keeps_at_most_so_many_points_per_sensor_and_frame():
    a = _counted([(0, 0, 10), (0, 1, 3), (1, 0, 7), (1, 1, 5), (2, 1, 6)])
    t = B.thin(a, per_sensor_frame=5, seed=1)
    counts = {
        (f, s): int(((t.frame == f) & (t.sensor == s)).sum()) for f, s in [(0, 0), (0, 1), (1, 0), (1, 1), (2, 1)]
    }
    assert counts == {(0, 0): 5, (0, 1): 3, (1, 0): 5, (1, 1): 5, (2, 1): 5}
    _aligned(t)
    k = t.uv_px[:, 0].astype(int)
    assert np.all(np.diff(k) > 0)  # the kept points, in their order
    np.testing.assert_array_equal(t.frame, a.frame[k])
    np.testing.assert_array_equal(t.sensor, a.sensor[k])
    assert t.R_stator_from_rotor is a.R_stator_from_rotor  # frames untouched
    # a fixed random choice: the same seed the same points, another seed others
    np.testing.assert_array_equal(B.thin(a, 5, seed=1).uv_px, t.uv_px)
    assert not np.array_equal(B.thin(a, 5, seed=2).uv_px, t.uv_px)
    # the default: 48 per sensor and frame
    big = _counted([(0, 0, 60), (0, 1, 48), (1, 0, 47)])
    d = B.thin(big)
    assert [int(((d.frame == f) & (d.sensor == s)).sum()) for f, s in [(0, 0), (0, 1), (1, 0)]] == [48, 48, 47]
    # no two (frame, sensor) pairs share a group, however many frames
    many = _counted([(0, 63, 4), (1, 0, 4), (0, 1, 4), (64, 0, 4)])
    assert len(B.thin(many, 4)) == 16
    # the default seed is 0
    np.testing.assert_array_equal(B.thin(a, 5).uv_px, B.thin(a, 5, seed=0).uv_px)


def test_thin_keeps_every_point_of_the_whole_frames():
    """The home frame's points alone fix the stator frame: ``whole`` frames are not thinned, the
    others are as without it (the same seeded choice)."""
    a = _counted([(0, 0, 10), (0, 1, 8), (1, 0, 9), (2, 1, 7)])
    t = B.thin(a, per_sensor_frame=3, seed=1, whole=(0,))
    _aligned(t)
    k = t.uv_px[:, 0].astype(int)
    assert np.all(np.diff(k) > 0)  # the kept points, in their order
    np.testing.assert_array_equal(k[t.frame == 0], np.flatnonzero(a.frame == 0))  # all 18
    plain = B.thin(a, per_sensor_frame=3, seed=1)
    np.testing.assert_array_equal(t.uv_px[t.frame > 0], plain.uv_px[plain.frame > 0])
    assert int((plain.frame == 0).sum()) == 6
    two = B.thin(a, 3, seed=1, whole=(0, 2))
    assert int((two.frame == 0).sum()) == 18 and int((two.frame == 2).sum()) == 7 and int((two.frame == 1).sum()) == 3
    np.testing.assert_array_equal(B.thin(a, 3, seed=1, whole=()).uv_px, plain.uv_px)


def test_thin_keeps_the_first_points_of_each_group_in_the_seeded_order():
    """The choice, independently: walk the seeded permutation and keep a point while its
    (frame, sensor) has fewer than the cap (groups of hundreds: a sort that is not stable
    would pick others)."""
    a = _counted([(0, 0, 300), (0, 1, 250), (1, 0, 280), (2, 1, 40)])
    for seed in (0, 3):
        order = np.random.default_rng(seed).permutation(len(a))
        taken, want = {}, []
        for i in order:
            g = (a.frame[i], a.sensor[i])
            if taken.get(g, 0) < 30:
                taken[g] = taken.get(g, 0) + 1
                want.append(i)
        np.testing.assert_array_equal(B.thin(a, 30, seed=seed).uv_px[:, 0], np.sort(want))


def test_subset_frames_spreads_the_frames_keeps_the_first_and_renumbers():
    a = _counted([(f, f % 2, 2) for f in range(10)])
    sub = B.subset_frames(a, 4)  # round(linspace(0, 9, 4)) = 0, 3, 6, 9
    np.testing.assert_array_equal(sub.frame_ids, [10, 13, 16, 19])
    np.testing.assert_array_equal(sub.frame, [0, 0, 1, 1, 2, 2, 3, 3])
    np.testing.assert_array_equal(sub.sensor, [0, 0, 1, 1, 0, 0, 1, 1])
    np.testing.assert_array_equal(sub.uv_px[:, 0], [0, 1, 6, 7, 12, 13, 18, 19])
    _aligned(sub)
    np.testing.assert_array_equal(sub.R_stator_from_rotor[:, 0, 0], [1, 4, 7, 10])
    np.testing.assert_allclose(sub.residual_px, [0.0, 0.3, 0.6, 0.9])
    assert B.subset_frames(a, 10) is a and B.subset_frames(a, 11) is a
    two = B.subset_frames(a, 2)
    np.testing.assert_array_equal(two.frame_ids, [10, 19])


# --------------------------------------------------------------------------- the adjustment's helpers


def test_prior_sigma_is_the_table_with_focal_lengths_relative():
    x = np.zeros((2, 15))
    x[:, 6], x[:, 7] = [600.0, 400.0], [500.0, 300.0]
    free = np.flatnonzero(B._free_mask(NOMINAL, ("k3", "p2")).ravel())
    sig = B._prior_sigma(x, free)
    table = np.array([PRIOR_SIGMA[p] for p in PARAMETERS])
    want = np.stack([table, table])
    want[:, 6] *= [600.0, 400.0]
    want[:, 7] *= [500.0, 300.0]
    np.testing.assert_allclose(sig, want.ravel()[free])
    assert len(sig) == 26


def test_gauge_rows_hold_the_mean_mounting_rotation_in_the_stator_frame():
    rig = dataclasses.replace(
        NOMINAL,
        sensors=tuple(
            dataclasses.replace(s, plane="direction", direction=d, roll_deg=r)
            for s, d, r in zip(NOMINAL.sensors, ((0.2, 0.9, 0.35), (0.15, 0.3, 0.95)), (70.0, -60.0))
        ),
    )
    cams = rig.cameras
    free = np.flatnonzero(B._free_mask(rig, ("k3",)).ravel())
    G = B._gauge_rows(cams, free, None)
    assert G.shape == (3, len(free))
    # G c = (1/n) sum_s R_nom_s rot_s / 1e-4 for any parameter vector
    rng = np.random.default_rng(3)
    c = rng.normal(size=len(free))
    x = np.zeros(30)
    x[free] = c
    rot = x.reshape(2, 15)[:, :3]
    mean = sum(cam.R_stator_from_nominal_cam @ rot[s] for s, cam in enumerate(cams)) / 2
    np.testing.assert_allclose(G @ c, mean / 1e-4, rtol=1e-12)
    # with home there is no gauge row; a fixed rotation drops out of the mean's rows
    assert not B._gauge_rows(cams, free, np.eye(3)).any()
    free2 = np.flatnonzero(B._free_mask(rig, ("rot_y",)).ravel())
    G2 = B._gauge_rows(cams, free2, None)
    x2 = np.zeros(30)
    c2 = rng.normal(size=len(free2))
    x2[free2] = c2
    rot2 = x2.reshape(2, 15)[:, :3]
    mean2 = sum(cam.R_stator_from_nominal_cam @ rot2[s] for s, cam in enumerate(cams)) / 2
    np.testing.assert_allclose(G2 @ c2, mean2 / 1e-4, rtol=1e-12)


def test_turned_turns_each_frame_on_the_rotor_side():
    rng = np.random.default_rng(4)
    Rf = Rotation.random(3, random_state=5).as_matrix()
    w = rng.normal(0, 0.3, (3, 3))
    want = (Rotation.from_matrix(Rf) * Rotation.from_rotvec(w)).as_matrix()
    np.testing.assert_allclose(B._turned(Rf, w), want, atol=1e-14)


def test_difference_steps():
    x = np.zeros((1, 15))
    x[0] = [2.0, -3.0, 0.0, 0.5, -20.0, 0.0, 600.0, 500.0, 96.0, 0.0, -0.1, 0.0, 1e-3, 0.0, 0.0]
    free = np.arange(15)
    want = [1e-5, 1e-5, 1e-5, 5e-7, 2e-5, 1e-7, 6e-4, 5e-4, 9.6e-5, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7]
    np.testing.assert_allclose(B._difference_steps(x, free), want, rtol=1e-12)
    # on a sensor further along the vector, its rotations are still rotations
    x2 = np.concatenate([x, x])
    free2 = np.array([3, 15, 16, 17, 21])
    np.testing.assert_allclose(B._difference_steps(x2, free2), [5e-7, 1e-5, 1e-5, 1e-5, 6e-4], rtol=1e-12)


def _setup(rig, assoc, fix=("k3",)):
    free = np.flatnonzero(B._free_mask(rig, fix).ravel())
    x_nom = _x(rig)

    def residuals(c, Rf):
        x = x_nom.copy().ravel()
        x[free] = c
        return B._point_residuals(rig, assoc, x.reshape(x_nom.shape), Rf)

    return free, x_nom, residuals


def test_grouped_jacobian_is_the_jacobian_column_by_column():
    """One evaluation per parameter slot and per pose component serves every sensor and every
    frame; the same as perturbing one column (one frame's pose) at a time."""
    assoc = _synthetic(TRUE, _poses(2), per_line=2)
    free, x_nom, residuals = _setup(NOMINAL, assoc)
    steps = B._difference_steps(x_nom, free)
    c = x_nom.ravel()[free]
    Rf = assoc.R_stator_from_rotor
    r0 = residuals(c, Rf)
    Jc, Jp = B._grouped_jacobian(residuals, assoc, free, steps, c, Rf, r0)
    assert Jc.shape == (len(assoc), len(free)) and Jp.shape == (len(assoc), 3)
    for j in range(len(free)):
        cp = c.copy()
        cp[j] += steps[j]
        np.testing.assert_allclose(Jc[:, j], (residuals(cp, Rf) - r0) / steps[j], rtol=1e-9, atol=1e-6)
    for f in range(len(Rf)):
        for k in range(3):
            w = np.zeros((len(Rf), 3))
            w[f, k] = 1e-7
            sel = assoc.frame == f
            ref = (residuals(c, B._turned(Rf, w)) - r0) / 1e-7
            np.testing.assert_allclose(Jp[sel, k], ref[sel], rtol=1e-9, atol=1e-6)
    assert np.abs(Jc).max() > 0 and np.abs(Jp).max() > 0


def test_huber_cost_by_hand():
    r = np.array([0.1, -0.5, 2.0])
    c, c_nom, sig = np.array([1.0, 2.0]), np.array([0.5, 2.5]), np.array([0.5, 2.0])
    G = np.array([[1.0, 1.0]])
    hub = 0.5 * 0.1**2 + 0.3 * (0.5 - 0.15) + 0.3 * (2.0 - 0.15)
    want = hub / 0.01 + 0.5 * (1.0**2 + 0.25**2) + 0.5 * 3.0**2
    assert B._huber_cost(r, c, c_nom, sig, G, 0.3) == pytest.approx(want, rel=1e-14)
    # at the width exactly, either branch: 0.5 d^2
    assert B._huber_cost(np.array([0.3]), c_nom, c_nom, sig, 0 * G, 0.3) == pytest.approx(0.045 / 0.01)


def _blocks(rng, n_c=4, n_f=3, n=40):
    Jc, Jp = rng.normal(size=(n, n_c)), rng.normal(size=(n, 3))
    r, wgt = rng.normal(size=n), rng.uniform(0.5, 2.0, n)
    frame = np.arange(n) % n_f
    return Jc, Jp, r, wgt, frame


def _dense(Jc, Jp, frame, n_f, wgt):
    """The full Jacobian (n, n_c + 3 n_f) and its weighted Gauss-Newton matrix and gradient."""
    n, n_c = Jc.shape
    J = np.zeros((n, n_c + 3 * n_f))
    J[:, :n_c] = Jc
    for i in range(n):
        J[i, n_c + 3 * frame[i] : n_c + 3 * frame[i] + 3] = Jp[i]
    return J, J.T @ (wgt[:, None] * J)


def test_normal_blocks_are_the_dense_normal_equations_in_pieces():
    rng = np.random.default_rng(6)
    Jc, Jp, r, wgt, frame = _blocks(rng)
    A, gc, D, Bc, gp = B._normal_blocks(Jc, Jp, r, wgt, frame, 3)
    J, H = _dense(Jc, Jp, frame, 3, wgt)
    g = J.T @ (wgt * r)
    np.testing.assert_allclose(A, H[:4, :4], rtol=1e-12)
    np.testing.assert_allclose(gc, g[:4], rtol=1e-12)
    for f in range(3):
        s = slice(4 + 3 * f, 7 + 3 * f)
        np.testing.assert_allclose(D[f], H[s, s], rtol=1e-12)
        np.testing.assert_allclose(Bc[f], H[:4, s], rtol=1e-12)
        np.testing.assert_allclose(gp[f], g[s], rtol=1e-12)


def test_damped_step_solves_the_damped_system_with_fixed_frames_held():
    rng = np.random.default_rng(7)
    Jc, Jp, r, wgt, frame = _blocks(rng)
    A, gc, D, Bc, gp = B._normal_blocks(Jc, Jp, r, wgt, frame, 3)
    A = A + np.eye(4)
    J, H = _dense(Jc, Jp, frame, 3, wgt)
    H[:4, :4] += np.eye(4)
    g = np.concatenate([gc, gp.ravel()])
    for lam in (0.0, 1e-3, 2.0):
        for free in ([True, True, True], [False, True, True], [True, False, True]):
            free = np.array(free)
            keep = np.concatenate([np.ones(4, bool), np.repeat(free, 3)])
            Hd = H + lam * np.diag(np.diag(H))
            sol = np.zeros(len(g))
            sol[keep] = np.linalg.solve(Hd[np.ix_(keep, keep)], -g[keep])
            dc, dp = B._damped_step(A, gc, D, Bc, gp, lam, free)
            np.testing.assert_allclose(dc, sol[:4], rtol=1e-8, atol=1e-12)
            np.testing.assert_allclose(dp, sol[4:].reshape(3, 3), rtol=1e-8, atol=1e-12)
            assert not dp[~free].any()


def test_camera_posterior_is_the_camera_block_of_the_inverse_and_the_robust_scale():
    rng = np.random.default_rng(8)
    Jc, Jp, r, _, frame = _blocks(rng)
    sig = np.array([0.5, 1.0, 2.0, 4.0])
    G = rng.normal(size=(3, 4))
    for free in (np.array([True, True, True]), np.array([False, True, True])):
        S_inv, sd, scale = B._camera_posterior(Jc, Jp, r, frame, free, sig, G)
        w = np.full(len(r), 1.0 / 0.1**2)
        J, H = _dense(Jc, Jp, frame, 3, w)
        H[:4, :4] += np.diag(1.0 / sig**2) + G.T @ G
        keep = np.concatenate([np.ones(4, bool), np.repeat(free, 3)])
        cov = np.linalg.inv(H[np.ix_(keep, keep)])[:4, :4]
        np.testing.assert_allclose(S_inv, cov, rtol=1e-8)
        np.testing.assert_allclose(sd, np.sqrt(np.diag(cov)), rtol=1e-8)
        assert scale == pytest.approx(1.4826 * np.median(np.abs(r)) / 0.1, rel=1e-12)
    # a perfect fit: the scale's floor
    assert B._camera_posterior(Jc, Jp, 0 * r, frame, free, sig, G)[2] == 1e-3
    # nothing seen and no prior: singular, infinite
    S_inv, sd, _ = B._camera_posterior(0 * Jc, Jp, r, frame, free, np.full(4, np.inf), np.zeros((3, 4)))
    assert np.isinf(S_inv).all() and S_inv.shape == (4, 4) and np.isinf(sd).all() and sd.shape == (4,)


def test_adjust_result_fills_the_fixed_parameters_and_names_the_covariance():
    cams = [SimpleNamespace(name="Q1"), SimpleNamespace(name="Q2")]
    free = np.array([0, 6, 16, 29])
    x = np.arange(30.0).reshape(2, 15)
    sd, sig = np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 4.0, 1.0, 8.0])
    S_inv = np.arange(16.0).reshape(4, 4)
    out = B._adjust_result(cams, free, x, "poses", "res", 7, sd, sig, 3.0, S_inv)
    assert len(out) == 7 and out[1] == "poses" and out[4] == "res" and out[5] == 7
    np.testing.assert_array_equal(out[0]["Q2"], x[1])
    sigma, share = np.zeros(30), np.full(30, np.nan)
    sigma[free], share[free] = sd * 3.0, sd / sig
    np.testing.assert_array_equal(out[2]["Q1"], sigma[:15])
    np.testing.assert_array_equal(out[2]["Q2"], sigma[15:])
    np.testing.assert_array_equal(out[3]["Q1"], share[:15])
    np.testing.assert_array_equal(out[3]["Q2"], share[15:])
    assert out[6][0] == ("Q1.rot_x", "Q1.fx", "Q2.rot_y", "Q2.k3")
    np.testing.assert_array_equal(out[6][1], S_inv * 9.0)
    assert len(B._adjust_result(cams, free, x, "p", "r", 7, sd, sig, 3.0, None)) == 6


# --------------------------------------------------------------------------- adjust


def _start(R, seed=1, sd=0.003):
    start = Rotation.from_rotvec(np.random.default_rng(seed).normal(0, sd, (len(R), 3))) * Rotation.from_matrix(R)
    return start.as_matrix()


def test_adjust_inverts_a_small_synthetic_recording_with_home(capsys):
    R = _poses(5)
    start = _start(R)
    assoc = _synthetic(TRUE, R, start=start)
    params, poses, sigma, share, res, it, (labels, cov) = B.adjust(
        NOMINAL, assoc, home=R[0], verbose=1, with_covariance=True
    )
    # Levenberg-Marquardt from 0.3 deg off: 10 iterations here (a slower damping schedule, or
    # steps taken with the wrong weights, take more)
    assert np.sqrt(np.mean(res**2)) < 2e-3 and 3 <= it <= 11
    err = np.rad2deg((Rotation.from_matrix(poses) * Rotation.from_matrix(R).inv()).magnitude())
    assert err.max() < 2e-3 and np.allclose(poses[0], R[0])
    for name in ("Q1", "Q2"):
        x_true = dict(zip(PARAMETERS, B._sensor_params(TRUE.camera(name))))
        x_cal = dict(zip(PARAMETERS, params[name]))
        assert abs(x_cal["k1"] - x_true["k1"]) < 0.02 and abs(x_cal["rot_z"] - x_true["rot_z"]) < 0.05
        assert x_cal["k3"] == 0.0 and sigma[name][14] == 0.0 and np.isnan(share[name][14])  # fixed
        assert np.all(sigma[name][:14] > 0) and np.all(share[name][:14] > 0) and np.all(share[name][:14] <= 1.0)
    assert len(labels) == 28 and labels[0] == "Q1.rot_x" and cov.shape == (28, 28)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), np.concatenate([sigma["Q1"][:14], sigma["Q2"][:14]]))
    out = capsys.readouterr().out.splitlines()
    assert len(out) == it and out[0].startswith("adjust: iteration 1: cost ") and ", lambda " in out[0]
    assert out[-1].startswith(f"adjust: iteration {it}: cost ")
    assert f", RMS {np.sqrt(np.mean(res**2)):.4f} px, lambda " in out[-1]
    rms = [float(line.split("RMS ")[1].split(" px")[0]) for line in out]
    assert rms[0] > 0.01 and all(b <= a + 1e-4 for a, b in zip(rms, rms[1:]))


def test_adjust_without_home_holds_the_mean_mounting_rotation_and_fixes_what_it_is_told():
    R = _poses(4, seed=6)
    assoc = _synthetic(TRUE, R, per_line=2)
    params, poses, _, share, res, it = B.adjust(NOMINAL, assoc, home=None, fix=("k3", "k2"))
    assert np.sqrt(np.mean(res**2)) < 5e-3 and it <= 13  # 12 here
    mean = sum(c.R_stator_from_nominal_cam @ params[c.name][:3] for c in NOMINAL.cameras) / 2
    assert np.abs(mean).max() < 1e-3
    D = Rotation.from_matrix(poses) * Rotation.from_matrix(R).inv()
    assert np.rad2deg((D.mean().inv() * D).magnitude()).max() < 5e-3
    for c in NOMINAL.cameras:
        assert params[c.name][11] == B._sensor_params(c)[11] and np.isnan(share[c.name][11])


def test_adjust_stops_when_it_can_do_no_better_and_refuses_unknown_parameters(capsys):
    R = _poses(2)
    assoc = _synthetic(NOMINAL, R, per_line=2)  # the nominal rig is already right
    params, poses, _, _, res, it = B.adjust(NOMINAL, assoc, home=R[0], iterations=5)
    assert np.abs(res).max() < 1e-9 and 1 <= it <= 5
    for c in NOMINAL.cameras:
        np.testing.assert_allclose(params[c.name], B._sensor_params(c), atol=1e-9)
    np.testing.assert_allclose(poses, R, atol=1e-12)
    # no iteration at all: the start
    params, poses, *_, it = B.adjust(NOMINAL, _synthetic(TRUE, R, per_line=2), home=R[0], iterations=0)
    assert it == 0 and np.array_equal(poses, R)
    # the defaults: a Huber width of 0.3 px, quiet
    tilted = _synthetic(TRUE, R, per_line=2)
    a = B.adjust(NOMINAL, tilted, home=R[0], iterations=2)
    assert capsys.readouterr().out == "" and a[5] == 2
    b = B.adjust(NOMINAL, tilted, home=R[0], iterations=2, huber_px=0.3, verbose=0, fix=("k3",))
    for x, y in zip(a[:5], b[:5]):
        for k in x if isinstance(x, dict) else [None]:
            np.testing.assert_array_equal(x[k] if k else x, y[k] if k else y)
    with pytest.raises(ValueError, match=r"^cannot fix 'k9': parameters are rot_x, rot_y, rot_z, off_x, "):
        B.adjust(NOMINAL, assoc, fix=("k3", "k9"))


# --------------------------------------------------------------------------- observability


def test_observability_advice_names_the_motion_for_each_kind_of_parameter():
    tilt = B.observability_advice("rot_x")
    assert tilt == (
        "the principal point and the mounting tilt shift the image alike; turn the ball over the whole "
        "cone (shaft inclined in every direction) so that lines sweep the entire field"
    )
    assert B.observability_advice("cx") == B.observability_advice("cy") == B.observability_advice("rot_z") == tilt
    focal = B.observability_advice("fx")
    assert focal == (
        "focal length and distance along the axis trade off in a small field; tilt the shaft across the "
        "whole cone so the view's curvature changes, or measure the working distance and fix off_z"
    )
    assert B.observability_advice("off_z") == focal == B.observability_advice("fy")
    side = B.observability_advice("off_y")
    assert (
        side
        == B.observability_advice("off_x")
        == ("a sideways shift shows only through the sphere's curvature; turn the ball to the edges of the cone")
    )
    lens = B.observability_advice("k1")
    assert lens == "turn the ball so that grid lines pass through the image corners, where distortion is largest"
    assert B.observability_advice("p2") == lens


def test_observability_warnings_over_the_limit_and_only_for_adjusted_parameters():
    share = {c.name: np.full(15, 0.1) for c in NOMINAL.cameras}
    share["Q1"][PARAMETERS.index("off_z")] = 0.8
    share["Q2"][PARAMETERS.index("k1")] = 0.5  # at the limit: not over it
    share["Q2"][PARAMETERS.index("k3")] = 0.99  # fixed by default
    share["Q2"][PARAMETERS.index("cx")] = 0.51
    w = B.observability_warnings(NOMINAL, share)
    assert [x.split(" ")[0] for x in w] == ["Q1.off_z", "Q2.cx"]
    assert w[0] == (
        "Q1.off_z is not observable from this recording (its uncertainty is 80 % of the prior's: it "
        "stays near nominal); " + B.observability_advice("off_z")
    )
    assert B.observability_warnings(NOMINAL, share, fix=("k3", "cx"))[1:] == []
    assert len(B.observability_warnings(NOMINAL, share, fix=())) == 3
    assert [x.split(" ")[0] for x in B.observability_warnings(NOMINAL, share, limit=0.45)] == [
        "Q1.off_z",
        "Q2.cx",
        "Q2.k1",
    ]


# --------------------------------------------------------------------------- associate and calibrate


_RENDERED = {}


@pytest.fixture
def recording():
    """Six rendered frame sets of the mis-built rig (no noise, no blur) turned by hand; rendered
    once per process (the frames are read only: a mutation run's forked test runs share them)."""
    from gridvision.render.frames import rendered

    if not _RENDERED:
        traj = wander(duration_s=0.3, frame_rate_hz=20.0, tilt_deg=30.0, spin_deg=90.0, seed=3)
        _RENDERED["frames"] = (traj.R_stator_from_rotor, tuple(rendered(TRUE, traj)))
    return _RENDERED["frames"]


def _off_line_px(rig, a):
    """Each associated point's distance from its line (px), independently: the true camera's
    ray to the sphere, into the rotor frame at the point's frame pose, alpha / beta off the
    line's, times the radius, over mm_per_px."""
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    out = np.zeros(len(a))
    for s, cam in enumerate(rig.cameras):
        sel = a.sensor == s
        p, _ = cam.intersect_sphere(a.uv_px[sel])
        q = np.einsum("nji,nj->ni", a.R_stator_from_rotor[a.frame[sel]], p / rig.radius_mm)
        al = np.arccos(np.clip(q[:, 0], -1, 1))
        be = np.arctan2(q[:, 2], q[:, 1])
        off_a = al - a.index[sel] * da
        off_b = np.sin(al) * np.angle(np.exp(1j * (be - a.index[sel] * db)))
        out[sel] = np.where(a.family[sel] == 0, off_a, off_b) * rig.radius_mm / a.mm_per_px[sel]
    return out


def test_associate_measures_every_frame_on_its_lines_and_fits_its_pose(recording):
    R, frames = recording
    seen = []
    a = B.associate(TRUE, frames, home=R[0], progress=seen.append)
    assert seen == list(range(len(frames)))
    m = len(frames)
    assert a.R_stator_from_rotor.shape == (m, 3, 3) and list(a.frame_ids) == [f.index for f in frames]
    assert a.skipped == () and a.residual_px.shape == (m,) and a.residual_px.max() < 0.1
    err = np.rad2deg((Rotation.from_matrix(a.R_stator_from_rotor) * Rotation.from_matrix(R).inv()).magnitude())
    assert err.max() < 0.02
    n = len(a)
    assert n > 12 * m and a.uv_px.shape == (n, 2)
    for arr in (a.frame, a.sensor, a.family, a.index):
        assert arr.shape == (n,) and arr.dtype.kind == "i"
    assert set(a.frame) == set(range(m)) and set(a.sensor) == {0, 1} and set(a.family) == {0, 1}
    assert (a.mm_per_px > 0).all()
    assert np.sqrt(np.mean(_off_line_px(TRUE, a) ** 2)) < 0.1  # the points lie on their lines
    # the same with the poses given as predictions (one fewer: the last one serves the rest),
    # and with a search width of its own
    b = B.associate(TRUE, frames, poses=R[:-1], search_px=3.0)
    assert len(b.R_stator_from_rotor) == m
    err = np.rad2deg((Rotation.from_matrix(b.R_stator_from_rotor) * Rotation.from_matrix(R).inv()).magnitude())
    assert err.max() < 0.02


def test_associate_skips_what_it_cannot_measure_and_says_why(recording):
    from gridvision.io.frames import Frame

    R, frames = recording
    blank = dataclasses.replace(frames[1], images={k: (0 * img, win) for k, (img, win) in frames[1].images.items()})
    lost = Frame(index=90, t_s=frames[1].t_s, images={}, problems=("Q1/000090.png: unreadable", "Q2: missing"))
    empty = Frame(index=91, t_s=frames[1].t_s)
    other = Frame(index=92, t_s=frames[1].t_s, images={"Q9": frames[1].images["Q1"]})
    a = B.associate(TRUE, [frames[0], lost, empty, other, blank, frames[2]], home=R[0])
    assert a.skipped == (
        (90, "Q1/000090.png: unreadable; Q2: missing"),
        (91, "no image"),
        (92, "no image"),
        (blank.index, "only 0 line points"),
    )
    assert list(a.frame_ids) == [frames[0].index, frames[2].index] and set(a.frame) == {0, 1}
    # with home the first frame is the home frame: unusable, it is refused, not replaced by the next
    with pytest.raises(ValueError) as e:
        B.associate(TRUE, [lost, empty, blank, blank], home=R[0])
    assert str(e.value) == (
        "the first frame (frame 90), whose pose --home gives, has no usable image: "
        "Q1/000090.png: unreadable; Q2: missing"
    )
    with pytest.raises(ValueError) as e:
        B.associate(TRUE, [lost, empty, blank, blank])
    assert str(e.value).startswith(
        "no frame of the recording could be measured: frame 90: Q1/000090.png: unreadable; Q2: missing; "
        f"frame 91: no image; frame {blank.index}: acquisition: "
    )
    with pytest.raises(ValueError, match=r"measured: no frames$"):
        B.associate(TRUE, [], home=R[0])
    # without home the first frame's pose is acquired from the image; a blank one cannot be
    a = B.associate(TRUE, [blank, frames[0], frames[1]])
    assert a.skipped[0][0] == blank.index and a.skipped[0][1].startswith("acquisition: ")
    assert len(a.R_stator_from_rotor) == 2 and a.residual_px.max() < 0.1


def test_calibrate_a_few_rendered_frames_with_home(recording):
    R, frames = recording
    stages, reads = [], []

    def factory():
        reads.append(1)
        return iter(frames)

    cal = B.calibrate(
        NOMINAL,
        factory,
        home=R[0],
        passes=2,
        max_frames=3,
        points_per_frame=12,
        progress_factory=lambda stage: stages.append(stage) or (lambda i: None),
    )
    assert stages == ["associate (nominal rig)", "associate (pass 2)", "associate (calibrated rig)"]
    # the three associations, the frames whose lines give the blur, and the home frame refined
    assert len(reads) == 5
    # sharp frames, from the line profiles of 4 frames: the renderer's 2 x 2-sample pixel is a
    # little softer than a box pixel (tests/calibrate/test_defocus.py), and what is written is the estimate
    assert cal.defocus.frames == 4 and 0.0 <= cal.defocus.sigma_px < 0.3
    assert cal.rig.blur.defocus_sigma_px == round(cal.defocus.sigma_px, 3)
    assert cal.residual_px["after"] < 0.5 * cal.residual_px["before"]
    assert cal.residual_px["before"] == pytest.approx(np.sqrt(np.mean(cal.residuals_before**2)))
    assert cal.residual_px["after"] == pytest.approx(np.sqrt(np.mean(cal.residuals_after**2)))
    assert len(cal.residuals_before) == len(cal.first_association) and len(cal.residuals_after) == len(cal.association)
    assert cal.gauge.startswith("home: the stator frame is the one in which the first frame's pose is")
    assert "stator frame turned" in cal.gauge  # set by the home frame's refined pose (calibrate.gauge)
    assert cal.R_stator_from_rotor.shape == (len(frames), 3, 3) and list(cal.frame_ids) == [f.index for f in frames]
    assert list(cal.params) == ["Q1", "Q2"] and list(cal.params["Q1"]) == list(PARAMETERS)
    assert cal.nominal["Q1"]["fx"] == NOMINAL.camera("Q1").fx_px and cal.params["Q1"]["k3"] == 0.0
    assert cal.sigma["Q1"]["k1"] > 0 and 0 < cal.prior_share["Q1"]["k1"] <= 1
    for name in ("Q1", "Q2"):
        np.testing.assert_allclose(B._sensor_params(cal.rig.camera(name)), list(cal.params[name].values()))
    assert cal.rig.uncertainty.parameters  # the posterior, written as [uncertainty]
    assert cal.warnings == B.observability_warnings(
        NOMINAL, {n: np.array(list(v.values())) for n, v in cal.prior_share.items()}
    )


def test_associate_searches_where_it_is_told_with_the_thresholds_given(recording):
    from gridvision.encoder.judge import Thresholds

    R, frames = recording
    # a home pose 1 deg off: the default search (0.3 cell, then 2 px) finds the lines, a 3 px one
    # catches only some, and the fit stays off
    off = (Rotation.from_rotvec([0.0, 0.0, np.deg2rad(1.0)]) * Rotation.from_matrix(R[0])).as_matrix()
    wide = B.associate(TRUE, frames[:1], home=off)
    assert wide.skipped == () and wide.residual_px[0] < 0.1
    narrow = B.associate(TRUE, frames[:1], home=off, search_px=3.0)
    assert narrow.residual_px[0] > 0.2 and len(narrow) < 0.9 * len(wide)
    # a contrast no line reaches: nothing measured
    strict = Thresholds(min_contrast=0.9)
    with pytest.raises(ValueError, match=r"\(frame 0\), whose pose --home gives, could not be measured: only 0 line"):
        B.associate(TRUE, frames[:1], home=R[0], thresholds=strict)


def _glue(monkeypatch, assoc):
    """calibrate with associate replaced (it returns ``assoc``) and adjust, subset_frames and thin
    recorded: what calibrate asks of each."""
    calls = {"associate": [], "adjust": [], "subset": [], "thin": [], "thinned": None}
    adjust, subset, thin = B.adjust, B.subset_frames, B.thin

    def fake_associate(rig, frames, home=None, progress=None):
        calls["associate"].append((rig, home, progress))
        return assoc

    def rec_adjust(rig, a, **kw):
        calls["adjust"].append(kw)
        return adjust(rig, a, **kw)

    def rec_subset(a, n):
        calls["subset"].append(n)
        return subset(a, n)

    def rec_thin(a, n, whole=()):
        calls["thin"].append((n, whole))
        out = thin(a, n, whole=whole)
        calls["thinned"] = out
        return out

    monkeypatch.setattr(B, "associate", fake_associate)
    monkeypatch.setattr(B, "adjust", rec_adjust)
    monkeypatch.setattr(B, "subset_frames", rec_subset)
    monkeypatch.setattr(B, "thin", rec_thin)
    return calls


def test_calibrate_passes_its_defaults_and_the_home_pose_on(monkeypatch, capsys):
    R = _poses(3, seed=6)
    assoc = _synthetic(TRUE, R, per_line=10)
    calls = _glue(monkeypatch, assoc)
    home = R[0]
    cal = B.calibrate(NOMINAL, lambda: iter(()), home=home)
    # two passes: the nominal rig's association, a second with the first pass's rig, a last one
    assert len(calls["associate"]) == 3 and all(h is home for _, h, _ in calls["associate"])
    assert calls["associate"][0][0] is NOMINAL and calls["associate"][2][0] is cal.rig
    assert all(p is None for _, _, p in calls["associate"])
    # the home frame (it alone fixes the stator frame) keeps every point, the others 48 per sensor
    assert calls["subset"] == [120, 120] and calls["thin"] == [(48, (0,)), (48, (0,))]
    t = calls["thinned"]
    assert int((t.frame == 0).sum()) == int((assoc.frame == 0).sum()) > 2 * 48
    assert max(int(((t.frame == f) & (t.sensor == s)).sum()) for f in range(1, len(R)) for s in (0, 1)) == 48
    assert calls["adjust"] == [dict(home=home, fix=("k3",), verbose=0, with_covariance=True)] * 2
    assert capsys.readouterr().out == ""
    assert cal.gauge.startswith("home: ") and cal.rig.uncertainty.stator_rotation_deg == 0.0


def test_calibrate_without_home_states_the_mean_mounting_gauge(monkeypatch):
    R = _poses(3, seed=6)
    calls = _glue(monkeypatch, _synthetic(TRUE, R, per_line=2))
    cal = B.calibrate(NOMINAL, lambda: iter(()), passes=1, fix=("k3", "k1"), max_frames=2, points_per_frame=30)
    assert len(calls["associate"]) == 2 and all(h is None for _, h, _ in calls["associate"])
    assert calls["subset"] == [2] and calls["thin"] == [(30, ())]  # no home frame to keep whole
    assert calls["adjust"] == [dict(home=None, fix=("k3", "k1"), verbose=0, with_covariance=True)]
    for c in NOMINAL.cameras:
        assert cal.params[c.name]["k1"] == B._sensor_params(c)[10]  # fixed
    assert cal.gauge.startswith(
        "mean mounting: the stator frame is the nominal one turned so that the sensors' mean mounting rotation is zero"
    )
    assert "(1-sigma " in cal.gauge and " deg per axis from the nominal rig's tolerances" in cal.gauge
    assert cal.gauge.endswith("give --home to fix it by a known first pose)")
    assert cal.rig.uncertainty.stator_rotation_deg > 0.0  # the gauge's freedom, stated


def test_calibrate_refuses_zero_passes():
    """No pass would leave nothing adjusted (it used to fail later, in the warnings, with a KeyError)."""
    from gridvision.calibrate.bundle import calibrate
    from gridvision.rig import preset

    with pytest.raises(ValueError, match="at least one associate-adjust pass"):
        calibrate(preset("patent-dual"), lambda: iter(()), passes=0)


def test_a_home_frame_that_cannot_be_measured_is_refused_not_moved_to_the_next(recording):
    """--home gives the first frame's pose; if that frame shows no lines where the home pose puts
    them (a blank frame, a wrong home), a later frame must not be held at it."""
    from gridvision.io.frames import Frame

    R, frames = recording
    first = frames[0]
    blank = Frame(first.index, first.t_s, {n: (np.zeros_like(img), w) for n, (img, w) in first.images.items()})
    with pytest.raises(ValueError, match=r"the first frame \(frame 0\), whose pose --home gives, could not be"):
        B.associate(NOMINAL, [blank, *frames[1:]], home=R[0])
    gone = Frame(first.index, first.t_s, {}, problems=("Q1/000000.png: truncated",))
    with pytest.raises(ValueError, match="has no usable image: Q1/000000.png: truncated"):
        B.associate(NOMINAL, [gone, *frames[1:]], home=R[0])
