"""The photometric refinement (gridvision.encoder.refine, ``--refine photometric``).

Reference values come from outside the code under test: the truth each frame was rendered at,
the spread of many noisy renders (drawn by the renderer's own noise, not by the model), the
Cramér-Rao bound (gridvision.limit, checked against an independent ML fit in
tests/limit/test_limit.py), and the same frames tracked without the refinement.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gridvision import limit
from gridvision.core.conventions import angle_between_rotations, exp_so3, log_so3
from gridvision.encoder import refine as rf
from gridvision.encoder.sequence import drive
from gridvision.encoder.tracking import RecoverConfig, Tracker
from gridvision.motion.trajectory import truth_velocity
from gridvision.render import RigRenderer
from gridvision.render.expected import ExpectedImage, SensorModels
from gridvision.render.frames import rendered
from gridvision.rig import preset, with_sensor_noise
from gridvision.tools.limitbench import spin_trajectory

R0 = limit.inclined_pose(20.0, 13.3)
START = exp_so3(np.array([3e-5, -2e-5, 4e-5]))  # ~0.003 deg: a solver's typical error


def _window_pixels(frames, wins):
    return {n: frames[n][w.slices] for n, w in wins.items()}


def test_the_refinement_reaches_the_bound_on_noisy_renders_of_one_pose():
    """40 noisy renders (2 DN, 0.7 px blur, quarter windows), each refined from a start 0.003 deg
    off: the mean squared error's trace is the bound's, within its sampling spread, and the
    estimate has no bias beyond that spread."""
    rig = with_sensor_noise(preset("patent-dual"))
    wins = limit.readout_windows(rig, R0, "quarter")
    C = limit.crlb(rig, R0, wins)
    model = ExpectedImage(rig, wins, SensorModels(rig))
    r = RigRenderer(rig)
    errs = []
    for k in range(40):
        ref = rf.photometric_refine(model, _window_pixels(r.render(R0, frame_index=k), wins), START @ R0)
        assert ref.R_stator_from_rotor is not None, ref.why
        errs.append(log_so3(ref.R_stator_from_rotor @ R0.T))
    errs = np.array(errs)
    ratio = float(np.trace(errs.T @ errs / len(errs)) / np.trace(C))
    sd = math.sqrt(2.0 * np.trace(C @ C) / len(errs)) / np.trace(C)
    assert abs(ratio - 1.0) < 3.5 * sd + 0.1, (ratio, sd)  # 0.1: the model's own discretisation
    assert np.linalg.norm(errs.mean(0)) < 3.0 * math.sqrt(np.trace(C) / len(errs))
    # and the start's error is gone: 0.003 deg against a bound of 0.0002 deg
    assert math.degrees(math.sqrt(float((errs**2).sum(1).mean()))) < 0.25 * math.degrees(np.linalg.norm(log_so3(START)))


def test_gain_and_offset_that_drifted_from_the_rig_file_are_estimated():
    """Frames lit 8 % brighter with 6 DN more offset than the rig file says: the fit finds the
    gain and the offset, and the pose stays at the bound's scale."""
    rig = with_sensor_noise(preset("patent-dual"))
    il = rig.illumination
    brighter = dataclasses.replace(il, gain=il.gain * 1.08, offset=il.offset + 6 / 255)
    lit = dataclasses.replace(rig, illumination=brighter)
    wins = limit.readout_windows(rig, R0, "quarter")
    model = ExpectedImage(rig, wins)
    ref = rf.photometric_refine(model, _window_pixels(RigRenderer(lit).render(R0, frame_index=3), wins), START @ R0)
    for n in wins:
        assert ref.gain[n] == pytest.approx(0.08, abs=0.01), n
        # the offset: what the frame adds beyond the gain's share of the dark level
        assert ref.offset_dn[n] == pytest.approx(6.0, abs=1.0), n
    bound = limit.rms_deg(limit.crlb(rig, R0, wins))
    assert math.degrees(angle_between_rotations(ref.R_stator_from_rotor, R0)) < 4 * bound
    # held at the rig file's illumination, the fit is worse: the residual is not the noise
    held = rf.photometric_refine(
        model, _window_pixels(RigRenderer(lit).render(R0, frame_index=3), wins), START @ R0, estimate_gain=False
    )
    assert held.chi2_per_pixel > 5 * ref.chi2_per_pixel


def test_an_occluded_block_of_pixels_and_its_soft_rim_get_no_weight():
    """A dark blot of radius 9 px on Q1's window (a finger, dirt), its rim blurred over ~2 px as a
    lens blurs an occluder: its pixels and the rim's are outliers, and the pose stays at the
    bound's scale."""
    import cv2

    rig = with_sensor_noise(preset("patent-dual"))
    wins = limit.readout_windows(rig, R0, "quarter")
    model = ExpectedImage(rig, wins)
    pix = _window_pixels(RigRenderer(rig).render(R0, frame_index=5), wins)
    h, w = pix["Q1"].shape
    vv, uu = np.mgrid[0:h, 0:w]
    cover = cv2.GaussianBlur(((uu - 37) ** 2 + (vv - 27) ** 2 <= 81).astype(np.float64), (0, 0), 1.2)
    pix["Q1"] = np.rint(pix["Q1"] * (1.0 - cover) + 3.0 * cover).astype(np.uint8)
    ref = rf.photometric_refine(model, pix, START @ R0)
    assert ref.outliers >= 250
    bound = limit.rms_deg(limit.crlb(rig, R0, wins))
    assert math.degrees(angle_between_rotations(ref.R_stator_from_rotor, R0)) < 2.5 * bound


def _track(rig, cfg, inclination_deg=20.0, frames=8):
    traj = spin_trajectory(inclination_deg, frames)
    w0 = truth_velocity(traj.R_stator_from_rotor, traj.t_s)
    tr = Tracker(rig, cfg, init_R=traj.R_stator_from_rotor[0], init_w_rad_s=w0)
    out = []
    for step in drive(rendered(rig, traj), {"t": tr}):
        est = step.estimates["t"]
        out.append((est, traj.R_stator_from_rotor[step.frame.index]))
    return out


@pytest.mark.parametrize("solver", ["lsq", "patent"])
def test_the_tracker_refines_ok_frames_and_widens_their_protection_by_the_shift(solver, monkeypatch):
    """Through the lens model (the mis-built rig: k1 = -0.15, tilted CCDs) and with either solver:
    every ok frame is refined from the solver's pose, its error falls below the solver's, and its
    protection level is the solver's plus the shift, so it still bounds the error."""
    from gridvision.encoder import tracking

    rig = preset("patent-dual-misbuilt")
    assert any(c.spec.distortion[0] != 0 for c in rig.cameras)  # a distorting lens
    seen = []  # (the solver's pose, its protection level rad) of every refinement

    def spy(ref, protection_rad):
        seen.append((ref, protection_rad))
        return rf.refine_reason(ref, protection_rad)

    monkeypatch.setattr(tracking, "refine_reason", spy)
    plain = _track(rig, RecoverConfig(solver=solver))
    refined = _track(rig, RecoverConfig(solver=solver, refine="photometric"))
    assert len(seen) == len(refined)
    e_plain, e_ref = [], []
    for (a, R), (b, _), (ref, pl) in zip(plain, refined, seen):
        assert a.status == b.status == "ok"
        assert b.refine == "photometric" and a.refine == ""
        np.testing.assert_array_equal(b.R_stator_from_rotor, ref.R_stator_from_rotor)
        assert b.refine_shift_deg == math.degrees(ref.shift_rad)
        assert b.protection_deg == pytest.approx(math.degrees(pl + ref.shift_rad), rel=1e-12)
        e_plain.append(math.degrees(angle_between_rotations(a.R_stator_from_rotor, R)))
        e_ref.append(math.degrees(angle_between_rotations(b.R_stator_from_rotor, R)))
        assert e_ref[-1] < b.protection_deg
    # frame 0, from the same start: the solver's pose is the plain tracker's, exactly
    assert plain[0][0].protection_deg == pytest.approx(math.degrees(seen[0][1]), rel=1e-12)
    assert refined[0][0].refine_shift_deg == pytest.approx(
        math.degrees(angle_between_rotations(plain[0][0].R_stator_from_rotor, refined[0][0].R_stator_from_rotor)),
        abs=1e-12,
    )
    rms = lambda e: math.sqrt(float(np.mean(np.square(e))))  # noqa: E731
    assert rms(e_ref) < 0.5 * rms(e_plain), (rms(e_ref), rms(e_plain))


def test_a_refinement_beyond_the_solvers_protection_level_keeps_the_solvers_pose(monkeypatch):
    """Two estimates that disagree by more than the solver's protection level: the solver's pose,
    which the independent evidence checked, is kept, with its own protection, and the frame says
    why."""
    rig = with_sensor_noise(preset("patent-dual"))
    plain = _track(rig, RecoverConfig(), frames=2)

    def far(self, frames, windows, R_start):
        return rf.Refinement(exp_so3(np.array([0.0, 0.0, 0.01])) @ R_start, shift_rad=0.01)

    monkeypatch.setattr(rf.PhotometricRefiner, "__call__", far)
    kept = _track(rig, RecoverConfig(refine="photometric"), frames=2)
    for (a, _), (b, _) in zip(plain, kept):
        assert b.status == "ok"
        assert b.refine.startswith("skipped: the photometric fit moved the pose 0.573 deg")
        np.testing.assert_array_equal(a.R_stator_from_rotor, b.R_stator_from_rotor)
        assert b.protection_deg == a.protection_deg
    assert rf.refine_reason(rf.Refinement(None, why="x"), 1.0) == "x"
    assert rf.refine_reason(rf.Refinement(np.eye(3), shift_rad=0.5), 0.6) == ""
    assert rf.refine_reason(rf.Refinement(np.eye(3), shift_rad=0.5), 0.4) != ""  # just beyond
    assert rf.refine_reason(rf.Refinement(np.eye(3), shift_rad=float("nan")), 0.4) != ""


def test_refine_is_validated_and_off_by_default():
    assert RecoverConfig().refine == "none"
    with pytest.raises(ValueError, match="refine must be one of none, photometric"):
        RecoverConfig(refine="ml")
    (est, _), *_ = _track(with_sensor_noise(preset("patent-dual")), RecoverConfig(), frames=1)
    assert est.refine == "" and math.isnan(est.refine_shift_deg)


def test_the_fields_of_interlaced_video_are_not_refined():
    """A field holds every other row of its frame; the expected image is of whole windows, so an
    interlaced rig's frames keep the solver's pose and say why."""
    rig = with_sensor_noise(preset("patent-dual"))
    fields = dataclasses.replace(
        rig, sensors=tuple(dataclasses.replace(s, interlaced="even-first") for s in rig.sensors)
    )
    frames = RigRenderer(rig).render(np.eye(3))
    est = Tracker(fields, RecoverConfig(refine="photometric"), init_R=np.eye(3)).step(frames, 0.0)
    assert est.status == "ok" and est.refine == "skipped: the fields of interlaced video are not modelled"
    plain = Tracker(fields, RecoverConfig(), init_R=np.eye(3)).step(frames, 0.0)
    np.testing.assert_array_equal(est.R_stator_from_rotor, plain.R_stator_from_rotor)


def test_a_sensor_with_no_usable_pixel_leaves_the_other_to_refine():
    """Q2's window saturated white (a glare over the whole view): its pixels carry nothing, and
    the rotation is refined from Q1's alone, within a few of Q1's own bounds."""
    rig = with_sensor_noise(preset("patent-dual"))
    wins = limit.readout_windows(rig, R0, "quarter")
    pix = _window_pixels(RigRenderer(rig).render(R0, frame_index=2), wins)
    pix["Q2"] = np.full_like(pix["Q2"], 255)
    ref = rf.photometric_refine(ExpectedImage(rig, wins), pix, START @ R0)
    assert ref.R_stator_from_rotor is not None, ref.why
    bound_q1 = limit.rms_deg(limit.crlb(rig, R0, wins, sensor="Q1"))
    assert math.degrees(angle_between_rotations(ref.R_stator_from_rotor, R0)) < 4 * bound_q1
