"""Fusing the absolute grid encoder with the incremental optical sensors on SO(3).

A complementary filter: the fused orientation is propagated at the incremental rate by the
incremental encoder's relative motion, dR_k = R_inc(t_k) R_inc(t_k-1)^T (stator frame), and
pulled towards every absolute grid-encoder estimate (status ``ok``) by a fraction
K = 1 - exp(-dt_abs / tau) of the rotation between them:
R <- exp(K log(R_abs R^T)) R.  High rate comes from the incremental sensors, freedom from drift
from the grid: the error stays bounded by the grid's accuracy plus what the incremental
encoder drifts within about tau.
"""

from __future__ import annotations

import numpy as np

from ..core import conventions as cv

__all__ = ["complementary_filter"]


def complementary_filter(
    t_inc: np.ndarray,
    R_inc: np.ndarray,
    t_abs: np.ndarray,
    R_abs: np.ndarray,
    tau_s: float = 0.02,
    bias_gain: float = 0.1,
    R0: np.ndarray | None = None,
) -> np.ndarray:
    """Fused orientations (n, 3, 3) at the incremental times ``t_inc``.

    ``R_inc`` (n, 3, 3): the incremental encoder's integrated orientations (only their
    relative motion is used); ``t_abs``, ``R_abs`` (m,), (m, 3, 3): absolute estimates, NaN
    rows for frames that were not ok.  ``R0``: the start (default the first absolute estimate,
    else R_inc[0]).  ``bias_gain``: an integral term learns a constant drift rate of the
    incremental encoder (missed counts bias it one way) from the corrections, as a
    Mahony-type filter learns a gyro's bias; 0 disables it.
    """
    from ..core.conventions import exp_so3

    n = len(t_inc)
    out = np.empty((n, 3, 3))
    good = np.isfinite(R_abs).all(axis=(1, 2))
    t_a, R_a = np.asarray(t_abs)[good], np.asarray(R_abs)[good]
    R = (R_a[0] if len(R_a) else R_inc[0]) if R0 is None else np.asarray(R0, float)
    j = 0
    last_abs_t = None
    bias = np.zeros(3)  # learned drift rate of the incremental encoder, rad/s (stator)
    for i in range(n):
        if i > 0:
            dt_i = t_inc[i] - t_inc[i - 1]
            R = exp_so3(-bias * dt_i) @ (R_inc[i] @ R_inc[i - 1].T) @ R
        while j < len(t_a) and t_a[j] <= t_inc[i]:
            dt = t_a[j] - last_abs_t if last_abs_t is not None else tau_s
            k = 1.0 - np.exp(-max(dt, 0.0) / tau_s)
            e = cv.log_so3(R_a[j] @ R.T)
            R = exp_so3(k * e) @ R
            if last_abs_t is not None and dt > 0:
                bias -= bias_gain * e / dt
            last_abs_t = t_a[j]
            j += 1
        out[i] = R
    return out
