"""Can a coded grid be read in the window recovery looks at? (issue 21)

A grey- or width-coded grid identifies a line from the codes of ``[grid.coding] window``
consecutive lines (a coarse-fine grid from ``every`` lines: one bold one among them).  A
readout window that spans fewer lines than that cannot read one code word in a frame, and
acquisition stays ``ambiguous`` ("codes not conclusive"); the README's example rig did that in
its quarter window (30 of 30 frames ambiguous) with no warning.  :func:`code_window_warnings` gives the figures: grid
lines visible across the window (the smaller of the two image axes, cells measured where the
optical axis meets the sphere, as :func:`gridvision.rig.camera.check_view` does) against the
lines a word needs.
"""

from __future__ import annotations

import numpy as np

__all__ = ["lines_across", "code_window_warnings"]


def lines_across(cam, grid, width_px: int, height_px: int) -> tuple[float, float]:
    """Grid cells (lines) across a window of ``width_px`` x ``height_px`` px of camera ``cam``,
    along its rows and its columns, at the view's centre: the window's extent in mm over the
    cell (the finer of d_alpha, d_beta) in mm."""
    uv = np.array([(cam.width_px - 1) / 2, (cam.height_px - 1) / 2])
    _, range_mm = cam.intersect_sphere(uv)
    range_mm = float(range_mm) if np.isfinite(range_mm) else float(cam.spec.working_distance_mm)
    cell_mm = cam.radius_mm * np.deg2rad(min(grid.d_alpha_deg, grid.d_beta_deg))
    return width_px * range_mm / cam.fx_px / cell_mm, height_px * range_mm / cam.fy_px / cell_mm


def code_window_warnings(rig, window: str = "quarter") -> list[str]:
    """One warning per sensor whose ``window`` (``quarter`` or ``full``) shows fewer grid
    lines than one code word needs; [] for a plain grid or a window wide enough."""
    from .readout import quarter_window

    coding = rig.grid.coding
    if coding.kind == "none":
        return []
    need = coding.every if coding.kind == "coarse_fine" else coding.window
    out = []
    for cam in rig.cameras:
        s = cam.spec
        w = quarter_window(s) if window == "quarter" else None
        ww, wh = (w.col1 - w.col0 + 1, w.row1 - w.row0 + 1) if w is not None else (s.width_px, s.height_px)
        nu, nv = lines_across(cam, rig.grid, ww, wh)
        if min(nu, nv) >= need:
            continue
        fu, fv = lines_across(cam, rig.grid, s.width_px, s.height_px)
        full = f"; the full frame ({s.width_px} x {s.height_px} px) shows about {fu:.1f} x {fv:.1f}" + (
            " (recover --full-frame)" if min(fu, fv) >= need and window != "full" else ", too few as well"
        )
        out.append(
            f"rig {rig.name}: sensor {s.name}'s {window} window ({ww} x {wh} px) shows about {nu:.1f} x "
            f"{nv:.1f} grid lines, fewer than the {need} consecutive lines its {coding.kind} code needs to "
            f"read one word in one frame: acquisition there can stay ambiguous (codes not conclusive) until "
            f"tracking has gathered the codes over many frames{full}; or use a "
            f"shorter lens, a larger working distance, a finer grid or a shorter [grid.coding] "
            f"{'every' if coding.kind == 'coarse_fine' else 'window'}"
        )
    return out
