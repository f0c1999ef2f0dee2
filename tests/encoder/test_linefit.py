"""The profile-fit line-centre estimator (gridvision.encoder.linefit) on lines drawn independently:
brute-force supersampled box lines (32 x 32 samples per pixel), not its closed form."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gridvision.encoder.extract import LinePoints
from gridvision.encoder.linefit import profile, refine_lines
from gridvision.encoder.tracking import RecoverConfig
from gridvision.rig import preset
from gridvision.rig.window import Window

SS = 16
SIZE = 33
WIN = Window(0, SIZE - 1, 0, SIZE - 1)


def _line_image(centre_uv, normal, width_px, blur_px=0.0, blur="discrete", bg=0.83, ink=0.11):
    """Pixel-integrated image (fractions of full scale) of a straight box line."""
    o = (np.arange(SIZE * SS) + 0.5) / SS - 0.5  # sample positions, pixel centres at integers
    u, v = np.meshgrid(o, o, indexing="xy")
    s = (u - centre_uv[0]) * normal[0] + (v - centre_uv[1]) * normal[1]
    # each sample antialiased over its own 1/SS along the normal (else the edge is quantised to 1/SS px)
    h = 1.0 / SS
    cover = np.clip(np.minimum(s + h / 2, width_px / 2) - np.maximum(s - h / 2, -width_px / 2), 0, h) / h
    fine = bg + (ink - bg) * cover
    if blur_px > 0 and blur == "continuous":
        fine = cv2.GaussianBlur(fine, (0, 0), blur_px * SS, borderType=cv2.BORDER_REFLECT)
    img = fine.reshape(SIZE, SS, SIZE, SS).mean(axis=(1, 3))
    if blur_px > 0 and blur == "discrete":
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur_px, borderType=cv2.BORDER_REFLECT)
    return img.astype(np.float32)


def _points(uv, normal):
    n = len(uv)
    z = np.zeros(n)
    return LinePoints(
        np.asarray(uv, float),
        np.zeros(n, int),
        np.zeros(n, int),
        np.zeros(n, int),
        z,
        np.tile(normal, (n, 1)),
        z.copy(),
        z + 0.8,
        z + 3.0,
        np.tile([0.0, 1.0, 0.0], (n, 1)),
        z + 0.1,
    )


# (not exactly 45 deg: there the reference's samples fall on common diagonals and its own edge is
# quantised to 1/(SS sqrt 2) px, +-0.003 px of the reference's error)
@pytest.mark.parametrize("angle_deg", [0.0, 7.0, 30.0, 44.0, 80.0])
@pytest.mark.parametrize("blur_px,blur", [(0.0, "discrete"), (0.7, "discrete"), (0.7, "continuous")])
def test_profile_fit_finds_the_centre_at_every_phase(angle_deg, blur_px, blur):
    rig = preset("patent-dual")
    cam = rig.cameras[0]
    n = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
    errs = []
    for phase in np.linspace(-0.5, 0.5, 7, endpoint=False):
        c = np.array([16.0, 16.0]) + phase * n
        img = _line_image(c, n, 3.4, blur_px, blur)
        start = c + 0.15 * n  # the centroid's guess, 0.15 px off
        lp = refine_lines(img, WIN, _points([start], n), cam, rig.radius_mm, 3.2, blur_px, blur_model=blur)
        errs.append(float((lp.uv_px[0] - c) @ n))
        assert lp.offset_px[0] == pytest.approx(errs[-1] - 0.15, abs=1e-9)  # offset moves with the centre
    assert np.max(np.abs(errs)) < 2e-3, errs


def test_wrong_blur_model_leaves_a_bias():
    """The model matters: a continuous-blur fit of a discretely blurred line is biased by ~0.01 px
    (what the renderer's blur does to a physical-defocus estimator)."""
    rig = preset("patent-dual")
    n = np.array([1.0, 0.0])
    errs = []
    for phase in np.linspace(-0.5, 0.5, 8, endpoint=False):
        c = np.array([16.0 + phase, 16.0])
        img = _line_image(c, n, 3.4, 0.7, "discrete")
        lp = refine_lines(img, WIN, _points([c], n), rig.cameras[0], rig.radius_mm, 3.4, 0.7, blur_model="continuous")
        errs.append(float(lp.uv_px[0, 0] - c[0]))
    assert np.max(np.abs(errs)) > 4e-3


# the site outside the window starts its fit from an empty profile (non-finite start values)
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_the_fit_residual_is_smallest_at_the_blur_that_made_the_line():
    """``return_rms``: each site's RMS residual (the image's units), ~0 for a noise-free line fitted
    with the blur that drew it, larger with any other; the centres are those of the plain call;
    a site that cannot be fitted (no pixels of it in the window) is NaN; no sites, no residuals."""
    cam = preset("patent-dual").cameras[0]
    n = np.array([np.cos(np.radians(7.0)), np.sin(np.radians(7.0))])
    c = np.array([16.2, 15.9])
    img = _line_image(c, n, 3.4, 0.7, "discrete")
    lp = _points([c + 0.1 * n, c - 0.1 * n], n)
    rms = {}
    for sigma in (0.0, 0.5, 0.7, 0.9):
        out, r = refine_lines(img, WIN, lp, cam, 50.0, 3.2, sigma, return_rms=True)
        assert r.shape == (2,)
        np.testing.assert_array_equal(out.uv_px, refine_lines(img, WIN, lp, cam, 50.0, 3.2, sigma).uv_px)
        rms[sigma] = float(r.max())
    assert rms[0.7] < 2e-4  # of full scale; the line's contrast is 0.72
    assert min(rms[0.0], rms[0.5], rms[0.9]) > 10 * rms[0.7], rms
    outside = _points([c, [-9.0, 16.0]], n)  # the second site's pixels lie outside the window
    _, r = refine_lines(img, WIN, outside, cam, 50.0, 3.2, 0.7, return_rms=True)
    assert r[0] < 2e-4 and np.isnan(r[1])
    none = _points(np.zeros((0, 2)), n)
    out, r = refine_lines(img, WIN, none, cam, 50.0, 3.2, 0.7, return_rms=True)
    assert out is none and r.shape == (0,)


def test_profile_is_the_box_integral():
    """The closed form against brute-force integration of the same box over a tilted pixel."""
    x = np.linspace(-4, 4, 81)[None]
    for ang in (0.0, 20.0, 45.0):
        nu, nv = abs(np.cos(np.radians(ang))), abs(np.sin(np.radians(ang)))
        a, b = np.array([[max(nu, nv)]]), np.array([[min(nu, nv)]])
        o = (np.arange(200) + 0.5) / 200 - 0.5
        du, dv = np.meshgrid(o, o)
        proj = (du * nu + dv * nv).ravel()
        brute = (np.abs(x.T - proj[None]) <= 1.7).mean(1)
        np.testing.assert_allclose(profile(x, 3.4, a, b, 0.0)[0], brute, atol=6e-3)


def test_the_option_is_checked_and_off_by_default():
    assert RecoverConfig().line_fit == "centroid"
    with pytest.raises(ValueError, match="line_fit must be 'centroid' or 'profile', got 'gauss'"):
        RecoverConfig(line_fit="gauss")
    with pytest.raises(ValueError, match="blur_model"):
        refine_lines(
            np.zeros((SIZE, SIZE), np.float32),
            WIN,
            _points([[16.0, 16.0]], np.array([1.0, 0.0])),
            preset("patent-dual").cameras[0],
            50.0,
            3.4,
            0.7,
            blur_model="lens",
        )


@pytest.mark.slow
def test_tracker_with_profile_fit_tracks_closer_with_either_solver():
    """End to end through the tracker: a spin with the shaft at rest (lines along the pixel
    axes, where the centroid's pixel-phase bias adds up), 2 DN, 0.7 px blur, quarter window."""
    from gridvision.tools import limitbench as lb

    rig = lb.noisy_rig(preset("patent-dual"), 2.0, 0.7)
    for solver, factor in (("lsq", 0.7), ("patent", 0.7)):
        r = {
            fit: lb.efficiency_case(rig, "quarter", 0.0, frames=8, solver=solver, line_fit=fit)
            for fit in ("centroid", "profile")
        }
        assert r["profile"]["ok"] == r["profile"]["frames"] == 9, solver
        assert r["profile"]["rms_deg"] < factor * r["centroid"]["rms_deg"], (solver, r)


@pytest.mark.slow
def test_recover_line_fit_profile_on_the_demo_recording(tmp_path):
    """``gridvision recover --line-fit profile``: the demo motion (sharp, noise-free frames of
    patent-dual) tracked to within the issue's 0.0005 deg RMS, where the centroid gives ~0.001."""
    from gridvision.cli import main
    from gridvision.motion.evaluate import error_table

    root = tmp_path / "ds"
    assert main(["render", "--trajectory", "demo", "--out", str(root), "--no-progress"]) == 0
    rms = {}
    for fit in ("centroid", "profile"):
        out = tmp_path / f"{fit}.csv"
        assert (
            main(
                [
                    "recover",
                    str(root),
                    "--rig",
                    "patent-dual",
                    "--out",
                    str(out),
                    "--no-progress",
                    "--init",
                    "truth",
                    "--line-fit",
                    fit,
                ]
            )
            == 0
        )
        t = error_table(out, root / "truth.csv")
        assert (t["status"] == "ok").all()
        rms[fit] = float(np.sqrt(np.mean(t["err_deg"][:, 0] ** 2)))
    assert rms["profile"] < 5e-4 and rms["profile"] < 0.5 * rms["centroid"], rms
