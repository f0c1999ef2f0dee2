"""Calibration of a real rig from a hand-turned recording: bundle adjustment
(:mod:`~gridvision.calibrate.bundle`, re-exported here) and its report
(:mod:`~gridvision.calibrate.report`).

May import: core, rig, io, motion, encoder.
"""

from .bundle import (
    PARAMETERS,
    PRIOR_SIGMA,
    UNITS,
    Association,
    Calibration,
    adjust,
    associate,
    calibrate,
    calibrated_rig,
    observability_advice,
    observability_warnings,
    subset_frames,
    thin,
)

__all__ = [
    "PARAMETERS",
    "PRIOR_SIGMA",
    "UNITS",
    "Association",
    "Calibration",
    "associate",
    "adjust",
    "calibrate",
    "calibrated_rig",
    "observability_advice",
    "observability_warnings",
    "thin",
    "subset_frames",
]
