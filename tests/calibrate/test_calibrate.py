"""Calibration: the bundle adjustment inverts the camera's forward model (points made by
Camera.project of the grid's lines at known poses), the stator-frame gauge, the observability
warnings, and the command on a rendered recording of a mis-built rig."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.calibrate.bundle import (
    PARAMETERS,
    Association,
    _sensor_params,
    adjust,
    calibrated_rig,
    observability_warnings,
)
from gridvision.motion.trajectory import wander
from gridvision.rig.spec import BlurSpec, NoiseSpec, load_rig, preset

NOMINAL = preset("patent-dual")
TRUE = dataclasses.replace(preset("patent-dual-misbuilt"), noise=NoiseSpec(), blur=BlurSpec())


def synthetic_association(rig, R_stator_from_rotor, per_line=12, seed=0, R_start=None):
    """Line points exactly where ``rig``'s cameras image the grid's lines at the given poses:
    for every line near each sensor's view, points along it, kept where Camera.visible."""
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    rng = np.random.default_rng(seed)
    cols = {k: [] for k in ("frame", "sensor", "uv", "family", "index")}
    for f, R in enumerate(R_stator_from_rotor):
        for s, cam in enumerate(rig.cameras):
            q_rot = R.T @ cam.q_stator
            a0 = np.arccos(np.clip(q_rot[0], -1, 1))
            b0 = np.arctan2(q_rot[2], q_rot[1])
            for fam in (0, 1):
                for k in range(-4, 5):
                    t = rng.uniform(-0.35, 0.35, per_line)  # rad along the line, around the view
                    if fam == 0:
                        idx = int(np.round(a0 / da)) + k
                        if not 1 <= idx <= g.n_alpha_lines:
                            continue
                        a, b = np.full(per_line, idx * da), b0 + t / max(np.sin(idx * da), 1e-3)
                    else:
                        idx = (int(np.round(b0 / db)) + k) % g.n_beta_lines
                        a, b = a0 + t, np.full(per_line, idx * db)
                    d = np.stack([np.cos(a), np.sin(a) * np.cos(b), np.sin(a) * np.sin(b)], -1)
                    p = rig.radius_mm * d @ R.T
                    vis = cam.visible(p)
                    uv, _ = cam.project(p[vis])
                    n = int(vis.sum())
                    cols["frame"].append(np.full(n, f))
                    cols["sensor"].append(np.full(n, s))
                    cols["uv"].append(uv)
                    cols["family"].append(np.full(n, fam))
                    cols["index"].append(np.full(n, idx))
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    m = len(R_stator_from_rotor)
    start = R_stator_from_rotor if R_start is None else R_start
    mmpp = np.full(len(cat["frame"]), 60.0 / 581.8)  # nominal surface mm per px
    return Association(
        cat["frame"],
        cat["sensor"],
        cat["uv"].reshape(-1, 2),
        cat["family"],
        cat["index"],
        mmpp,
        np.asarray(start),
        np.arange(m),
        np.zeros(m),
    )


def _poses(n=40, seed=5):
    return wander(duration_s=6.0, frame_rate_hz=n / 6.0, tilt_deg=30.0, spin_deg=90.0, seed=seed).R_stator_from_rotor


def test_adjustment_inverts_the_forward_model_of_a_misbuilt_rig():
    R = _poses()
    # the starting poses are 0.3 deg off, as a nominal rig's fit leaves them
    start = Rotation.from_rotvec(np.random.default_rng(1).normal(0, 0.003, (len(R), 3))) * Rotation.from_matrix(R)
    start = start.as_matrix()
    start[0] = R[0]
    assoc = synthetic_association(TRUE, R, R_start=start)
    params, poses, sigma, share, res, _ = adjust(NOMINAL, assoc, home=R[0])
    assert np.sqrt(np.mean(res**2)) < 2e-3
    # every frame's pose, in the true stator frame (home fixes it)
    err = np.rad2deg((Rotation.from_matrix(poses) * Rotation.from_matrix(R).inv()).magnitude())
    assert err.max() < 2e-3
    # the calibrated cameras image the sphere where the true ones do (pixel -> sphere -> pixel)
    cal = calibrated_rig(NOMINAL, params)
    for ct, cc in zip(TRUE.cameras, cal.cameras):
        uv = np.stack(np.meshgrid(np.linspace(10, 181, 12), np.linspace(10, 154, 10)), -1).reshape(-1, 2)
        p, _ = ct.intersect_sphere(uv)
        assert np.abs(cc.project(p)[0] - uv).max() < 0.05
    # the well-seen parameters come back: distortion and the principal point
    for name in ("Q1", "Q2"):
        x_true = dict(zip(PARAMETERS, _sensor_params(TRUE.camera(name))))
        x_cal = dict(zip(PARAMETERS, params[name]))
        assert abs(x_cal["k1"] - x_true["k1"]) < 0.02
        assert abs(x_cal["rot_z"] - x_true["rot_z"]) < 0.05
        assert all(np.isfinite(sigma[name][:14])) and all(sigma[name][:14] > 0)


@pytest.mark.slow
def test_without_home_the_poses_are_the_truth_up_to_one_constant_rotation():
    R = _poses(30, seed=6)
    assoc = synthetic_association(TRUE, R)
    params, poses, _, _, res, _ = adjust(NOMINAL, assoc, home=None)
    assert np.sqrt(np.mean(res**2)) < 2e-3
    D = Rotation.from_matrix(poses) * Rotation.from_matrix(R).inv()
    G = D.mean()
    assert np.rad2deg((G.inv() * D).magnitude()).max() < 2e-3
    # the gauge: the sensors' mean mounting rotation, in the stator frame, is zero
    mean = sum(c.R_stator_from_nominal_cam @ params[c.name][:3] for c in NOMINAL.cameras) / 2
    assert np.abs(mean).max() < 1e-3
    assert G.magnitude() > np.deg2rad(0.1)  # and the true stator frame is that far away: not observable


@pytest.mark.slow
def test_a_recording_without_motion_warns_that_the_mounting_is_not_observable():
    R = np.repeat(_poses(2)[:1], 6, axis=0)
    assoc = synthetic_association(TRUE, R)
    _, _, _, share, _, _ = adjust(NOMINAL, assoc, home=R[0])
    warnings = observability_warnings(NOMINAL, share)
    names = {w.split(" ")[0] for w in warnings}
    assert {"Q1.off_z", "Q2.off_z"} <= names
    assert all("turn the ball" in w or "measure" in w for w in warnings)
    # a moving recording sees the distortion: k1 is never among its warnings
    _, _, _, share, _, _ = adjust(NOMINAL, synthetic_association(TRUE, _poses()), home=_poses()[0])
    assert not any(w.split(" ")[0].endswith(".k1") for w in observability_warnings(NOMINAL, share))


@pytest.mark.slow
def test_calibrate_command_on_a_rendered_recording(tmp_path, capsys):
    """The command as a user types it (in this process: ``gridvision.cli.main``), on the real-rig
    tutorial's recording: a 1.2 s hand motion of the mis-built rig at 50 fps, 61 frames."""
    from gridvision.cli import main
    from gridvision.motion.trajectory import load_trajectory
    from gridvision.render.dataset import render_dataset

    traj = tmp_path / "hand.toml"
    traj.write_text('[trajectory]\nkind = "hand"\nframe_rate_hz = 50.0\nduration_s = 1.2\nseed = 3\n')
    rec = tmp_path / "rec"
    render_dataset(preset("patent-dual-misbuilt"), load_trajectory(traj), rec)
    out, rep = tmp_path / "cal.toml", tmp_path / "report"
    args = ["calibrate", str(rec), "--rig", "patent-dual", "--out", str(out), "--report", str(rep)]
    args += ["--home", "1,0,0,0", "--no-progress"]
    capsys.readouterr()
    assert main(args) == 0
    stdout = capsys.readouterr().out
    cal = load_rig(out)
    assert [c.name for c in cal.cameras] == ["Q1", "Q2"] and all(c.distorted for c in cal.cameras)
    assert {p.name for p in rep.iterdir()} >= {
        "report.md",
        "calibration.json",
        "residuals_Q1.png",
        "residuals_Q2.png",
        "coverage.png",
    }
    text = (rep / "report.md").read_text()
    assert "| Q1 | k1 |" in text and "Stator frame (home)" in text
    # the frames' 0.7 px blur, which the nominal rig (0 px) does not know, estimated and written
    assert cal.blur.defocus_sigma_px == pytest.approx(0.7, abs=0.03)
    assert f"- Defocus blur: sigma {cal.blur.defocus_sigma_px:.3f} px (nominal 0 px), from the line profiles" in text
    assert stdout.splitlines()[0].endswith(f"; defocus blur sigma {cal.blur.defocus_sigma_px:g} px (estimated)")
    after = float(stdout.split("->")[1].split("px")[0])
    assert after < 0.05
    # nothing replaced without --force
    before = out.read_text()
    assert main(args) == 2 and "--force" in capsys.readouterr().err and out.read_text() == before
    # a second, fast recording: the calibrated rig recovers it within 2x of the true rig's error
    from gridvision.encoder.sequence import drive
    from gridvision.encoder.tracking import Tracker
    from gridvision.render.frames import rendered

    check = wander(duration_s=0.3, frame_rate_hz=250.0, tilt_deg=30.0, spin_deg=90.0, seed=11)
    truth = preset("patent-dual-misbuilt")
    rms = {}
    for name, rig in (("true", truth), ("calibrated", cal)):
        trk = Tracker(rig, init_R=check.R_stator_from_rotor[0])
        errs = []
        for step in drive(rendered(truth, check), {"t": trk}):
            est = step.estimates["t"]
            assert est.status == "ok", (name, est.reason)
            errs.append(
                (
                    Rotation.from_matrix(est.R_stator_from_rotor)
                    * Rotation.from_matrix(check.R_stator_from_rotor[step.frame.index]).inv()
                ).magnitude()
            )
        rms[name] = np.sqrt(np.mean(np.square(errs)))
    assert rms["calibrated"] < 2.0 * rms["true"], rms


@pytest.mark.parametrize("bad, why", [(["--home", "1,0,0"], "quaternion"), (["--fix", "k9"], "not a parameter")])
def test_calibrate_refuses_bad_options(tmp_path, capsys, bad, why):
    from gridvision.cli import main

    try:
        code = main(["calibrate", str(tmp_path), "--rig", "patent-dual", "--out", str(tmp_path / "x.toml"), *bad])
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    assert code == 2 and why in capsys.readouterr().err


def _tilted(rig):
    """``rig`` with its sensors moved off the axes and rolled: nominal rotations that are not
    symmetric matrices (the presets' are), so a row and a column of one differ."""
    moves = {
        "Q1": dict(plane="direction", direction=(0.2, 0.9, 0.35), roll_deg=70.0),
        "Q2": dict(plane="direction", direction=(0.15, 0.3, 0.95), roll_deg=-60.0),
    }
    return dataclasses.replace(rig, sensors=tuple(dataclasses.replace(s, **moves[s.name]) for s in rig.sensors))


def test_the_gauge_holds_the_mean_mounting_rotation_of_asymmetric_sensors():
    """issue 21: gauge rows taken from R[i, :] in place of R[:, i] passed on the presets, whose
    nominal rotations are symmetric.  The mean mounting rotation in the stator frame,
    (1/n) sum_s R_nom_s rot_s, is held at zero whatever the sensors' rotations."""
    nominal, true = _tilted(NOMINAL), _tilted(TRUE)
    for c in nominal.cameras:
        Rn = c.R_stator_from_nominal_cam
        assert np.abs(Rn - Rn.T).max() > 0.3  # the test means something
    R = _poses(30, seed=6)
    params, poses, _, _, res, _ = adjust(nominal, synthetic_association(true, R), home=None)
    assert np.sqrt(np.mean(res**2)) < 2e-3
    mean = sum(c.R_stator_from_nominal_cam @ params[c.name][:3] for c in nominal.cameras) / 2
    assert np.abs(mean).max() < 1e-3
    D = Rotation.from_matrix(poses) * Rotation.from_matrix(R).inv()
    assert np.rad2deg((D.mean().inv() * D).magnitude()).max() < 2e-3


def test_calibrate_draws_no_progress_bar_when_stderr_is_not_a_terminal(tmp_path, monkeypatch, capsys):
    """issue 21: the bar went into log files.  The stages' bars are drawn on a terminal only."""
    import gridvision.calibrate.bundle as gcal
    from gridvision.cli import main
    from gridvision.motion.trajectory import table2
    from gridvision.render.dataset import render_dataset

    render_dataset(NOMINAL, table2(("X",), frame_rate_hz=30.0, dwell_s=0.1, transition_s=0.2), tmp_path / "rec")

    class Stop(Exception):
        pass

    def fake(rig, frames, progress_factory=None, **kw):
        step = progress_factory("associate")
        assert step is not None  # a bar was asked for (no --no-progress)
        for i in range(5):
            step(i)
        raise Stop

    monkeypatch.setattr(gcal, "calibrate", fake)
    with pytest.raises(Stop):
        main(["calibrate", str(tmp_path / "rec"), "--rig", "patent-dual", "--out", str(tmp_path / "c.toml")])
    err = capsys.readouterr().err
    assert "calibrate: associate" not in err and "frame/s" not in err and "\r" not in err, err
