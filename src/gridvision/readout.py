"""CCD readout timing: the frame rate a readout window allows (patent's partial-frame capture).

Rows outside the window are shifted out fast; each read row costs a transfer overhead plus its
window columns at the pixel rate, and its other columns are shifted fast.  Light integration of
the next frame overlaps the readout and computation of the last (patent FIG. 8), so the frame
time is the larger of the two.  The defaults of ``[[sensor]] readout_*`` are chosen so that a
quarter window (half the rows and half the columns of the TC211) reads at the patent's figure,
up to 480 fps (16 x RS-170's 30 fps); the patent gives no finer timing, so treat the model as a
calibrated estimate, not a datasheet.
"""

from __future__ import annotations

from .rig import SensorSpec, Window

__all__ = ["frame_time_s", "frame_rate_hz", "PATENT_QUARTER_FPS", "quarter_window"]

#: the patent's figure for a quarter-frame window
PATENT_QUARTER_FPS = 480.0


def readout_time_s(spec: SensorSpec, window: Window) -> float:
    """Time to shift out one frame through ``window`` (s)."""
    rows_read, cols_read = window.shape
    rows_skip = spec.height_px - rows_read
    cols_skip = spec.width_px - cols_read
    per_row = spec.readout_row_overhead_s + cols_read / spec.readout_pixel_rate_hz \
        + cols_skip * spec.readout_skip_col_s
    return rows_read * per_row + rows_skip * spec.readout_skip_row_s


def frame_time_s(spec: SensorSpec, window: Window) -> float:
    """Frame period with integration overlapped: max(readout, integration) (s)."""
    return max(readout_time_s(spec, window), spec.integration_s)


def frame_rate_hz(spec: SensorSpec, window: Window) -> float:
    return 1.0 / frame_time_s(spec, window)


def quarter_window(spec: SensorSpec) -> Window:
    """Half the rows and half the columns, centred (the patent's quarter frame)."""
    h, w = spec.height_px // 2, spec.width_px // 2
    r0, c0 = (spec.height_px - h) // 2, (spec.width_px - w) // 2
    return Window(r0, r0 + h - 1, c0, c0 + w - 1)
