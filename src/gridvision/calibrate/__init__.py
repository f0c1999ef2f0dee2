"""Calibration of a real rig from a hand-turned recording: bundle adjustment
(:mod:`~gridvision.calibrate.bundle`, re-exported here), the defocus blur from the line
profiles (:mod:`~gridvision.calibrate.defocus`), the stator frame set by the home frame's
refined pose (:mod:`~gridvision.calibrate.gauge`) and the report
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
from .defocus import DefocusEstimate, estimate_defocus

__all__ = [
    "PARAMETERS",
    "PRIOR_SIGMA",
    "UNITS",
    "Association",
    "Calibration",
    "DefocusEstimate",
    "associate",
    "adjust",
    "calibrate",
    "calibrated_rig",
    "estimate_defocus",
    "observability_advice",
    "observability_warnings",
    "thin",
    "subset_frames",
]
