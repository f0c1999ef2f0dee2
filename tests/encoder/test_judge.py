"""The judge stage: its evidence functions against independent computations, and the tracker's
statuses on the issue's reproductions (a wrong ok must come out ambiguous or lost)."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.encoder import judge
from gridvision.encoder.tracking import RecoverConfig, Tracker
from gridvision.motion.trajectory import random_cone, table2
from gridvision.render import RigRenderer
from gridvision.rig.spec import CodingSpec, Window, preset

TH = judge.Thresholds()


def err_deg(R, R_true):
    return float(np.rad2deg((Rotation.from_matrix(R) * Rotation.from_matrix(R_true).inv()).magnitude()))


# --------------------------------------------------------------------------- evidence functions


def test_local_scatter_recovers_the_noise_beside_smooth_model_errors():
    rng = np.random.default_rng(3)
    n_edges, sites = 60, 5
    frac = np.tile(np.array([0.22, 0.36, 0.5, 0.64, 0.78]), n_edges)
    group = np.repeat(np.arange(n_edges), sites)
    sigma = 0.05
    # a model error that is smooth along each edge (offset + slope) but large: the scatter must
    # not see it, the residual must
    trend = rng.normal(0, 0.4, n_edges)[group] + rng.normal(0, 0.3, n_edges)[group] * frac
    r = trend + rng.normal(0, sigma, len(frac))
    scatter, rms, dof = judge.local_scatter_px(r, group, frac, np.ones(len(r), bool))
    assert dof == n_edges * (sites - 2)
    assert abs(scatter - sigma) < 0.2 * sigma
    assert abs(rms - np.sqrt(np.mean(r**2))) < 1e-12
    # one gross outlier (dust) is set aside and does not move the scatter much
    r2 = r.copy()
    r2[7] += 3.0
    s2, _, _ = judge.local_scatter_px(r2, group, frac, np.ones(len(r), bool))
    assert abs(s2 - sigma) < 0.3 * sigma
    # edges with fewer than 4 sites do not count
    keep = np.ones(len(r), bool)
    keep[group == 0] = False
    keep[np.flatnonzero(group == 1)[:2]] = False
    _, _, dof3 = judge.local_scatter_px(r, group, frac, keep)
    assert dof3 == (n_edges - 2) * (sites - 2)


def test_protection_level_bounds_the_error_of_a_biased_noisy_fit():
    # linear least squares x = (J^T J)^-1 J^T y with noise and a bias of at most b per point:
    # over many trials the error never exceeds the protection level
    rng = np.random.default_rng(11)
    worst = 0.0
    for trial in range(300):
        n = int(rng.integers(20, 400))
        J = rng.normal(0, 1, (n, 3)) * rng.uniform(0.1, 3.0, 3)
        sigma = rng.uniform(0.005, 0.3)
        bias = rng.uniform(-1, 1, n) * TH.bias_px * (1.0 if trial % 2 else np.sign(J[:, 0]))
        y = rng.normal(0, sigma, n) + bias
        H = J.T @ J
        x = np.linalg.solve(H, J.T @ y)
        r = y - J @ x
        pl = judge.protection_rad(H, r, TH)
        worst = max(worst, np.linalg.norm(x) / pl)
    assert worst < 1.0
    assert judge.protection_rad(np.zeros((3, 3)), np.zeros(10), TH) == np.inf


def test_code_verdicts():
    assert judge.code_verdict(5.0, 80.0, 6, TH) == "confirm"
    assert judge.code_verdict(80.0, 5.0, 6, TH) == "contradict"
    assert judge.code_verdict(5.0, 20.0, 6, TH) == "inconclusive"
    assert judge.code_verdict(5.0, 80.0, 2, TH) == "inconclusive"  # too few lines
    assert judge.code_verdict(200.0, 400.0, 6, TH) == "inconclusive"  # codes do not match the print


def test_motion_allowance_bounds_a_constant_acceleration_departure():
    # a rotor at rest, then accelerating at the rated rate about a random axis: the pose
    # predicted by constant velocity from two frames departs from the truth by no more than
    # the allowance (speed margin removed)
    rng = np.random.default_rng(5)
    a = np.deg2rad(1000.0)
    for _ in range(50):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        w0 = rng.uniform(0, np.deg2rad(100.0))
        dt = rng.uniform(1 / 500, 1 / 20)

        R0, R1, R2 = (Rotation.from_rotvec(axis * (w0 * t + 0.5 * a * t * t)) for t in (0.0, dt, 2 * dt))
        w = (R1 * R0.inv()).as_rotvec() / dt
        pred = Rotation.from_rotvec(w * dt) * R1
        dev = (R2 * pred.inv()).magnitude()
        bound = judge.motion_allowance_rad(dt, np.deg2rad(1e4), a, True, TH, dt) / TH.speed_margin
        assert dev <= bound * (1 + 1e-6)


# --------------------------------------------------------------------------- the tracker's statuses


def _frames(rig, r, R, i=0):
    return {k: (v, Window.full(192, 165)) for k, v in r.render(R, i).items()}


@pytest.fixture(scope="module")
def grey_single():
    base = preset("patent-single")
    rig = dataclasses.replace(
        base,
        grid=dataclasses.replace(base.grid, coding=CodingSpec(kind="grey")),
        blur=dataclasses.replace(base.blur, defocus_sigma_px=0.7),
    )
    return rig, RigRenderer(rig)


def test_coded_acquisition_reads_the_codes_of_the_issue_pose(grey_single):
    # issue 8: this pose came back ok 60 deg wrong; codes now read by their ink area
    rig, r = grey_single
    for R in random_cone(300, 45, seed=5).R_stator_from_rotor[[65, 90, 129, 274]]:
        est = Tracker(rig, RecoverConfig(window="full")).step(_frames(rig, r, R), 0.0)
        if est.status == "ok":
            assert err_deg(est.R_stator_from_rotor, R) <= est.protection_deg
        assert est.status == "ok" or est.reason


def test_a_wrong_start_is_contradicted_and_reacquired():
    base = dataclasses.replace(preset("patent-dual"), rated_speed_deg_s=100.0, rated_accel_deg_s2=400.0)
    grey = dataclasses.replace(base, grid=dataclasses.replace(base.grid, coding=CodingSpec(kind="grey")))
    traj = table2(("XY",), frame_rate_hz=30.0)
    wrong = Rotation.from_quat([0.7, 0, 0, 0.7]).as_matrix()  # 90 deg about X: a spin at rest
    for rig, expect in ((grey, "ok"), (base, "ambiguous")):
        r = RigRenderer(rig)
        start = (
            wrong
            if rig is grey
            else traj.R_stator_from_rotor[0] @ Rotation.from_rotvec([0, np.deg2rad(25), 0]).as_matrix()
        )
        trk = Tracker(rig, init_R=start)
        for i in range(4):
            est = trk.step(_frames(rig, r, traj.R_stator_from_rotor[i], i), traj.t_s[i])
            assert est.status == expect, est.reason
            e = err_deg(est.R_stator_from_rotor, traj.R_stator_from_rotor[i])
            if expect == "ok":
                assert e <= est.protection_deg
            else:  # the plain grid's spin is known modulo 5 deg: right up to that symmetry
                assert min(abs(e - k * 5.0) for k in range(73)) < 0.05


ONLY_SENSORS = judge.Thresholds(residual_floor_px=1e9, max_residual_px=1e9)  # residual test off
ONLY_RESIDUALS = judge.Thresholds(min_sensor_points=10**9)  # sensor test off


@pytest.mark.parametrize("fault", ["shift", "rotate", "swap", "teleport"])
@pytest.mark.parametrize("th", [TH, ONLY_SENSORS, ONLY_RESIDUALS], ids=["all", "only-sensors", "only-residuals"])
def test_a_corrupted_frame_is_never_ok_and_tracking_resumes(fault, th):
    """Each image test catches the corrupted frames on its own (two independent paths)."""
    # the frame is corrupted while the joint moves (at rest the two views can be mirror images
    # of each other, and a swap or a half turn changes nothing)
    rig = dataclasses.replace(preset("patent-dual"), rated_speed_deg_s=100.0, rated_accel_deg_s2=400.0)
    r = RigRenderer(rig)
    traj = table2(("XY",), frame_rate_hz=30.0)
    trk = Tracker(rig, RecoverConfig(thresholds=th), init_R=traj.R_stator_from_rotor[14])
    for i in range(14, 25):
        R = traj.R_stator_from_rotor[i]
        f = _frames(rig, r, R, i)
        if i == 20:
            if fault == "shift":
                f["Q1"] = (np.roll(f["Q1"][0], 10, axis=1), f["Q1"][1])
            elif fault == "rotate":
                f["Q1"] = (f["Q1"][0][::-1, ::-1].copy(), f["Q1"][1])
            elif fault == "swap":
                f = {"Q1": f["Q2"], "Q2": f["Q1"]}
            else:  # the same pose spun 3.5 deg about the shaft: 105 deg/s more at a rig rated 100
                f = _frames(rig, r, R @ Rotation.from_rotvec([np.deg2rad(3.5), 0, 0]).as_matrix(), i)
        est = trk.step(f, traj.t_s[i])
        if i == 20:
            assert est.status == "lost" and est.reason
            if fault == "teleport":
                assert "rated speed and acceleration" in est.reason
            elif th is ONLY_SENSORS:
                assert "sensors disagree" in est.reason
            elif th is ONLY_RESIDUALS:
                assert "does not explain the image" in est.reason
        elif i > 20:
            assert est.status == "ok", est.reason
        if est.status == "ok":
            assert err_deg(est.R_stator_from_rotor, R) <= est.protection_deg


def test_a_useless_frame_does_not_leave_a_plain_grid_ambiguous():
    rig = dataclasses.replace(preset("patent-dual"), rated_speed_deg_s=100.0, rated_accel_deg_s2=400.0)
    r = RigRenderer(rig)
    traj = table2(("XY",), frame_rate_hz=30.0)
    trk = Tracker(rig, init_R=traj.R_stator_from_rotor[0])
    for i in range(16):
        f = _frames(rig, r, traj.R_stator_from_rotor[i], i)
        if i == 10:
            f = {k: (np.zeros_like(v), w) for k, (v, w) in f.items()}
        est = trk.step(f, traj.t_s[i])
        assert est.status == ("lost" if i == 10 else "ok"), (i, est.reason)


# --------------------------------------------------------------------------- the verdict itself (issue 21)
# Each test of judge.verdict is exercised on its own: every other piece of evidence passes, one
# fails, and the status and reason must name it.  Reference values are the thresholds' own
# figures, not the function's output.

GOOD = dict(
    residual_px=0.02,
    scatter_px=0.02,
    sensors=[("Q1", 1e-4, 1e-3), ("Q2", 2e-4, 1e-3)],
    codes="confirm",
    motion_rad=1e-3,
    motion_allowed_rad=1e-2,
    identity_known=True,
    identity_why="",
    th=TH,
    protection_rad_=np.deg2rad(0.1),
)


def _verdict(**kw):
    return judge.verdict(**{**GOOD, **kw})


def test_verdict_ok_when_every_test_passes():
    assert _verdict() == ("ok", "")


def test_verdict_alert_limit_decides_on_its_own():
    lim = np.deg2rad(TH.alert_limit_deg)
    assert _verdict(protection_rad_=lim)[0] == "ok"  # at the limit: usable
    for pl in (lim * 1.001, 2 * lim, np.inf, np.nan):  # beyond it, or unknown
        status, reason = _verdict(protection_rad_=pl)
        assert status == "lost", pl
        assert "alert limit" in reason and f"{TH.alert_limit_deg:g} deg" in reason
    # a looser alert limit lets the same estimate through
    loose = dataclasses.replace(TH, alert_limit_deg=5.0)
    assert _verdict(protection_rad_=2 * lim, th=loose)[0] == "ok"
    # an uncertain estimate is lost even when its identity is unknown (lost wins over ambiguous)
    assert _verdict(protection_rad_=2 * lim, identity_known=False, identity_why="x")[0] == "lost"


def test_verdict_sensor_disagreement_nan_or_beyond_allowed_is_lost():
    for d in (np.nan, np.inf, 1.5e-3):
        status, reason = _verdict(sensors=[("Q1", 1e-4, 1e-3), ("Q2", d, 1e-3)])
        assert status == "lost", d
        assert "sensors disagree" in reason and "Q2" in reason
    # at the allowed figure it passes; an unknown allowance (NaN) never does
    assert _verdict(sensors=[("Q1", 1e-3, 1e-3)])[0] == "ok"
    assert _verdict(sensors=[("Q1", 1e-4, np.nan)])[0] == "lost"
    assert _verdict(sensors=[])[0] == "ok"  # one-sensor rigs: no test


def test_verdict_residual_limit_is_ratio_times_scatter_floored_and_capped():
    # limit = min(max(floor, ratio * scatter), cap)
    s = 0.05
    lim = TH.residual_ratio * s
    assert _verdict(residual_px=lim * 0.999, scatter_px=s)[0] == "ok"
    status, reason = _verdict(residual_px=lim * 1.001, scatter_px=s)
    assert status == "lost" and "does not explain the image" in reason and f"{lim:.3f} px" in reason
    # a tiny scatter: the floor holds
    assert _verdict(residual_px=TH.residual_floor_px * 0.99, scatter_px=1e-4)[0] == "ok"
    assert _verdict(residual_px=TH.residual_floor_px * 1.01, scatter_px=1e-4)[0] == "lost"
    # no scatter known: the floor
    assert _verdict(residual_px=TH.residual_floor_px * 0.99, scatter_px=np.nan)[0] == "ok"
    st, why = _verdict(residual_px=TH.residual_floor_px * 1.01, scatter_px=np.nan)
    assert st == "lost" and "no grid edge" in why
    # a huge scatter (a frame of noise): the cap holds
    assert _verdict(residual_px=TH.max_residual_px * 0.99, scatter_px=10.0)[0] == "ok"
    assert _verdict(residual_px=TH.max_residual_px * 1.01, scatter_px=10.0)[0] == "lost"
    assert _verdict(residual_px=np.nan)[0] == "lost"


def test_verdict_codes_motion_identity_in_order():
    st, why = _verdict(codes="contradict")
    assert st == "lost" and "contradict" in why
    for codes in ("inconclusive", "n/a", "confirm"):
        assert _verdict(codes=codes)[0] == "ok"
    st, why = _verdict(motion_rad=0.02, motion_allowed_rad=0.01)
    assert st == "lost" and "rated speed" in why
    assert _verdict(motion_rad=0.01, motion_allowed_rad=0.01)[0] == "ok"
    assert _verdict(motion_rad=np.nan, motion_allowed_rad=0.01)[0] == "lost"
    assert _verdict(motion_rad=5.0, motion_allowed_rad=np.nan)[0] == "ok"  # no allowance: no test
    assert _verdict(identity_known=False, identity_why="why not") == ("ambiguous", "why not")
    # the first failing test names the status: residuals before sensors before codes before motion
    st, why = _verdict(residual_px=5.0, sensors=[("Q1", 1.0, 1e-3)], codes="contradict")
    assert "does not explain" in why
    st, why = _verdict(sensors=[("Q1", 1.0, 1e-3)], codes="contradict", motion_rad=1.0)
    assert "sensors disagree" in why
    st, why = _verdict(codes="contradict", motion_rad=1.0)
    assert "contradict" in why
    st, why = _verdict(motion_rad=1.0, protection_rad_=1.0)
    assert "rated speed" in why


def test_protection_level_bias_term_bounds_the_worst_bias_exactly():
    """The bias term ``b sqrt(n lambda_max(H^-1))`` alone (noise-free, so the covariance term is 0):
    a bias vector of norm b sqrt(n) along J's weakest direction moves the fit by exactly that."""
    rng = np.random.default_rng(21)
    for _ in range(20):
        n = int(rng.integers(10, 200))
        J = rng.normal(0, 1, (n, 3)) * rng.uniform(0.2, 3.0, 3)
        U, S, Vt = np.linalg.svd(J, full_matrices=False)
        e = U[:, -1] * TH.bias_px * np.sqrt(n)  # in J's range: the fit absorbs it fully
        H = J.T @ J
        x = np.linalg.solve(H, J.T @ e)
        r = e - J @ x
        assert np.max(np.abs(r)) < 1e-12
        expected = TH.bias_px * np.sqrt(n) / S[-1]  # independent: the smallest singular value
        assert np.linalg.norm(x) == pytest.approx(expected, rel=1e-9)
        assert judge.protection_rad(H, r, TH) == pytest.approx(expected, rel=1e-6)
    # with noise, both terms add: k s sqrt(lam) + b sqrt(n lam), s over n - 3 dof
    n = 50
    J = rng.normal(0, 1, (n, 3))
    r = rng.normal(0, 0.1, n)
    lam = 1 / np.linalg.eigvalsh(J.T @ J)[0]
    s = np.sqrt(np.sum(r**2) / (n - 3))
    ref = TH.protection_k * s * np.sqrt(lam) + TH.bias_px * np.sqrt(n * lam)
    assert judge.protection_rad(J.T @ J, r, TH) == pytest.approx(ref, rel=1e-9)
    # the inlier mask: outliers count neither in n nor in s
    inl = np.ones(n + 5, bool)
    inl[-5:] = False
    r_all = np.concatenate([r, np.full(5, 40.0)])
    assert judge.protection_rad(J.T @ J, r_all, TH, inl) == pytest.approx(ref, rel=1e-9)
    # fewer than 4 points: no bound
    assert judge.protection_rad(J.T @ J, r[:3], TH) == np.inf


# --------------------------------------------------------------------------- survivors of ./run mutate judge


def _scatter_case(seed=3, n_edges=40):
    rng = np.random.default_rng(seed)
    sites = rng.integers(3, 7, n_edges)  # 3 to 6 sites: some edges below min_sites
    group = np.repeat(np.arange(n_edges), sites)
    frac = np.concatenate([np.linspace(0.2, 0.8, k) for k in sites])
    r = rng.normal(0, 0.4, n_edges)[group] + rng.normal(0, 0.05, len(frac))
    inlier = rng.random(len(r)) > 0.1
    return r, group, frac, inlier, sites


def test_edge_scatter_is_local_scatter_over_the_grid_edges():
    r, group, frac, inlier, _ = _scatter_case()
    # an edge key (sensor, family, line, edge) per group, spelled out independently
    sensor, family, index, edge = group % 2, (group // 2) % 2, group // 4, group % 3
    got = judge.edge_scatter_px(r, sensor, family, index, edge, frac, inlier)
    keys = {k: i for i, k in enumerate(sorted(set(zip(sensor, family, index, edge))))}
    g2 = np.array([keys[k] for k in zip(sensor, family, index, edge)])
    ref = judge.local_scatter_px(r, g2, frac, inlier)
    assert got == ref and got[2] > 0


def test_scatter_counts_edges_of_min_sites_and_more():
    # dof = sum over edges with >= 4 inlier sites of (sites - 2): the default min_sites is 4
    r, group, frac, _, sites = _scatter_case(n_edges=60)
    inl = np.ones(len(r), bool)
    _, _, dof = judge.local_scatter_px(r, group, frac, inl)
    assert dof == int(sum(k - 2 for k in sites if k >= 4))
    _, _, dof5 = judge.local_scatter_px(r, group, frac, inl, min_sites=5)
    assert dof5 == int(sum(k - 2 for k in sites if k >= 5)) < dof
    e = judge.edge_scatter_px(r, np.zeros_like(group), np.zeros_like(group), group, np.zeros_like(group), frac, inl)
    assert e[2] == dof


def test_evidence_is_computed_in_float64_whatever_the_input_dtype():
    """float32 or integer inputs are converted to float64 before the compiled kernels: the same
    figures as float64 input of the same values, to the last bit."""
    r, group, frac, inlier, _ = _scatter_case()
    r32, f32 = r.astype(np.float32), frac.astype(np.float32)
    ref = judge.local_scatter_px(r32.astype(float), group, f32.astype(float), inlier)
    assert judge.local_scatter_px(r32, group.astype(np.int32), f32, inlier) == ref
    sensor = np.zeros_like(group)
    ref = judge.edge_scatter_px(r32.astype(float), sensor, sensor, group, sensor, f32.astype(float), inlier)
    assert judge.edge_scatter_px(r32, sensor, sensor, group, sensor, f32, inlier) == ref
    rng = np.random.default_rng(4)
    J = rng.normal(0, 30, (80, 3)).astype(np.float32)
    H32 = (J.T @ J).astype(np.float32)
    res32 = rng.normal(0, 0.1, 80).astype(np.float32)
    ref = judge.protection_rad(H32.astype(float), res32.astype(float), TH)
    assert judge.protection_rad(H32, res32, TH) == ref
    assert judge.protection_rad(H32, res32, TH, inlier=np.ones(80, np.int8)) == ref


def test_sensor_evidence_is_computed_in_float64_whatever_the_input_dtype():
    from gridvision.encoder.solvers import LineObservations  # noqa: F401  (the layout of the points)

    rng = np.random.default_rng(8)
    n = 300
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    d32 = d.astype(np.float32)
    fam = rng.integers(0, 2, n)
    idx = rng.integers(1, 30, n)
    mmpp = rng.uniform(0.09, 0.11, n).astype(np.float32)
    sensor = rng.integers(0, 2, n)
    inl = np.ones(n, bool)
    R = Rotation.from_rotvec([0.1, 0.2, -0.1]).as_matrix()
    args = (fam, idx, None, sensor, inl, 2, np.deg2rad(5.0), np.deg2rad(5.0), 50.0, TH)

    def run(dd, mm):
        a = list(args)
        a[2] = mm
        return judge.sensor_evidence_rad(R, dd, a[0], a[1], a[2], *a[3:])

    ref = run(d32.astype(float), mmpp.astype(float))
    got = run(d32, mmpp)
    for x, y in zip(got, ref):
        assert np.array_equal(x, y)
    assert np.all(np.isfinite(ref[1])) and np.all(ref[0] > 100)


def test_sensor_disagreement_is_one_gauss_newton_step():
    rng = np.random.default_rng(2)
    J = rng.normal(size=(50, 3))
    H = J.T @ J
    g = rng.normal(size=3)
    step = np.linalg.lstsq(J, J @ np.linalg.solve(H, g), rcond=None)[0]  # independent route to H^-1 g
    assert judge.sensor_disagreement_rad(H, g) == pytest.approx(np.linalg.norm(step), rel=1e-10)
    assert judge.sensor_disagreement_rad(H, np.zeros(3)) == 0.0
    assert judge.sensor_disagreement_rad(np.zeros((3, 3)), g) == np.inf  # singular
    assert judge.sensor_disagreement_rad(H, np.array([np.nan, 0, 0])) == np.inf  # not finite
    assert judge.sensor_disagreement_rad(H * 1e-300, g * 1e300) == np.inf  # overflow


def test_code_verdict_margins_are_strict():
    m, per = TH.code_margin_chi2, TH.code_fit_per_line
    assert judge.code_verdict(5.0, 80.0, 3, TH) == "confirm"  # three lines are enough
    assert judge.code_verdict(5.0, 5.0 + m, 6, TH) == "inconclusive"  # exactly the margin: not beyond it
    assert judge.code_verdict(5.0, 5.0 + m + 1e-9, 6, TH) == "confirm"
    assert judge.code_verdict(5.0 + m, 5.0, 6, TH) == "inconclusive"  # exactly the margin: no contradiction
    assert judge.code_verdict(5.0 + m + 1e-9, 5.0, 6, TH) == "contradict"
    assert judge.code_verdict(per * 6, per * 6 + m + 1, 6, TH) == "confirm"  # at the fit limit: still read
    assert judge.code_verdict(per * 6 + 1e-9, per * 6 + m + 1, 6, TH) == "inconclusive"
    assert judge.code_verdict(np.nan, 5.0, 6, TH) == "inconclusive"


def test_motion_allowance_figures():
    v, a, dt = 2.0, 30.0, 0.01
    sm = TH.speed_margin
    assert judge.motion_allowance_rad(dt, v, a, False, TH) == pytest.approx(sm * v * dt, rel=1e-12)
    # with a velocity, the acceleration term; dt_velocity defaults to 0
    assert judge.motion_allowance_rad(dt, v, a, True, TH) == pytest.approx(sm * 0.5 * a * dt * dt, rel=1e-12)
    assert judge.motion_allowance_rad(dt, v, a, True, TH, 0.02) == pytest.approx(sm * 0.5 * a * dt * 0.03, rel=1e-12)
    # capped at 2 v dt (full speed one way to full speed the other)
    assert judge.motion_allowance_rad(dt, v, 1e6, True, TH) == pytest.approx(sm * 2 * v * dt, rel=1e-12)
    assert judge.motion_allowance_rad(-1.0, v, a, False, TH) == 0.0


def test_verdict_reasons_read_in_full():
    assert judge.verdict(**{k: v for k, v in GOOD.items() if k != "protection_rad_"}) == ("ok", "")  # default 0
    lim = TH.residual_floor_px
    assert _verdict(residual_px=lim, scatter_px=1e-4)[0] == "ok"  # at the limit: not beyond it
    assert _verdict(residual_px=0.2, scatter_px=0.05) == (
        "lost",
        "residual 0.200 px exceeds 0.150 px (3 x the 0.050 px scatter the image shows along each line): "
        "the grid model does not explain the image",
    )
    assert _verdict(residual_px=0.2, scatter_px=np.nan) == (
        "lost",
        "residual 0.200 px exceeds 0.060 px (no grid edge had enough points to show the image's scatter): "
        "the grid model does not explain the image",
    )
    assert _verdict(codes="contradict") == (
        "lost",
        "the line codes contradict the grid identity (another identity reads better)",
    )
    assert _verdict(sensors=[("Q2", np.deg2rad(0.5), np.deg2rad(0.1))]) == (
        "lost",
        "Q2's own fit is 0.500 deg from the joint fit (allowed 0.100 deg): the sensors disagree",
    )
    assert _verdict(motion_rad=np.deg2rad(2.0), motion_allowed_rad=np.deg2rad(1.0)) == (
        "lost",
        "moved 2.000 deg from the motion expected since the last ok frame, more than the rated speed and "
        "acceleration allow (1.000 deg)",
    )
    assert _verdict(protection_rad_=np.deg2rad(0.75)) == (
        "lost",
        "protection level 0.750 deg exceeds the alert limit 0.5 deg: the geometry or the noise leaves the "
        "pose too uncertain",
    )


def test_ambiguous_evidence_fault_asks_for_the_evidence_of_an_ok_frame():
    """An ambiguous frame needs what an ok one needs but its identity (issue 19): at least
    ambiguous_min_nodes (4) nodes and 2 x min_sensor_points (24) line points in all, a finite
    scatter, and the fit's RMS over every point within the residual limit
    min(max(floor 0.06, 3 x scatter), 0.6) px.  Each limit checked on both sides, each reason
    in full."""
    th = judge.Thresholds()
    ok = dict(points={"Q1": 12, "Q2": 12}, nodes={"Q1": 2, "Q2": 2}, scatter_px=0.01, th=th)
    assert judge.ambiguous_evidence_fault(**ok) == ""  # the default fit RMS is 0 (not given)
    assert judge.ambiguous_evidence_fault(**ok, fit_rms_px=0.06) == ""  # at the floor exactly
    few = "identity not settled and too little evidence to name what the pose is right modulo: "
    assert judge.ambiguous_evidence_fault(**{**ok, "points": {"Q1": 12, "Q2": 11}}) == (
        few + "23 line points, 4 nodes (an ambiguous frame needs 4 nodes and 24 points)"
    )
    assert judge.ambiguous_evidence_fault(**{**ok, "nodes": {"Q1": 3}}) == (
        few + "24 line points, 3 nodes (an ambiguous frame needs 4 nodes and 24 points)"
    )
    assert judge.ambiguous_evidence_fault(**{**ok, "points": {}, "nodes": {}}) == (
        few + "0 line points, 0 nodes (an ambiguous frame needs 4 nodes and 24 points)"
    )
    assert judge.ambiguous_evidence_fault(**{**ok, "nodes": {"Q1": 4}}) == ""  # nodes from one sensor count
    assert judge.ambiguous_evidence_fault(**{**ok, "scatter_px": float("nan")}) == (
        "identity not settled, and no grid edge had enough points to show the image's scatter: "
        "the residual is not evidence enough for an ambiguous pose"
    )
    # the limit: 3 x scatter above the floor, capped at 0.6 px
    assert judge.ambiguous_evidence_fault(**{**ok, "scatter_px": 0.05}, fit_rms_px=0.15) == ""
    assert judge.ambiguous_evidence_fault(**{**ok, "scatter_px": 0.05}, fit_rms_px=0.1501) == (
        "identity not settled, and the fit's RMS residual over all its points, 0.150 px, exceeds 0.150 px "
        "(3 x the 0.050 px scatter the image shows): the grid model does not explain every sensor's image"
    )
    assert judge.ambiguous_evidence_fault(**ok, fit_rms_px=0.0601).startswith(
        "identity not settled, and the fit's RMS residual over all its points, 0.060 px, exceeds 0.060 px"
    )
    assert judge.ambiguous_evidence_fault(**{**ok, "scatter_px": 1.0}, fit_rms_px=0.6) == ""
    assert "exceeds 0.600 px" in judge.ambiguous_evidence_fault(**{**ok, "scatter_px": 1.0}, fit_rms_px=0.61)
    assert judge.ambiguous_evidence_fault(**ok, fit_rms_px=float("nan")) != ""  # NaN is not within


def test_verdict_rig_term_branch_names_calibration_only_when_the_rig_carries_the_level():
    """Past the alert limit (0.5 deg), the reason says to calibrate when more than half of the
    protection level is the rig file's (rig_limited), in full; at the limit exactly, or with the
    rig's share at half or less, it does not; within the limit the frame is ok."""
    th = judge.Thresholds()
    kw = dict(
        residual_px=0.01,
        scatter_px=0.01,
        sensors=[],
        codes="n/a",
        motion_rad=float("nan"),
        motion_allowed_rad=float("nan"),
        identity_known=True,
        identity_why="",
        th=th,
    )
    s, why = judge.verdict(**kw, protection_rad_=math.radians(0.9), rig_rad_=math.radians(0.6))
    assert s == "lost" and judge.rig_limited(why)
    assert why == (
        "protection level 0.900 deg exceeds the alert limit 0.5 deg, 0.600 deg of it from the rig file's "
        "stated uncertainty ([uncertainty]): calibrate the rig (gridvision calibrate --home) or state its "
        "measured tolerances"
    )
    s, why = judge.verdict(**kw, protection_rad_=math.radians(0.9), rig_rad_=math.radians(0.45))  # exactly half
    assert (
        s == "lost"
        and not judge.rig_limited(why)
        and why
        == (
            "protection level 0.900 deg exceeds the alert limit 0.5 deg: the geometry or the noise leaves the pose "
            "too uncertain"
        )
    )
    assert judge.verdict(**kw, protection_rad_=math.radians(0.5), rig_rad_=math.radians(0.5))[0] == "ok"
    assert judge.verdict(**kw, protection_rad_=math.radians(0.3), rig_rad_=math.radians(0.29)) == ("ok", "")
    assert not judge.rig_limited("protection level 0.900 deg exceeds the alert limit 0.5 deg: the geometry")
