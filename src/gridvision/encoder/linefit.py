"""Model-based line-centre estimator (issue 20, part 2 prototype): a least-squares fit of each
site's pixel-integrated line profile, in place of the ink centroid of :mod:`gridvision.encoder.extract`.

The centroid of the bilinearly resampled profile is pulled towards pixel centres (the
pixel-phase bias, ``benchmarks/limit.py bias``).  Here the pixels themselves are fitted.
Around each measured site (centre c, unit image normal n) every pixel whose centre lies within
1.5 px of the line along its tangent and within the line's half width + 3 px + 2 sigma along
the normal is modelled as

    DN(p) = b + g s - k P(s - delta),          s = (p - c) . n   (px)

where P is a box line of width W (px along n), integrated over the square pixel aperture and
blurred by the rig's Gaussian defocus sigma (``blur.defocus_sigma_px``, known from the rig):

    P(x) = sum_j s_j [H(x + W/2 - x_j) - H(x - W/2 - x_j)] / (a b_)

with a = max(|n_u|, |n_v|), b_ = min(...) (the pixel square projected on n is the
trapezoid box_a * box_b_, whose kinks x_j = -(a+b_)/2, -(a-b_)/2, (a-b_)/2, (a+b_)/2 carry
signs +, -, -, +) and H(z) = E[max(z + sigma N, 0)^2] / 2 = ((z^2 + sigma^2) Phi(z/sigma) +
z sigma phi(z/sigma)) / 2 (max(z, 0)^2 / 2 without blur).  The five parameters (delta, W,
k, b, g: centre, width, contrast, local background and its slope) are found by Gauss-Newton,
vectorised over the sites.  The refined centre is c + delta n; its sphere direction is the ray
through it met with the sphere (:meth:`gridvision.rig.camera.Camera.intersect_sphere`, through the
lens model).  A site whose fit does not converge (|delta| > 1 px, a width outside 0.3-3x the
start, a contrast <= 0) keeps its centroid.

Assumptions: the line is straight over the +-1.5 px of tangent used (the grid's curvature
moves it by < 0.01 px there at the presets), the ink is a box, pixels are square with a
100 % fill factor (as the exact renderer's box filter), the other family's lines are farther
than the support (sites lie at 0.22-0.78 of a cell, :data:`gridvision.encoder.extract.SITE_FRACTIONS`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr

from ..core.kernels import profile_ink
from ..rig.camera import Camera
from ..rig.window import Window
from .extract import LinePoints, normalise_image

__all__ = ["profile", "refine_lines", "LINE_FITS"]

#: the line-centre estimators a tracker can use: ``centroid`` (extract's, the default) or
#: ``profile`` (this module's fit)
LINE_FITS = ("centroid", "profile")

_SQRT2PI = math.sqrt(2.0 * math.pi)


def _H(z: np.ndarray, sigma: float) -> np.ndarray:
    """E[max(z + sigma N, 0)^2] / 2 for a standard normal N (max(z, 0)^2 / 2 at sigma = 0)."""
    if sigma <= 0:
        return 0.5 * np.maximum(z, 0.0) ** 2
    r = z / sigma
    return 0.5 * ((z * z + sigma * sigma) * ndtr(r) + z * sigma * np.exp(-0.5 * r * r) / _SQRT2PI)


def profile(x: np.ndarray, width_px: np.ndarray, a: np.ndarray, b: np.ndarray, sigma_px: float) -> np.ndarray:
    """Ink fraction of a pixel whose centre is ``x`` px (along the normal) from a box line's
    centre: the box of ``width_px`` convolved with the pixel aperture's projection (boxes of
    ``a`` and ``b`` px) and a Gaussian of ``sigma_px``; 1 deep inside a wide line, 0 far away."""
    b = np.maximum(b, 0.02)
    out = 0.0
    for xj, sj in ((-(a + b) / 2, 1.0), (-(a - b) / 2, -1.0), ((a - b) / 2, -1.0), ((a + b) / 2, 1.0)):
        out = out + sj * (_H(x + width_px / 2 - xj, sigma_px) - _H(x - width_px / 2 - xj, sigma_px))
    return out / (a * b)


def _blur_taps(sigma_px: float, nu: np.ndarray, nv: np.ndarray, blur_model: str):
    """(offsets (n, T) px along the normal, weights (T,), sigma left for the continuous model):
    ``discrete`` is gridvision's image formation (a separable cv2 Gaussian kernel over the
    pixel-integrated image: ksize = round(8 sigma + 1) | 1 for float images), taps below 1e-5
    of the total dropped; ``continuous`` blurs before the pixel (a lens's defocus)."""
    if sigma_px <= 0 or blur_model == "continuous":
        return np.zeros((len(nu), 1)), np.ones(1), max(float(sigma_px), 0.0)
    import cv2

    ks = int(round(8.0 * sigma_px + 1.0)) | 1
    g = cv2.getGaussianKernel(ks, sigma_px, cv2.CV_64F).ravel()
    k = np.arange(ks) - ks // 2
    gi, gj = np.meshgrid(g, g, indexing="xy")
    ki, kj = np.meshgrid(k, k, indexing="xy")
    w = (gi * gj).ravel()
    keep = w > 1e-5 * w.sum()
    w, ki, kj = w[keep], ki.ravel()[keep], kj.ravel()[keep]
    return nu[:, None] * ki[None] + nv[:, None] * kj[None], w / w.sum(), 0.0


def _ink(x, W, a, b, taps, weights, sigma):
    """Blurred pixel ink fraction at x (n, M) for widths W (n, 1), the taps' weighted sum, and
    its derivatives with respect to x and W (analytic): :func:`profile` summed over the blur's
    taps, compiled (:func:`gridvision.core.kernels.profile_ink`)."""
    return profile_ink(
        np.ascontiguousarray(x, np.float64),
        np.ascontiguousarray(W, np.float64),
        np.ascontiguousarray(a, np.float64),
        np.ascontiguousarray(b, np.float64),
        np.ascontiguousarray(taps, np.float64),
        np.ascontiguousarray(weights, np.float64),
        float(sigma),
    )


def refine_lines(
    img_window: np.ndarray,
    window: Window,
    lp: LinePoints,
    camera: Camera,
    radius_mm: float,
    line_px: float,
    blur_sigma_px: float,
    *,
    image_window: Window | None = None,
    bit_depth: int | None = None,
    iters: int = 6,
    blur_model: str = "discrete",
    return_rms: bool = False,
):
    """``lp`` with every site's centre re-estimated by the profile fit (module docstring).

    Arguments as :func:`gridvision.encoder.extract.measure_lines`: ``img_window`` the pixels of
    ``image_window`` (default ``window``), as read with ``bit_depth`` (else fractions of full
    scale); ``line_px`` the line's nominal width (px), the fit's start.  ``blur_model``:
    ``discrete`` (the blur as gridvision's image formation applies it, on the pixel grid) or
    ``continuous`` (before pixel integration, as a lens does).  Fields other than the centre
    (``uv_px``, ``offset_px``, ``d_stator``) are kept.  With ``return_rms``: ``(LinePoints, rms)``,
    ``rms`` (n,) each site's RMS fit residual over its pixels, in the image's units, NaN where the
    fit failed (how well the profile -- the blur among it -- explains the pixels).
    """
    if blur_model not in ("discrete", "continuous"):
        raise ValueError(f"blur_model {blur_model!r}: expected 'discrete' or 'continuous'")
    n = len(lp)
    if n == 0:
        return (lp, np.zeros(0)) if return_rms else lp
    img = normalise_image(img_window, bit_depth) if bit_depth is not None else np.asarray(img_window, np.float32)
    img = img.astype(np.float64)
    o = image_window or window
    sigma = float(blur_sigma_px)
    half_s = 0.5 * line_px + 3.0 + 2.0 * sigma
    K = int(math.ceil(half_s + 1.5)) + 1
    du, dv = np.meshgrid(np.arange(-K, K + 1), np.arange(-K, K + 1), indexing="xy")
    du, dv = du.ravel(), dv.ravel()
    c = lp.uv_px
    nrm = lp.normal_px / np.linalg.norm(lp.normal_px, axis=1, keepdims=True)
    pu = np.rint(c[:, 0])[:, None] + du[None]  # (n, M) pixel centres, full-frame
    pv = np.rint(c[:, 1])[:, None] + dv[None]
    s = (pu - c[:, :1]) * nrm[:, :1] + (pv - c[:, 1:]) * nrm[:, 1:]
    t = -(pu - c[:, :1]) * nrm[:, 1:] + (pv - c[:, 1:]) * nrm[:, :1]
    inside = (pu >= window.col0) & (pu <= window.col1) & (pv >= window.row0) & (pv <= window.row1)
    m = inside & (np.abs(s) <= half_s) & (np.abs(t) <= 1.5)
    # compact: the used pixels of each site first, padded with weight 0
    mk = max(int(m.sum(1).max()), 1)
    order = np.argsort(~m, axis=1, kind="stable")[:, :mk]
    pick = lambda a: np.take_along_axis(a, order, 1)  # noqa: E731
    s, pu, pv, m = pick(s), pick(pu), pick(pv), pick(m)
    r = np.clip(pv - o.row0, 0, img.shape[0] - 1).astype(int)
    q = np.clip(pu - o.col0, 0, img.shape[1] - 1).astype(int)
    y = np.where(m, img[r, q], 0.0)
    w = m.astype(float)
    a = np.maximum(np.abs(nrm[:, 0]), np.abs(nrm[:, 1]))[:, None]
    b = np.minimum(np.abs(nrm[:, 0]), np.abs(nrm[:, 1]))[:, None]
    taps, tw, sig_c = _blur_taps(sigma, nrm[:, 0], nrm[:, 1], blur_model)
    # start: centre at the centroid, nominal width, background the brightest used pixel, contrast
    # down to the darkest
    bg0 = np.max(np.where(m, y, -np.inf), axis=1)
    k0 = bg0 - np.min(np.where(m, y, np.inf), axis=1)
    P = np.stack([np.zeros(n), np.full(n, float(line_px)), np.maximum(k0, 1e-3), bg0, np.zeros(n)], 1)
    for _ in range(iters):
        d, W = P[:, :1], P[:, 1:2]
        ink, ink_x, ink_w = _ink(s - d, W, a, b, taps, tw, sig_c)
        ink_d = -ink_x
        k, bg, g = P[:, 2:3], P[:, 3:4], P[:, 4:5]
        f0 = bg + g * s - k * ink
        # d f / d (delta, W, k, bg, g)
        J = np.stack([-k * ink_d, -k * ink_w, -ink, np.ones_like(s), s], axis=-1)
        res = (y - f0) * w
        Jw = J * w[:, :, None]
        H = np.einsum("nmi,nmj->nij", Jw, J) + 1e-12 * np.eye(5)
        gvec = np.einsum("nmi,nm->ni", Jw, res)
        try:
            step = np.linalg.solve(H, gvec[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        step[:, 0] = np.clip(step[:, 0], -0.5, 0.5)
        step[:, 1] = np.clip(step[:, 1], -0.5, 0.5)
        P = P + np.where(np.isfinite(step), step, 0.0)
        if np.nanmax(np.abs(step[:, :2])) < 1e-5:  # every centre and width settled (px)
            break
    good = (
        np.isfinite(P).all(1)
        & (np.abs(P[:, 0]) < 1.0)
        & (P[:, 1] > 0.3 * line_px)
        & (P[:, 1] < 3 * line_px)
        & (P[:, 2] > 0)
        & (m.sum(1) >= 8)
    )
    delta = np.where(good, P[:, 0], 0.0)
    uv = c + delta[:, None] * nrm
    d = lp.d_stator.copy()
    if good.any():
        p, _ = camera.intersect_sphere(uv[good])
        d[good] = p / radius_mm
    out = LinePoints(
        uv,
        lp.family,
        lp.index,
        lp.edge,
        lp.frac,
        lp.normal_px,
        lp.offset_px + delta,
        lp.contrast,
        lp.area_px,
        d,
        lp.mm_per_px,
    )
    if not return_rms:
        return out
    with np.errstate(invalid="ignore", over="ignore"):  # a failed site's parameters may not be finite
        ink, _, _ = _ink(s - P[:, :1], P[:, 1:2], a, b, taps, tw, sig_c)
        res = (y - (P[:, 3:4] + P[:, 4:5] * s - P[:, 2:3] * ink)) * w
        rms = np.sqrt((res * res).sum(1) / np.maximum(w.sum(1), 1.0))
    return out, np.where(good, rms, np.nan)
