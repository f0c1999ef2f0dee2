"""Recovery on rendered frames: accuracy, statuses, robustness.  Truth comes from the
trajectory that rendered the frames; recovery sees only images and the rig."""

import dataclasses

import numpy as np
import pytest

from gridvision.core import conventions as cv
from gridvision.encoder.tracking import RecoverConfig, Tracker, search_radius_px
from gridvision.motion.trajectory import random_cone, table2
from gridvision.render import RigRenderer
from gridvision.rig.spec import CodingSpec, IlluminationSpec, NoiseSpec, Window, preset

from _geometry import pinhole
from tolerances import (
    FIT_STD_DEG,
    FULL_FRAME_ACQUISITION_DEG,
    NOISE_FREE_MAX_DEG,
    NOISY_MAX_DEG,
    NOISY_RESIDUAL_PX,
    NOISY_RMS_DEG,
    PATENT_VS_LSQ_DEG,
    SINGLE_SENSOR_MAX_DEG,
    WRONG_OK_DEG,
)


def noisy(rig, sigma=2.0, blur=0.7, seed=1):
    return dataclasses.replace(
        rig, noise=NoiseSpec(read_noise_dn=sigma, seed=seed), blur=dataclasses.replace(rig.blur, defocus_sigma_px=blur)
    )


def rated(rig, speed_deg_s=100.0, accel_deg_s2=400.0):
    """The rig rated for the test's motion (Table 2: 78 deg/s, 400 deg/s^2 at most): the judge
    bounds each frame's motion by the rig's ratings, and a rig rated far beyond its motion at a
    low frame rate cannot settle the grid's identity by continuity."""
    return dataclasses.replace(rig, rated_speed_deg_s=speed_deg_s, rated_accel_deg_s2=accel_deg_s2)


def track(rig, traj, config=None, init=True, every=1, n_frames=None):
    """Render and recover ``traj`` through the one sequence driver; (estimate, error deg) per
    frame, the error computed with scipy (independent of gridvision's rotation helpers).
    ``config`` a list of configs: the frames rendered once and tracked by one tracker each, a
    list of results in the same order."""
    from scipy.spatial.transform import Rotation

    from gridvision.encoder.sequence import drive
    from gridvision.motion.trajectory import truth_velocity
    from gridvision.render.frames import rendered

    configs = config if isinstance(config, list) else [config]
    # a start from the truth knows its state: pose and angular velocity
    trackers = {
        k: Tracker(
            rig,
            c,
            init_R=traj.R_stator_from_rotor[0] if init else None,
            init_w_rad_s=truth_velocity(traj.R_stator_from_rotor, traj.t_s) if init else None,
        )
        for k, c in enumerate(configs)
    }
    out = [[] for _ in configs]
    for step in drive(rendered(rig, traj, frames=range(0, n_frames or len(traj), every)), trackers):
        R_true = traj.R_stator_from_rotor[step.frame.index]
        for k in trackers:
            est = step.estimates[k]
            err = (
                np.rad2deg(
                    (Rotation.from_matrix(est.R_stator_from_rotor) * Rotation.from_matrix(R_true).inv()).magnitude()
                )
                if est.R_stator_from_rotor is not None
                else np.nan
            )
            out[k].append((est, err))
    return out if isinstance(config, list) else out[0]


def test_noise_free_tracking_meets_target():
    res = track(preset("patent-dual"), table2(("XYz",), frame_rate_hz=30.0))
    assert all(e.status == "ok" for e, _ in res)
    assert max(err for _, err in res) < NOISE_FREE_MAX_DEG


def test_noisy_tracking_meets_target_both_window_modes():
    traj = table2(("Yz",), frame_rate_hz=30.0)
    windows = ("quarter", "full")
    for window, res in zip(
        windows, track(noisy(preset("patent-dual")), traj, [RecoverConfig(window=w) for w in windows])
    ):
        errs = np.array([err for _, err in res])
        assert all(e.status == "ok" for e, _ in res), window
        assert np.sqrt(np.mean(errs**2)) < NOISY_RMS_DEG and errs.max() < NOISY_MAX_DEG, window
        est = res[10][0]
        assert est.residual_px < NOISY_RESIDUAL_PX and all(v > 0 for v in est.nodes.values())
        assert all(np.isfinite(est.std_deg)) and max(est.std_deg) < FIT_STD_DEG


@pytest.mark.slow
def test_a_distorted_mis_mounted_rig_tracks_with_its_own_model_and_never_ok_with_the_nominal():
    # patent-dual-misbuilt: k1 = -0.15, 1 deg tilts, 0.3 mm shifts, focal 2 % off, principal points 3 px off
    true = rated(preset("patent-dual-misbuilt"))
    traj = table2(("XYz",), frame_rate_hz=30.0)
    res = track(true, traj, RecoverConfig(window="quarter"))
    errs = np.array([err for _, err in res])
    assert all(e.status == "ok" for e, _ in res)
    assert np.sqrt(np.mean(errs**2)) < NOISY_RMS_DEG and errs.max() < NOISY_MAX_DEG
    solvers = ("lsq", "patent")
    for solver, res in zip(
        solvers, track(true, traj, [RecoverConfig(solver=s, window="full") for s in solvers], every=3)
    ):
        assert all(e.status in ("ok", "ambiguous") for e, _ in res), solver
        assert max(err for _, err in res) < NOISY_MAX_DEG
    # the same frames through the nominal model: whatever comes back ok is within its protection level
    from gridvision.encoder.sequence import drive
    from gridvision.render.frames import rendered

    trk = Tracker(rated(preset("patent-dual")), init_R=traj.R_stator_from_rotor[0])
    for step in drive(rendered(true, traj, frames=range(0, len(traj), 6)), {"t": trk}):
        est = step.estimates["t"]
        if est.status == "ok":
            err = np.rad2deg(
                cv.angle_between_rotations(est.R_stator_from_rotor, traj.R_stator_from_rotor[step.frame.index])
            )
            assert err <= est.protection_deg


def test_patent_closed_forms_agree_with_least_squares():
    traj = table2(("XY",), frame_rate_hz=30.0)
    lsq, pat = track(rated(preset("patent-dual")), traj, [RecoverConfig(solver="lsq"), RecoverConfig(solver="patent")])
    for (a, _), (b, _) in zip(lsq, pat):
        assert a.status == b.status == "ok" and b.solver == "patent"
        ang = np.rad2deg(cv.angle_between_rotations(a.R_stator_from_rotor, b.R_stator_from_rotor))
        assert ang < PATENT_VS_LSQ_DEG


@pytest.mark.slow
def test_patent_single_sensor_closed_form_is_judged_by_the_image():
    # one sensor on the XY-plane gets cos Theta from the unit norm (eq. 1): ill-conditioned
    # when the shaft is near the XY-plane (Theta ~ 90 deg).  On XYz the closed form alone is
    # tenths of a degree off; the image shows it (residuals) and so does its own protection
    # level: no frame may come out ok with a wrong answer
    from gridvision.encoder.judge import Thresholds

    traj = table2(("XYz",), frame_rate_hz=30.0)
    rig = rated(preset("patent-single"))
    # with the judge's image and alert tests off (the second tracker) every frame is "ok": the
    # protection level from the closed forms' own sensitivity still bounds every error, and the
    # errors are real
    off = Thresholds(residual_floor_px=1e9, max_residual_px=1e9, alert_limit_deg=1e9)
    res, res_off = track(rig, traj, [RecoverConfig(solver="patent"), RecoverConfig(solver="patent", thresholds=off)])
    assert all(e.status != "ok" or err <= e.protection_deg for e, err in res)
    assert any(e.status == "lost" and ("residual" in e.reason or "protection level" in e.reason) for e, _ in res)
    res = res_off
    assert all(e.status == "ok" and err <= e.protection_deg for e, err in res)
    assert max(err for _, err in res) > NOISY_MAX_DEG


def test_plain_grid_acquisition_is_ambiguous_in_spin_only():
    rig = noisy(preset("patent-dual"))
    traj = random_cone(6, 45.0, seed=21)
    sym = np.deg2rad(rig.grid.d_beta_deg)
    r = RigRenderer(rig)
    full = {c.name: Window.full(192, 165) for c in rig.cameras}
    for i, R in enumerate(traj.R_stator_from_rotor):
        est = Tracker(rig).step({k: (v, full[k]) for k, v in r.render(R, i).items()})
        assert est.status == "ambiguous" and est.spin_ambiguity_deg == 5.0
        assert "modulo 5 deg" in est.reason
        # the shaft is absolute; the spin is right modulo d_beta
        shaft = np.arccos(np.clip(est.R_stator_from_rotor[:, 0] @ R[:, 0], -1, 1))
        assert np.rad2deg(shaft) < FULL_FRAME_ACQUISITION_DEG
        best = min(
            cv.angle_between_rotations(est.R_stator_from_rotor @ cv.matrix_from_rotvec([m * sym, 0, 0]), R)
            for m in range(72)
        )
        assert np.rad2deg(best) < FULL_FRAME_ACQUISITION_DEG


def test_coded_grid_acquisition_is_absolute():
    base = preset("patent-dual")
    rig = noisy(dataclasses.replace(base, grid=dataclasses.replace(base.grid, coding=CodingSpec(kind="grey"))))
    traj = random_cone(8, 45.0, seed=22)
    r = RigRenderer(rig)
    full = {c.name: Window.full(192, 165) for c in rig.cameras}
    n_ok = 0
    for i, R in enumerate(traj.R_stator_from_rotor):
        est = Tracker(rig).step({k: (v, full[k]) for k, v in r.render(R, i).items()})
        assert est.status in ("ok", "ambiguous")
        if est.status == "ok":
            n_ok += 1
            assert np.rad2deg(cv.angle_between_rotations(est.R_stator_from_rotor, R)) < FULL_FRAME_ACQUISITION_DEG
    assert n_ok >= 6


def test_a_jump_beyond_the_search_radius_never_reports_a_wrong_ok():
    rig = preset("patent-dual")
    r = RigRenderer(rig)
    full = {c.name: Window.full(192, 165) for c in rig.cameras}
    dt = 1 / 480
    # r_m in degrees of a turn about Z, which moves Q1's view along its rows: px over the
    # independent pinhole's px per mm of surface, over the radius
    r_m, _ = search_radius_px(rig, rig.cameras[0], dt)
    fx = pinhole(rig, rig.sensors[0])[2]
    r_m_deg = np.rad2deg(r_m / (fx / rig.sensors[0].working_distance_mm) / rig.radius_mm)
    R0 = np.eye(3)

    def jump(deg):
        R1 = cv.matrix_from_rotvec(np.deg2rad([0.0, 0.0, deg]))
        trk = Tracker(rig, init_R=R0)
        trk.step({k: (v, full[k]) for k, v in r.render(R0).items()}, 0.0)
        est = trk.step({k: (v, full[k]) for k, v in r.render(R1).items()}, dt)
        err = (
            np.rad2deg(cv.angle_between_rotations(est.R_stator_from_rotor, R1))
            if est.R_stator_from_rotor is not None
            else np.inf
        )
        return est, err

    # the control: 0.5 deg in 1/480 s (240 deg/s, under the rated 360) is within r_m and is
    # tracked, so what follows is not passed by losing every frame
    est, err = jump(0.5)
    assert est.status == "ok" and err < NOISE_FREE_MAX_DEG, est.reason
    assert 0.5 < rig.rated_speed_deg_s * dt < r_m_deg
    for deg in (3.0, 7.0, 20.0):
        assert deg > r_m_deg
        est, err = jump(deg)
        if est.status == "ok":
            assert err < WRONG_OK_DEG
        else:
            assert est.status == "lost" and est.reason
    # four cells in one frame: the tracker must see that it has lost the grid
    assert est.status == "lost"


def test_rated_speed_tracking_never_loses_lock():
    from gridvision.motion.trajectory import constant_rate

    rig = noisy(preset("patent-dual"))
    cam = rig.cameras[0]
    fps = 480.0
    r_m, within = search_radius_px(rig, cam, 1 / fps)
    assert within
    # spun up within the rated acceleration (cosine ramp: peak pi/2 v / ramp), from rest
    ramp_s = np.pi / 2 * rig.rated_speed_deg_s / rig.rated_accel_deg_s2
    # a spin about the (tilted) shaft keeps the joint in its feasible cone, as a real joint's does
    R0 = random_cone(1, 20.0, seed=2).R_stator_from_rotor[0]
    traj = constant_rate(tuple(R0[:, 0]), rig.rated_speed_deg_s, ramp_s + 0.05, fps, ramp_s=ramp_s, start=R0)
    res = track(rig, traj)
    assert all(e.status == "ok" for e, _ in res)
    assert max(err for _, err in res) < NOISY_MAX_DEG


@pytest.mark.slow
def test_occlusion_highlight_and_print_defects():
    base = preset("patent-dual")
    rig = noisy(
        dataclasses.replace(
            base,
            illumination=IlluminationSpec(
                spot_amplitude=0.8, spot_center_px=(110.0, 70.0), spot_sigma_px=6.0, vignetting=0.3
            ),
            grid=dataclasses.replace(base.grid, defect_count=3000, defect_radius_mm=0.4),
        )
    )
    # the first half of the XY group (98 of its 196 frames at 30 fps: the print defects take the
    # renderer's general path, about 0.1 s a frame pair)
    res = track(rated(rig), table2(("XY",), frame_rate_hz=30.0), n_frames=98)
    errs = np.array([err for e, err in res if e.status == "ok"])
    assert len(res) == 98 and len(errs) == len(res) and errs.max() < NOISY_MAX_DEG


def test_sixteen_bit_input_and_a_missing_sensor():
    base = preset("patent-dual")
    sensors = tuple(dataclasses.replace(s, bit_depth=12) for s in base.sensors)
    rig = rated(noisy(dataclasses.replace(base, sensors=sensors), sigma=30.0))
    traj = table2(("z",), frame_rate_hz=30.0)
    res = track(rig, traj)
    assert all(e.status == "ok" for e, _ in res) and max(err for _, err in res) < NOISY_MAX_DEG
    # one sensor's frame missing: the other still tracks
    r = RigRenderer(rig)
    trk = Tracker(rig, init_R=traj.R_stator_from_rotor[0])
    for i in range(4):
        f = r.render(traj.R_stator_from_rotor[i], i)
        est = trk.step({"Q1": (f["Q1"], Window.full(192, 165))}, traj.t_s[i])
        assert est.status == "ok" and "Q2" not in est.points
        err = np.rad2deg(cv.angle_between_rotations(est.R_stator_from_rotor, traj.R_stator_from_rotor[i]))
        assert err < SINGLE_SENSOR_MAX_DEG


def test_config_validation():
    with pytest.raises(ValueError, match="window"):
        RecoverConfig(window="half")
    with pytest.raises(ValueError, match="solver"):
        RecoverConfig(solver="magic")
