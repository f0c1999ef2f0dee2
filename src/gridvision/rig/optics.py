"""Optics of a mounted sensor seen from the grid: how big a cell and a line are in pixels, and
the patent's search radius r_m.  Pure functions of the rig and a :class:`~gridvision.rig.Camera`
(used by extraction, identification and tracking alike)."""

from __future__ import annotations

import numpy as np

from .camera import Camera
from .spec import Rig

__all__ = ["line_width_px", "cell_px", "search_radius_px", "px_per_mm"]


def px_per_mm(camera: Camera) -> float:
    """Pixels per mm of sphere surface at the optical centre (the finer of the two pitches)."""
    return max(camera.fx_px, camera.fy_px) / camera.spec.working_distance_mm


def line_width_px(rig: Rig, camera: Camera) -> float:
    """The grid line's width in pixels at the optical centre (H direction, the finer pitch)."""
    mm_per_px = camera.spec.working_distance_mm / camera.fx_px
    return rig.grid.line_width_mm / mm_per_px


def cell_px(rig: Rig, camera: Camera) -> float:
    """Smallest grid cell side in pixels near the optical centre (beta cells shrink as sin a)."""
    mm_per_px = camera.spec.working_distance_mm / min(camera.fx_px, camera.fy_px)
    cell_mm = rig.radius_mm * np.deg2rad(min(rig.grid.d_alpha_deg, rig.grid.d_beta_deg))
    return cell_mm / mm_per_px


def search_radius_px(
    rig: Rig, camera: Camera, frame_dt_s: float, margin_px: float = 1.5, cap_cells: float = 0.4
) -> tuple[float, bool]:
    """The patent's r_m: how far a line can move in one frame at the rated speed, plus a
    ``margin_px`` margin, capped at ``cap_cells`` of a cell (beyond that neighbouring lines are
    confused); the defaults are :class:`gridvision.encoder.judge.Thresholds`'.

    Returns (r_m px, within_limit); within_limit is False when the rated speed needs more than
    the cap at this frame interval (s), i.e. tracking can lose lock.
    """
    move = np.deg2rad(rig.rated_speed_deg_s) * frame_dt_s * rig.radius_mm * px_per_mm(camera)
    cap = cap_cells * cell_px(rig, camera)
    r = move + margin_px
    return float(min(r, cap)), bool(r <= cap)
