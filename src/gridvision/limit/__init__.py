"""The physical limit of a rig: the Cramér-Rao lower bound of its orientation estimate from the
image-formation model (:mod:`~gridvision.limit.bound`, re-exported here), against which the
encoder's accuracy is measured (``gridvision bench --suite limit``,
:mod:`gridvision.tools.limitbench`, ``docs/limit.md``).

May import: core, rig, io, motion, render, encoder.
"""

from .bound import (
    DEFAULT_STEP_RAD,
    QUANTISATION_VAR_DN2,
    ExpectedImage,
    FisherInfo,
    crlb,
    crlb_rms_deg,
    fisher_information,
    inclined_pose,
    ml_fit,
    readout_windows,
    rms_deg,
)

__all__ = [
    "ExpectedImage",
    "FisherInfo",
    "fisher_information",
    "crlb",
    "rms_deg",
    "crlb_rms_deg",
    "readout_windows",
    "inclined_pose",
    "ml_fit",
    "DEFAULT_STEP_RAD",
    "QUANTISATION_VAR_DN2",
]
