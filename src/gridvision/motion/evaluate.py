"""Comparing estimates with truth: per-frame errors and their statistics (degrees).

The error of an estimate R_est against R_true is the rotation R_est R_true^T, reported as its
angle and as the absolute components of its rotation vector about stator X, Y and Z (the
"per DOF" errors).  For an ``ambiguous`` estimate of a grid with spin symmetry s, the error is
taken to the nearest of the poses R_est Rot_u(m s) the images cannot tell apart.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..core import conventions as cv

__all__ = ["rotation_errors_deg", "error_stats", "poses_from_csv", "error_table"]


def rotation_errors_deg(R_est: np.ndarray, R_true: np.ndarray, modulo_spin_deg: float = 0.0) -> np.ndarray:
    """(n, 4) errors [angle, |about X|, |about Y|, |about Z|] in degrees; NaN rows where
    ``R_est`` is NaN."""
    R_est = np.asarray(R_est, float)
    R_true = np.asarray(R_true, float)
    out = np.full((len(R_est), 4), np.nan)
    ok = np.isfinite(R_est).all(axis=(1, 2))
    if not ok.any():
        return out
    Re, Rt = R_est[ok], R_true[ok]
    if modulo_spin_deg > 0:
        n = int(round(360.0 / modulo_spin_deg))
        S = cv.matrix_from_rotvec(np.stack([np.deg2rad(modulo_spin_deg) * np.arange(n), np.zeros(n), np.zeros(n)], 1))
        cands = Re[:, None] @ S[None]  # (m, n, 3, 3)
        ang = cv.angle_between_rotations(cands, Rt[:, None])
        Re = cands[np.arange(len(Re)), np.argmin(ang, axis=1)]
    rv = np.rad2deg(cv.rotvec_from_matrix(Re @ np.swapaxes(Rt, -1, -2)))
    out[ok] = np.column_stack([np.linalg.norm(rv, axis=1), np.abs(rv)])
    return out


#: error histograms (streaming percentiles, plots): log-spaced bins from 1e-7 to 360 deg
#: (relative resolution ~1 %), deg
ERROR_BIN_EDGES_DEG = np.concatenate([[0.0], np.logspace(-7, np.log10(360.0), 1600)])


def error_stats(err_deg: np.ndarray) -> dict:
    """max, RMS and p99 of each error column over the finite rows."""
    e = err_deg[np.isfinite(err_deg[:, 0])]
    if len(e) == 0:
        return {k: [float("nan")] * err_deg.shape[1] for k in ("max", "rms", "p99")}
    return {
        "max": e.max(axis=0).tolist(),
        "rms": np.sqrt((e**2).mean(axis=0)).tolist(),
        "p99": np.percentile(e, 99, axis=0).tolist(),
    }


def poses_from_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(status (n,) str, R (n, 3, 3) with NaN where no orientation was reported)."""
    rows = list(csv.DictReader(Path(path).open()))
    R = np.full((len(rows), 3, 3), np.nan)
    for i, r in enumerate(rows):
        if r["qw"]:
            R[i] = cv.matrix_from_quat_wxyz([float(r[k]) for k in ("qw", "qx", "qy", "qz")])
    return np.array([r["status"] for r in rows]), R


def error_table(poses_csv: str | Path, truth_csv: str | Path, modulo_spin_deg: float = 0.0) -> dict:
    """Statuses, per-frame errors ``(n, 4)`` deg and protection levels ``(n,)`` deg (NaN where
    none) of a poses CSV against a truth CSV."""
    from ..io import files as gio

    status, R = poses_from_csv(poses_csv)
    _, _, R_true = gio.read_truth(truth_csv)
    with Path(poses_csv).open() as fh:
        prot = np.array([float(r["protection_deg"]) if r.get("protection_deg") else np.nan for r in csv.DictReader(fh)])
    return {"status": status, "err_deg": rotation_errors_deg(R, R_true, modulo_spin_deg), "protection_deg": prot}


def wrong_ok(status: np.ndarray, err_deg: np.ndarray, protection_deg: np.ndarray) -> int:
    """ok frames whose total error exceeds their protection level (or that have none): broken
    promises."""
    ok = np.asarray(status) == "ok"
    return int(np.sum(ok & ~(err_deg[:, 0] <= protection_deg)))
