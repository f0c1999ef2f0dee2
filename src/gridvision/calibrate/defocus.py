"""The rig's defocus blur from a recording (:func:`estimate_defocus`): what the profile line
estimator (``recover --line-fit profile``, :mod:`gridvision.encoder.linefit`) needs and the
bundle adjustment cannot see.

The line points of the adjustment are centroids, which need no blur model, so a rig
calibrated from a nominal one would keep the nominal rig's ``[blur] defocus_sigma_px``; the
profile fit models each line as a box blurred by exactly that sigma, and with the wrong one it
is biased (``benchmarks/calibration.py --line-fit profile``: a calibrated rig with the nominal 0 px
where the frames have 0.7 px recovers 5.8x less accurately than the true rig).  Here the line
sites of a few frames, measured where the calibrated rig at the frames' fitted poses puts them,
are fitted by the profile fit for a trial sigma; the sigma whose fits leave the smallest
residual (the median over the sites of each site's mean square) is the estimate (bounded
Brent search on [0, 2] px, to 0.01 px).  The blur model is the one the tracker's profile fit
uses (``discrete``: gridvision's image formation, a Gaussian kernel on the pixel grid).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..encoder import extract
from ..encoder.judge import Thresholds
from ..rig.optics import line_width_px
from ..rig.spec import Rig

__all__ = ["DefocusEstimate", "estimate_defocus"]


@dataclass(frozen=True)
class DefocusEstimate:
    """``sigma_px``: the estimated Gaussian defocus (px); ``residual``: the median per-site RMS
    profile-fit residual at it, as a fraction of full scale; ``sites``, ``frames``: what it was
    estimated from."""

    sigma_px: float
    residual: float
    sites: int
    frames: int


def estimate_defocus(
    rig: Rig,
    frames,
    poses: dict,
    search_px: float = 2.0,
    sites_per_sensor: int = 40,
    bounds: tuple[float, float] = (0.0, 2.0),
    thresholds: Thresholds | None = None,
    seed: int = 0,
) -> DefocusEstimate | None:
    """The defocus sigma (px) that best explains the line profiles of ``frames`` (module
    docstring).  ``frames``: iterable of :class:`gridvision.io.Frame`; those whose index is a
    key of ``poses`` (frame index -> R_stator_from_rotor (3, 3), e.g. a calibrated rig's fitted
    poses) are used; ``rig``: the camera models to predict the line sites with.  At most
    ``sites_per_sensor`` sites of each sensor and frame (a fixed random choice).  None when no
    site was measured."""
    from scipy.optimize import minimize_scalar

    from ..encoder.linefit import refine_lines

    th = thresholds or Thresholds()
    cams = {c.name: c for c in rig.cameras}
    rng = np.random.default_rng(seed)
    work, used = [], 0
    for fr in frames:
        if used == len(poses):
            break  # every frame asked for is in (a recording is read in frame order)
        if fr.index not in poses:
            continue
        used += 1
        for n, (img, win) in fr.images.items():
            cam = cams.get(n)
            if cam is None:
                continue
            f = extract.normalise_image(img, cam.spec.bit_depth)
            lw = line_width_px(rig, cam)
            lp = extract.measure_lines(
                f, win, cam, poses[fr.index], rig.grid, rig.radius_mm, search_px, lw, th.min_contrast, th.faint_fraction
            )
            if len(lp) > sites_per_sensor:
                keep = np.sort(rng.choice(len(lp), sites_per_sensor, replace=False))
                lp = dataclasses.replace(lp, **{k.name: getattr(lp, k.name)[keep] for k in dataclasses.fields(lp)})
            if len(lp):
                work.append((f, win, lp, cam, lw))
    if not work:
        return None

    def misfit(sigma: float) -> float:
        rms = np.concatenate(
            [refine_lines(f, w, lp, cam, rig.radius_mm, lw, sigma, return_rms=True)[1] for f, w, lp, cam, lw in work]
        )
        rms = rms[np.isfinite(rms)]
        return float(np.median(rms * rms)) if len(rms) else np.inf

    best = minimize_scalar(misfit, bounds=bounds, method="bounded", options={"xatol": 0.01})
    sigma, fun = float(best.x), float(best.fun)
    # below ~0.21 px the discrete kernel's side taps vanish (under 1e-5 of the sum): every such
    # sigma is the same model as no blur, and then no blur is the answer
    sharp = misfit(0.0) if bounds[0] <= 0.0 else np.inf
    if sharp <= fun:
        sigma, fun = 0.0, sharp
    return DefocusEstimate(sigma, float(np.sqrt(fun)), int(sum(len(x[2]) for x in work)), used)
