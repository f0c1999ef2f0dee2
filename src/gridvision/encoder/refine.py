"""Photometric refinement: the last step of a frame's pose, a Gauss-Newton alignment of every
sensor's readout window against the rig's expected image (issue 20, ``--refine photometric``).

The line-based solvers locate each grid line by its centre and fit the pose to those centres;
a centre estimate carries a pixel-phase bias (``docs/limit.md``: up to 0.04 px, pulled to pixel
centres), and it uses a few pixels of each line.  The refinement instead fits the pixels
themselves: from the solver's pose ``R0`` it minimises, over the usable pixels of every
sensor's window,

    sum_s sum_px  w_px (DN_px - m_s,px)^2,
    m_s = (1 + a_s) (mu_s(R) - dark) + dark + b_s,        R = exp([theta]x) R0

with ``mu_s(R)`` the expected image (:class:`gridvision.render.expected.ExpectedImage`: the
exact renderer through the image formation and the rig's blur), ``w = 1 / var`` the rig's noise
variance at the start, theta the stator-frame rotation vector (rad) and, per sensor, a gain
``a_s`` and an offset ``b_s`` (DN) estimated with it (an illumination that drifted from the rig
file's).  The derivative of ``mu`` on so(3) is taken once, at ``R0`` (central differences,
:data:`~gridvision.render.expected.DEFAULT_STEP_RAD`), and reused by every iteration: the
start is within ~1e-5 rad of the optimum, where the Jacobian does not change.  This is the
maximum-likelihood estimator of the rotation under the rig's Gaussian noise model -- the one the
Cramér-Rao bound of :mod:`gridvision.limit` is the limit of (its efficiency: ``docs/limit.md``).

Gross outliers (a finger, dirt, a glint the model does not have) are pixels whose residual
exceeds both 5 sigma of the noise model and a quarter of the grid's contrast, and the pixels
next to them (an occluder's soft rim); they get no weight.  The test is made at every iteration,
the first included: the gain and offset are fitted first, at the solver's pose, which is close
enough (~0.01 deg) for the residuals to show what the model does not explain.

What it promises is bounded by what it starts from: the solver's pose carries a protection
level ``PL`` from independent evidence (:mod:`gridvision.encoder.judge`).  The tracker accepts the
refined pose only when it lies within ``PL`` of the solver's, and then gives it the protection
level ``PL + |shift|`` (the triangle inequality: the truth is within PL of the solver's pose);
otherwise it keeps the solver's pose and says why (:class:`Refinement`, the poses CSV's
``refine`` column).

Part of :mod:`gridvision.encoder` (may import: core, rig, io, motion, render).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..core.conventions import angle_between_rotations, exp_so3
from ..render.expected import DEFAULT_STEP_RAD, ExpectedImage, SensorModels
from ..rig.spec import Rig
from ..rig.window import Window

__all__ = ["Refinement", "photometric_refine", "PhotometricRefiner", "REFINE_MODES", "refine_reason"]

#: the ``refine`` settings: ``none`` (the solver's pose) or ``photometric`` (this module)
REFINE_MODES = ("none", "photometric")

#: an outlier's residual is above this many sigma of the noise model ...
_OUTLIER_SIGMA = 5.0
#: ... and above this fraction of the grid's contrast (DN) -- a model error at an edge is a few
#: per cent of it; an occluder's is most of it
_OUTLIER_CONTRAST = 0.25


@dataclass(frozen=True)
class Refinement:
    """One frame set's photometric refinement.

    ``R_stator_from_rotor`` (3, 3): the refined pose (None when it failed: ``why`` says why).
    ``shift_rad``: angle between it and the start.  ``cov_stator_rad2`` (3, 3): the inverse of
    the fit's information for the rotation (nuisance gain and offset profiled out), rad^2, stator
    frame, scaled by ``max(1, chi2_per_pixel)`` (a bias of the model is not in it).
    ``chi2_per_pixel``: the weighted residual's mean square over the pixels used (about 1 when
    the model and the noise model hold).
    ``gain``, ``offset_dn``: per sensor, the estimated ``a_s`` and ``b_s``.
    """

    R_stator_from_rotor: np.ndarray | None
    shift_rad: float = float("nan")
    iterations: int = 0
    pixels: int = 0
    outliers: int = 0
    chi2_per_pixel: float = float("nan")
    cov_stator_rad2: np.ndarray | None = None
    gain: dict | None = None
    offset_dn: dict | None = None
    why: str = ""


def photometric_refine(
    model: ExpectedImage,
    frames: Mapping[str, np.ndarray],
    R_start: np.ndarray,
    iters: int = 4,
    step_rad: float = DEFAULT_STEP_RAD,
    tol_rad: float = 2e-8,
    estimate_gain: bool = True,
) -> Refinement:
    """Refine ``R_start`` (R_stator_from_rotor, 3x3) against the frames (sensor -> the pixels of
    that sensor's window in ``model``, DN as read).  Module docstring: the model and the
    outlier rule.  ``estimate_gain=False`` holds gain and offset at the rig file's."""
    R0 = np.asarray(R_start, float)
    names = [n for n in model.names if n in frames]
    if not names:
        return Refinement(None, why="no sensor's window to refine against")
    mu = model.mean_dn(R0)
    var = model.variance_dn2(mu)
    use = model.usable(mu)
    J = model.jacobian_dn(R0, step_rad)
    g = model.rig.grid
    dark = float(model.rig.noise.dark_dn)
    data, w, Jr, keep = {}, {}, {}, {}
    for n in names:
        img = np.asarray(frames[n], np.float64)
        if img.shape != mu[n].shape:
            raise ValueError(f"sensor {n}: window pixels {img.shape}, the model's window is {mu[n].shape}")
        fs = model.full_scale[n]
        u = use[n] & (img < fs) & (img > 0)  # clipped pixels carry no information
        data[n], w[n], Jr[n], keep[n] = img[u], 1.0 / var[n][u], J[n][u], u
    ink = abs(g.background_reflectance - g.line_reflectance) * model.rig.illumination.gain
    contrast = {n: ink * model.full_scale[n] for n in names}
    k = len(names)
    p = np.zeros(3 + 2 * k)  # theta (3), then per sensor (a, b)
    if estimate_gain:  # the lighting first, at the start's pose, so that the first outlier test is fair
        for i, n in enumerate(names):
            p[3 + 2 * i : 5 + 2 * i] = _lighting(data[n] - dark, mu[n][keep[n]] - dark, w[n], contrast[n])
    R = R0
    it, chi2, npx, nout, H = 0, float("nan"), 0, 0, None
    for it in range(1, iters + 1):
        if it > 1:
            mu = model.mean_dn(R)
        H = np.zeros((3 + 2 * k, 3 + 2 * k))
        rhs = np.zeros(3 + 2 * k)
        chi2, npx, nout = 0.0, 0, 0
        for i, n in enumerate(names):
            a, b = p[3 + 2 * i], p[4 + 2 * i]
            m0 = mu[n][keep[n]]
            res = data[n] - ((1.0 + a) * (m0 - dark) + dark + b)
            sel = _inliers(res, w[n], contrast[n], keep[n])
            ww, rr = w[n][sel], res[sel]
            cols = [Jr[n][sel] * (1.0 + a)]
            if estimate_gain:
                cols.append(np.stack([m0[sel] - dark, np.ones(rr.size)], axis=1))
            A = np.concatenate(cols, axis=1)
            idx = [0, 1, 2] + ([3 + 2 * i, 4 + 2 * i] if estimate_gain else [])
            Aw = A * ww[:, None]
            H[np.ix_(idx, idx)] += Aw.T @ A
            rhs[idx] += Aw.T @ rr
            chi2 += float(ww @ (rr * rr))
            npx += int(sel.sum())
            nout += int((~sel).sum())
        if not estimate_gain:
            H[3:, 3:] += np.eye(2 * k)  # the nuisance rows are empty: hold them at zero
        else:
            # a sensor with no usable pixel left has empty nuisance rows: hold its lighting, and
            # refine the rotation from the other sensors
            empty = np.flatnonzero(np.diag(H)[3:] <= 0) + 3
            H[empty, empty] = 1.0
        try:
            d = np.linalg.solve(H, rhs)
        except np.linalg.LinAlgError:
            return Refinement(None, why="the windows do not constrain the rotation (singular information)")
        if not np.all(np.isfinite(d)):
            return Refinement(None, why="the alignment diverged (non-finite step)")
        p[3:] += d[3:]
        R = exp_so3(d[:3]) @ R
        if float(np.linalg.norm(d[:3])) < tol_rad:
            break
    try:
        # scaled by the fit's own residual where it exceeds the noise model (a model that does
        # not quite fit: the solvers' covariances are scaled by their residuals likewise)
        cov_full = np.linalg.inv(H) * max(1.0, chi2 / max(npx, 1))
    except np.linalg.LinAlgError:
        return Refinement(None, why="the windows do not constrain the rotation (singular information)")
    shift = float(angle_between_rotations(R0, R))
    return Refinement(
        R,
        shift_rad=shift,
        iterations=it,
        pixels=npx,
        outliers=nout,
        chi2_per_pixel=chi2 / max(npx, 1),
        cov_stator_rad2=cov_full[:3, :3],
        gain={n: float(p[3 + 2 * i]) for i, n in enumerate(names)},
        offset_dn={n: float(p[4 + 2 * i]) for i, n in enumerate(names)},
    )


def _outlying(res: np.ndarray, w: np.ndarray, contrast_dn: float) -> np.ndarray:
    """Pixels whose residual exceeds both 5 sigma of the noise model and a quarter of the grid's
    contrast."""
    big = np.abs(res)
    return (big * np.sqrt(w) > _OUTLIER_SIGMA) & (big > _OUTLIER_CONTRAST * contrast_dn)


def _inliers(res: np.ndarray, w: np.ndarray, contrast_dn: float, keep: np.ndarray) -> np.ndarray:
    """The pixels (of those ``keep`` selects in the window) that are not outliers and do not touch
    one: an occluder's soft rim, below the threshold, is dropped with it (a 3 x 3 dilation)."""
    out = _outlying(res, w, contrast_dn)
    if not out.any():
        return ~out
    import cv2

    img = np.zeros(keep.shape, np.uint8)
    img[keep] = out
    return ~cv2.dilate(img, np.ones((3, 3), np.uint8)).astype(bool)[keep]


def _lighting(data: np.ndarray, signal: np.ndarray, w: np.ndarray, contrast_dn: float) -> np.ndarray:
    """Gain and offset ``(a, b)`` of ``data ~ (1 + a) signal + b`` (both above the dark level),
    weighted least squares, refitted once without the outliers of the first fit."""
    y = data - signal
    ww = w
    ab = np.zeros(2)
    for _ in range(2):
        wx, wy = ww * signal, ww * y
        H = np.array([[wx @ signal, wx.sum()], [wx.sum(), ww.sum()]])
        g = np.array([wx @ y, wy.sum()])
        if abs(np.linalg.det(H)) <= 1e-12 * max(H[0, 0] * H[1, 1], 1e-300):
            return np.zeros(2)
        ab = np.linalg.solve(H, g)
        ww = np.where(_outlying(y - ab[0] * signal - ab[1], w, contrast_dn), 0.0, w)
    return ab


class PhotometricRefiner:
    """The refinement of a tracker's frames: the rig's full-frame sensor models built once
    (:class:`~gridvision.render.expected.SensorModels`), the expected image of the last few
    window sets kept (a tracked pose reads the same windows for many frames).

    Call it with the frames as the tracker holds them (sensor -> (image, Window it covers)),
    the windows the solver read, and the solver's pose.
    """

    def __init__(self, rig: Rig, cache: int = 8, iters: int = 4):
        self.rig = rig
        self.iters = iters
        # built now (about 0.1-0.3 s), not at the first ok frame: a live run must not stall then
        self._sensors = SensorModels(rig)
        self._cache: dict = {}
        self._size = cache

    def _model(self, windows: Mapping[str, Window]) -> ExpectedImage:
        key = tuple(sorted((n, w.row0, w.row1, w.col0, w.col1) for n, w in windows.items()))
        m = self._cache.pop(key, None)
        if m is None:
            m = ExpectedImage(self.rig, windows, self._sensors)
        self._cache[key] = m  # most recent last
        while len(self._cache) > self._size:
            self._cache.pop(next(iter(self._cache)))
        return m

    def __call__(self, frames: Mapping[str, tuple], windows: Mapping[str, Window], R_start: np.ndarray) -> Refinement:
        pix, wins = {}, {}
        for n, w in windows.items():
            if n not in frames or w is None:
                continue
            img, avail = frames[n]
            r0, c0 = w.row0 - avail.row0, w.col0 - avail.col0
            if r0 < 0 or c0 < 0 or w.row1 > avail.row1 or w.col1 > avail.col1:
                continue  # the solver read beyond this image (cannot happen for a tracked window)
            pix[n] = img[r0 : r0 + w.shape[0], c0 : c0 + w.shape[1]]
            wins[n] = w
        if not pix:
            return Refinement(None, why="no sensor's window to refine against")
        return photometric_refine(self._model(wins), pix, R_start, iters=self.iters)


def refine_reason(ref: Refinement, protection_rad: float) -> str:
    """Why a refinement is not used ("" when it is): it failed, or it moved the pose farther
    than the solver's protection level (the two estimates disagree; the solver's, which the
    independent evidence checked, is kept)."""
    if ref.R_stator_from_rotor is None:
        return ref.why
    if not ref.shift_rad <= protection_rad:
        return (
            f"the photometric fit moved the pose {math.degrees(ref.shift_rad):.4g} deg, beyond the solver's "
            f"protection level {math.degrees(protection_rad):.4g} deg: the solver's pose is kept"
        )
    return ""
