"""calibrate.defocus: the rig's defocus blur from the line profiles of rendered frames (what the
profile line estimator needs and the bundle adjustment does not see)."""

import dataclasses

import numpy as np
import pytest

from gridvision.calibrate.defocus import DefocusEstimate, estimate_defocus
from gridvision.motion.trajectory import wander
from gridvision.rig.spec import BlurSpec, NoiseSpec, preset


def _frames(rig, n=2):
    from gridvision.render.frames import rendered

    traj = wander(duration_s=0.5, frame_rate_hz=2.0 * (n - 1), tilt_deg=30.0, spin_deg=90.0, seed=4)
    return traj.R_stator_from_rotor, list(rendered(rig, traj))


@pytest.mark.parametrize("sigma_px, read_noise_dn", [(0.7, 2.0), (0.0, 0.0)])
def test_the_blur_of_rendered_frames_is_found(sigma_px, read_noise_dn):
    # frames of the mis-built rig (distortion, mounting) with the blur and noise given; the line
    # sites predicted by the true rig at the true poses
    rig = preset("patent-dual-misbuilt")
    rig = dataclasses.replace(
        rig,
        blur=BlurSpec(defocus_sigma_px=sigma_px),
        noise=NoiseSpec(read_noise_dn=read_noise_dn, seed=3),
    )
    R, frames = _frames(rig)
    est = estimate_defocus(rig, frames, {f.index: R[f.index] for f in frames}, sites_per_sensor=40)
    assert isinstance(est, DefocusEstimate) and est.frames == 2 and 0 < est.sites <= 2 * 2 * 40
    if sigma_px > 0:
        assert est.sigma_px == pytest.approx(sigma_px, abs=0.03)
    else:
        # the exact renderer's pixel (2 x 2 samples, each prefiltered over its footprint) is a
        # little softer than the box pixel the profile fit assumes: ~0.25 px explains it best
        assert 0.0 <= est.sigma_px < 0.3
    # the residual at the estimate: the read noise and the rounding (8 bits), little else
    noise = np.hypot(read_noise_dn, np.sqrt(1 / 12)) / 255
    assert 0.5 * noise < est.residual < 1.3 * noise


def test_only_the_frames_with_a_pose_are_used_and_none_without_sites():
    rig = dataclasses.replace(preset("patent-dual"), blur=BlurSpec(defocus_sigma_px=0.7))
    R, frames = _frames(rig, n=3)
    est = estimate_defocus(rig, iter(frames), {frames[1].index: R[1]}, sites_per_sensor=30)
    assert est.frames == 1 and est.sites <= 60 and est.sigma_px == pytest.approx(0.7, abs=0.03)
    # a pose far from the frame's: no line where it is looked for
    blank = dataclasses.replace(frames[0], images={k: (0 * v, w) for k, (v, w) in frames[0].images.items()})
    assert estimate_defocus(rig, [blank], {blank.index: R[0]}) is None
    assert estimate_defocus(rig, frames, {}) is None
