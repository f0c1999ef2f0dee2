"""One frame's row of a closed-loop run's frame log, the same for the offline and the live feed
(:mod:`gridvision.motor.sim`, :mod:`gridvision.motor.liveloop`)."""

from __future__ import annotations

import numpy as np

from ..core import conventions as cv

__all__ = ["frame_log_entry"]


def frame_log_entry(k: int, t_k: float, t_avail: float, est, R_true) -> tuple:
    """One frame's row of a feed's ``frame_log``: (k, exposure time s, arrival s, status,
    reason, error deg against ``R_true`` (the pose at the exposure's centre; NaN without a pose
    or a truth), protection deg, the tracker's R or NaNs, R_true or NaNs)."""
    R_est = est.R_stator_from_rotor
    nan3 = np.full((3, 3), np.nan)
    err = (
        float("nan")
        if R_est is None or R_true is None
        else float(np.rad2deg(cv.angle_between_rotations(R_est, R_true)))
    )
    return (
        k,
        t_k,
        t_avail,
        est.status,
        est.reason,
        err,
        est.protection_deg,
        R_est if R_est is not None else nan3,
        R_true if R_true is not None else nan3,
    )
