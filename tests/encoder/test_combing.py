"""The judge's combing test (issue 19, part 3): a frame taken as one exposure that holds two
interlaced fields is not ``ok``; progressive frames (noise, defocus, motion blur) are not
flagged; with the rig key, each field is tracked at its own time.

The truth is the trajectory that rendered each field; the angle between two poses is scipy's
(``Rotation.magnitude``), not gridvision's."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.encoder.combing import field_fits, site_keys
from gridvision.encoder.tracking import RecoverConfig, Tracker, observations
from gridvision.io.fields import split_field, with_interlaced
from gridvision.motion.trajectory import constant_rate, random_cone, truth_velocity
from gridvision.render import RigRenderer
from gridvision.rig import Window, preset, with_sensor_noise

from tolerances import COMBING_FIELD_DEG

#: issue 19's camera: the second field 6 frames of 480 fps (12.5 ms) after the first
FIELD_S = 6 / 480.0


def _angle_deg(Ra, Rb) -> float:
    return float(np.rad2deg((Rotation.from_matrix(Ra) * Rotation.from_matrix(Rb).inv()).magnitude()))


def _poses(rate_deg_s: float, n_fields: int, seed: int = 2):
    start = random_cone(1, 20.0, seed=seed).R_stator_from_rotor[0]
    tr = constant_rate((0.6, 0.5, 0.62), rate_deg_s, (n_fields - 1) * FIELD_S, 1.0 / FIELD_S, start=start)
    return tr.R_stator_from_rotor[:n_fields], tr.t_s[:n_fields]


def _combed(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Even rows (sensor rows 0, 2, ...) from the first exposure, odd rows from the second."""
    out = second.copy()
    for r in range(0, out.shape[0], 2):
        out[r] = first[r]
    return out


@pytest.fixture(scope="module")
def rig():
    return with_sensor_noise(preset("patent-dual"))


@pytest.fixture(scope="module")
def combed_frames(rig):
    """Four interlaced frames at 30 deg/s: the fields' poses and the stored frames."""
    R, t = _poses(30.0, 8)
    r = RigRenderer(rig)
    fields = [r.render(R[i], frame_index=i) for i in range(8)]
    frames = [{n: _combed(fields[2 * i][n], fields[2 * i + 1][n]) for n in fields[0]} for i in range(4)]
    return R, t, frames


def _check(rig, frames: dict, R):
    tr = Tracker(rig)
    full = {c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras}
    return field_fits(
        {n: (img, full[n]) for n, img in frames.items()},
        full,
        tr.cameras,
        R,
        rig.grid,
        rig.radius_mm,
        {n: tr.th.narrow_search_px for n in frames},
        tr._line_px,
        tr.th,
        12,
        lambda lines: observations(lines, rig),
    )


def test_the_fields_of_a_combed_frame_disagree_by_the_motion_between_them(rig, combed_frames):
    R, _, frames = combed_frames
    for i, fr in enumerate(frames):
        truth = _angle_deg(R[2 * i], R[2 * i + 1])  # 30 deg/s x 12.5 ms = 0.375 deg
        assert truth == pytest.approx(0.375, abs=1e-6)
        # measured around the pose between the two (as the whole frame's fit lands)
        mid = (Rotation.from_matrix(R[2 * i]) * Rotation.from_matrix(R[2 * i + 1]).inv()).as_rotvec()
        R_mid = (Rotation.from_rotvec(-0.5 * mid) * Rotation.from_matrix(R[2 * i])).as_matrix()
        chk = _check(rig, fr, R_mid)
        assert chk is not None and chk.combed
        assert np.rad2deg(chk.disagreement_rad) == pytest.approx(truth, abs=COMBING_FIELD_DEG)
        assert np.rad2deg(chk.allowed_rad) < 0.2 * truth


@pytest.mark.parametrize(
    "what, rate, noise_dn, defocus_px, exposure_s",
    [
        ("2 DN, 0.7 px defocus", 30.0, 2.0, 0.7, 0.0),
        ("sharp", 30.0, 2.0, 0.0, 0.0),
        ("12 DN, 1.5 px defocus", 30.0, 12.0, 1.5, 0.0),
        ("motion blur 8 ms at 120 deg/s", 120.0, 2.0, 0.7, 8e-3),
    ],
)
def test_progressive_frames_are_not_flagged(what, rate, noise_dn, defocus_px, exposure_s):
    rig = with_sensor_noise(preset("patent-dual"), read_noise_dn=noise_dn, defocus_px=defocus_px)
    rig = dataclasses.replace(rig, blur=dataclasses.replace(rig.blur, exposure_s=exposure_s))
    R, t = _poses(rate, 6, seed=4)
    r = RigRenderer(rig)
    tr = Tracker(rig, RecoverConfig(), init_R=R[0], init_w_rad_s=truth_velocity(R, t))
    for i in range(6):
        fr = r.render(R[i], frame_index=i)
        chk = _check(rig, fr, R[i])
        assert chk is not None and not chk.combed, (what, i, chk)
        est = tr.step(fr, float(t[i]))
        assert est.status == "ok" and "combing" not in est.reason, (what, i, est.reason)


def test_a_combed_frame_is_lost_and_the_reason_says_so(rig, combed_frames):
    R, t, frames = combed_frames
    tr = Tracker(rig, RecoverConfig(), init_R=R[0])
    for i, fr in enumerate(frames):
        est = tr.step(fr, float(t[2 * i]))
        assert est.status == "lost", (i, est.status, est.reason)
        assert est.reason.startswith("combing: the frame looks interlaced (two fields)")
        assert "[[sensor]] interlaced" in est.reason and "--interlaced" in est.reason


def test_with_the_key_each_field_is_tracked_at_its_own_time(rig, combed_frames):
    R, t, frames = combed_frames
    ri = with_interlaced(rig, "even-first")
    tr = Tracker(ri, RecoverConfig(), init_R=R[0], init_w_rad_s=truth_velocity(R, t))
    full = {c.name: Window.full(c.width_px, c.height_px) for c in ri.cameras}
    for i, fr in enumerate(frames):
        for k in (0, 1):
            est = tr.step({n: (split_field(img, full[n], k), full[n]) for n, img in fr.items()}, float(t[2 * i + k]))
            assert est.status == "ok", (i, k, est.reason)
            err = _angle_deg(est.R_stator_from_rotor, R[2 * i + k])
            assert err <= est.protection_deg, (i, k, err, est.protection_deg)


def test_the_test_can_be_switched_off_for_a_camera_known_to_be_progressive(rig, combed_frames):
    R, t, frames = combed_frames
    est = Tracker(rig, RecoverConfig(combing=False), init_R=R[0]).step(frames[0], float(t[0]))
    assert est.status == "ok" and "combing" not in est.reason  # what the issue saw: a wrong ok
    assert _angle_deg(est.R_stator_from_rotor, R[0]) > est.protection_deg


def test_site_keys_name_the_site_not_the_measurement(rig, combed_frames):
    R, _, frames = combed_frames
    from gridvision.encoder import extract

    tr = Tracker(rig)
    cam = tr.cameras["Q1"]
    w = Window.full(cam.width_px, cam.height_px)
    lp = [
        extract.measure_lines(img, w, cam, R[0], rig.grid, rig.radius_mm, 8.0, tr._line_px["Q1"], bit_depth=8)
        for img in (frames[0]["Q1"], split_field(frames[0]["Q1"], w, 1))
    ]
    keys = [site_keys(p) for p in lp]
    # distinct per site (family, line, edge, position along it), equal across the two images
    for p, k in zip(lp, keys):
        sites = set(zip(p.family.tolist(), p.index.tolist(), p.edge.tolist(), np.rint(p.frac * 1000).tolist()))
        assert len(set(k.tolist())) == len(k) == len(sites)
    common = set(keys[0].tolist()) & set(keys[1].tolist())
    assert len(common) >= 0.9 * min(len(keys[0]), len(keys[1]))


def test_a_corrupted_sensor_image_is_not_taken_for_combing():
    """Q1's image of frame 4 turned 180 deg (the hostile corpus's corruption-rot180): the frame's
    fit sets Q1's lines aside; the fields are fitted on the sites the frame kept, so they agree
    (fitted on every site they found, they were 0.44 deg apart and the frame lost for combing)."""
    from gridvision.tools import hostile

    case = next(c for c in hostile.corpus(quick=True, classes=["corruption"]) if c.name == "corruption-rot180")
    out = hostile.run_in_memory(case).outcomes
    assert not any("combing" in o.reason for o in out), [o.reason for o in out]
    assert [o.status for o in out].count("ok") == len(out) and not any(o.wrong_ok for o in out)


def test_slow_combing_is_caught_before_it_nears_the_protection_level(rig):
    """At 2.5 deg/s the fields are 0.031 deg apart and the whole frame's fit about 0.016 deg
    off, up to 0.98 of its protection level when the fields may differ by the whole sum of
    their levels; with Thresholds.combing_fraction (0.5) every such frame is lost."""
    R, t = _poses(2.5, 6, seed=9)
    r = RigRenderer(rig)
    fields = [r.render(R[i], frame_index=i) for i in range(6)]
    tr = Tracker(rig, RecoverConfig(), init_R=R[0], init_w_rad_s=truth_velocity(R[0::2], t[0::2]))
    for i in range(3):
        est = tr.step({n: _combed(fields[2 * i][n], fields[2 * i + 1][n]) for n in fields[0]}, float(t[2 * i]))
        assert est.status == "lost" and est.reason.startswith("combing"), (i, est.status, est.reason)


def test_a_camera_that_showed_no_combing_while_moving_fast_is_no_longer_tested(rig, monkeypatch):
    """The test runs until _PROVEN_FRAMES frames showed no combing where an interlaced camera
    would have shown it plainly (the rotor turned more than 8x the allowance since the last
    frame); then the camera is not interlaced and its frames are not tested.  Slow frames prove
    nothing: a rotor nearly at rest keeps being tested."""
    from gridvision.encoder import tracking

    calls = []
    real = tracking.Tracker._field_check
    monkeypatch.setattr(tracking.Tracker, "_field_check", lambda self, *a: calls.append(1) or real(self, *a))
    r = RigRenderer(rig)
    # the first frame has no pose before it to measure its motion: it is tested and proves nothing
    for rate, expect in ((120.0, tracking._PROVEN_FRAMES + 1), (0.05, 14)):
        calls.clear()
        R, t = _poses(rate, 14, seed=6)
        tr = Tracker(rig, RecoverConfig(), init_R=R[0], init_w_rad_s=truth_velocity(R, t))
        for i in range(14):
            est = tr.step(r.render(R[i], frame_index=i), float(t[i]))
            assert est.status == "ok", (rate, i, est.reason)
        assert len(calls) == expect, (rate, len(calls))
    # a combed camera never proves itself: every frame is tested and lost
    R, t = _poses(30.0, 16)
    fields = [r.render(R[i], frame_index=i) for i in range(16)]
    tr = Tracker(rig, RecoverConfig(), init_R=R[0])
    calls.clear()
    for i in range(8):
        fr = {n: _combed(fields[2 * i][n], fields[2 * i + 1][n]) for n in fields[0]}
        assert tr.step(fr, float(t[2 * i])).status == "lost"
    assert len(calls) >= 8  # every frame tested (a lost frame's acquisition is tested too)
