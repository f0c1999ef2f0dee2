"""Image formation: gain/offset, noise statistics, quantisation, blur, reproducible seeds."""

import dataclasses

import numpy as np

from gridvision.render import RigRenderer
from gridvision.render.imaging import ImageFormation, frame_rng
from gridvision.rig.spec import NoiseSpec, Window, preset


def former(**noise):
    rig = dataclasses.replace(preset("patent-single"), noise=NoiseSpec(**noise))
    cam = rig.cameras[0]
    return ImageFormation(rig, cam, Window.full(192, 165)), rig


def test_gain_offset_and_quantisation():
    f, _ = former()
    img = f(np.full((165, 192), 0.5, np.float32), None)
    assert img.dtype == np.uint8
    assert np.all(img == round(255 * (0.9 * 0.5 + 0.02)))


def test_read_noise_sigma():
    f, _ = former(read_noise_dn=2.0)
    img = f(np.full((165, 192), 0.5, np.float32), frame_rng(0, 0, 0)).astype(float)
    # quantisation adds 1/12 DN^2 of variance
    assert abs(img.std() - np.sqrt(4 + 1 / 12)) < 0.1


def test_shot_noise_variance_follows_signal():
    f, _ = former(full_well_e=1000.0)
    lo = f(np.full((165, 192), 0.1, np.float32), frame_rng(0, 0, 0)).astype(float)
    hi = f(np.full((165, 192), 0.9, np.float32), frame_rng(0, 1, 0)).astype(float)
    # variance in DN^2 = mean DN / (electrons per DN)
    e_per_dn = 1000.0 / 255.0
    for img in (lo, hi):
        assert abs(img.var() / (img.mean() / e_per_dn) - 1) < 0.15


def test_bit_depth_and_seeds():
    base = preset("patent-single")
    s = dataclasses.replace(base.sensors[0], bit_depth=12)
    rig = dataclasses.replace(base, sensors=(s,), noise=NoiseSpec(read_noise_dn=3.0, seed=7))
    r = RigRenderer(rig)
    a = r.render(np.eye(3), frame_index=3)["Q1"]
    b = r.render(np.eye(3), frame_index=3)["Q1"]
    c = r.render(np.eye(3), frame_index=4)["Q1"]
    assert a.dtype == np.uint16 and a.max() > 3000 and a.max() <= 4095
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_defocus_blur_spreads_lines():
    base = preset("patent-single")
    sharp = RigRenderer(base).render(np.eye(3))["Q1"].astype(float)
    blurred_rig = dataclasses.replace(base, blur=dataclasses.replace(base.blur, defocus_sigma_px=1.5))
    blurred = RigRenderer(blurred_rig).render(np.eye(3))["Q1"].astype(float)
    assert blurred.min() > sharp.min() + 10  # lines lose depth
    assert abs(blurred.mean() - sharp.mean()) < 1.0  # energy is kept


def test_motion_blur_averages_poses():
    rig = preset("patent-single")
    r = RigRenderer(rig)
    from gridvision.core.conventions import matrix_from_rotvec

    Rs = matrix_from_rotvec(np.array([[0, 0, 0], [0.01, 0, 0]]))
    both = r.reflectance(Rs)["Q1"]
    each = [r.reflectance(R)["Q1"] for R in Rs]
    assert np.allclose(both, (each[0] + each[1]) / 2, atol=1e-6)
