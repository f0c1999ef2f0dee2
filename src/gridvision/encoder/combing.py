"""The judge's combing test: does a frame taken as one exposure hold two (interlaced video)?

An interlaced camera (RS-170) exposes the even and the odd sensor rows one field interval apart
and stores them as one frame.  Of a moving grid the two fields then show two poses, and a fit
over the whole frame lands between them, with residuals that the image's own scatter does not
reveal (issue 19: 30 of 30 such frames ``ok``, 0.18-0.20 deg off against a 0.05 deg protection
level; now none, each ``lost`` for combing: docs/guide/recovering.md, "Interlaced video").

The test (:func:`field_fits`): each field -- the even rows and the odd rows of the frame, each on
its own sensor rows with the rows between interpolated (:func:`gridvision.io.fields.split_field`)
-- is measured around the frame's pose, on the sites the frame's own fit kept, and fitted on its
own, exactly as a frame is.  Taken as
one exposure, both fields see the same pose, so each field's fit lies within its own protection
level of it and the two fits lie within the sum of the two levels of each other -- closer, in
fact: the levels' bias terms are common to both fields and cancel, their noise terms add in
quadrature, so the test allows :attr:`~gridvision.encoder.judge.Thresholds.combing_fraction`
(0.5) of the sum.  When they lie farther apart, or a field's own fit has no finite protection
level while the frame's has one, the frame is not one exposure: it is ``lost``, with a reason
that says to set ``[[sensor]] interlaced`` (or ``recover --interlaced``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.kernels import angle_between
from ..io.fields import split_field
from . import extract, judge, solvers

__all__ = ["FieldCheck", "field_fits", "site_keys", "combing_reason"]


@dataclass(frozen=True)
class FieldCheck:
    """The two fields' fits of one frame: ``disagreement_rad`` between them, ``allowed_rad`` (the
    sum of their protection levels), ``points`` (inlier line points of each field)."""

    disagreement_rad: float
    allowed_rad: float
    points: tuple[int, int]

    @property
    def combed(self) -> bool:
        """Whether the fields disagree beyond what one exposure allows, or a field's own fit has
        no finite protection level while the frame's has one (never seen on a progressive frame
        of the hostile corpus; on combed frames at 90 deg/s, acquired 0.7-1.1 deg off)."""
        return not (self.disagreement_rad <= self.allowed_rad and math.isfinite(self.allowed_rad))


def site_keys(lp) -> np.ndarray:
    """One int64 key per line point of ``lp`` (:class:`gridvision.encoder.extract.LinePoints`):
    its site (family, line index, edge, position along the edge), the same in any measurement
    of the same predicted sites."""
    fam = np.asarray(lp.family, np.int64)
    idx = np.asarray(lp.index, np.int64)
    edge = np.asarray(lp.edge, np.int64)
    frac = np.rint(np.asarray(lp.frac, float) * 1000.0).astype(np.int64)
    return ((fam * (1 << 20) + idx) * (1 << 20) + edge) * 1024 + frac


def _member(keys: np.ndarray, sorted_keys: np.ndarray | None) -> np.ndarray:
    """Which of ``keys`` are in ``sorted_keys`` (ascending), as a boolean mask."""
    if sorted_keys is None or len(sorted_keys) == 0:
        return np.zeros(len(keys), bool)
    at = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return sorted_keys[at] == keys


def field_fits(
    frames: dict,
    windows: dict,
    cameras: dict,
    R: np.ndarray,
    grid,
    radius_mm: float,
    search_px: dict,
    line_px: dict,
    th: judge.Thresholds,
    min_points: int,
    observations,
    keep: dict | None = None,
) -> FieldCheck | None:
    """Fit the even-row field and the odd-row field of ``frames`` (sensor -> (image as read,
    Window it covers)) on their own, each measured around ``R`` in the readout ``windows`` the
    frame's fit used, and compare them (module docstring).  ``observations``: the tracker's
    stacking of line points (:func:`gridvision.encoder.tracking.observations`, given so that
    this module need not import the tracker).  ``keep``: sensor -> :func:`site_keys` of the
    sites the frame's own fit kept (its inliers), ascending: each field is fitted on those sites only, so
    that what the frame's fit set aside (a corrupted image, dust) does not enter a field's.
    None when a field has fewer than ``min_points`` inlier points (no evidence either way)."""
    fits = []
    for offset in (0, 1):
        lines = {}
        for name, (img, avail) in frames.items():
            w = windows.get(name)
            if w is None:
                continue
            cam = cameras[name]
            # only the window's rows are split (the field keeps the sensor's row parity)
            part = img[w.row0 - avail.row0 : w.row1 - avail.row0 + 1, w.col0 - avail.col0 : w.col1 - avail.col0 + 1]
            field = split_field(part, w, offset)
            lines[name] = (
                cam,
                extract.measure_lines(
                    field,
                    w,
                    cam,
                    R,
                    grid,
                    radius_mm,
                    search_px[name],
                    line_px[name],
                    th.min_contrast,
                    th.faint_fraction,
                    bit_depth=cam.spec.bit_depth,
                ),
            )
            if keep is not None:
                lp = lines[name][1]
                lines[name] = (cam, lp.subset(_member(site_keys(lp), keep.get(name))))
        obs = observations(lines)
        if len(obs) < min_points:
            return None
        fit = solvers.fit_rotation(R, obs, grid, radius_mm, huber_px=th.huber_px, outlier_px=th.outlier_px)
        n_in = int(np.count_nonzero(fit.inlier))
        if n_in < min_points or fit.H_rotor is None:
            return None
        pl = judge.protection_rad(fit.H_rotor, fit.residuals_px, th, fit.inlier)
        fits.append((fit.R_stator_from_rotor, pl, n_in))
    (R0, pl0, n0), (R1, pl1, n1) = fits
    return FieldCheck(float(angle_between(R0, R1)), th.combing_fraction * (pl0 + pl1), (n0, n1))


def combing_reason(check: FieldCheck, fraction: float = 0.5) -> str:
    """The ``lost`` reason of a combed frame (``fraction``: :attr:`Thresholds.combing_fraction`)."""
    if math.isfinite(check.allowed_rad):
        why = (
            f"its even rows' fit is {math.degrees(check.disagreement_rad):.3f} deg from its odd rows' "
            f"(one exposure allows {math.degrees(check.allowed_rad):.3f} deg, {fraction:g} x the two "
            f"fields' protection levels)"
        )
    else:
        why = "its even or its odd rows alone give no finite protection level, as one exposure would"
    return (
        f"combing: the frame looks interlaced (two fields): {why}; set [[sensor]] interlaced or "
        f"recover --interlaced to track each field at its own time"
    )
