"""CCD readout timing: the frame rate a readout window allows (patent's partial-frame capture).

Model (patent FIG. 8A-8B: fast row shifts up to row n, rows n..m read, in each read row a fast
column shift up to column j and columns j..k read through the flash ADC):

    readout = rows_read * (row_overhead + cols_read / pixel_rate + cols_skipped * skip_col)
              + rows_skipped * skip_row
    frame   = max(readout, integration)

Light integration of the next frame overlaps the readout and computation of the last (patent
FIG. 8), so the frame time is the larger of the two.

**The 480 fps is calibrated, not derived.**  The patent says only that "shifting out
one-fourth of an image can increase the frame rate up to 480 fps, not including the time
required for illumination and image processing" (16 x RS-170's 30 fps); it gives no clock.
The defaults of ``[[sensor]] readout_*`` assume a row overhead of 4 us, a skipped row of 1 us
and a skipped column of 50 ns (assumptions, not datasheet figures) and then pick the pixel
rate, 6.2 MHz, that makes the quarter window (82 rows x 96 columns, rows 41-122 and columns
48-143 of the TC211's 165 x 192) read in 2.074 ms: 482 fps.  The full frame's 173 fps
(5.77 ms) follows from the same assumed constants.  The 480 fps itself needs only an
effective 3.78 Mpixel/s over the quarter window (7,872 pixels in 2.083 ms, everything
included).

**What the clocking the sources give would allow.**  The one clock figure in the sources is
the flash ADC's (Motorola MC10319, up to 25 MHz, patent).  At 25 MHz the conversions alone
take 7,872 / 25 MHz = 315 us for the quarter window and 31,680 / 25 MHz = 1.267 ms for the full
frame: at most 3,176 fps and 789 fps.  With the model's assumed row and skip times at 25 MHz
the readout takes 1.119 ms and 1.927 ms: 893 fps and 519 fps (the 1 ms integration does not
bind).  The TC211's own limits on its parallel (row) and serial (column) clocks are not in the
sources -- its datasheet is not among them -- so these are upper figures set by the ADC, not a
datasheet timing; the 480 fps the model reproduces is about half of what the ADC would allow.
Measured with ``frame_rate_hz(dataclasses.replace(spec, readout_pixel_rate_hz=25e6), window)``.
"""

from __future__ import annotations

from .spec import SensorSpec
from .window import Window

__all__ = ["frame_time_s", "frame_rate_hz", "PATENT_QUARTER_FPS", "quarter_window"]

#: the patent's figure for a quarter-frame window, readout only ("up to 480 fps, not including
#: the time required for illumination and image processing"); the defaults are calibrated to it
PATENT_QUARTER_FPS = 480.0


def readout_time_s(spec: SensorSpec, window: Window) -> float:
    """Time to shift out one frame through ``window`` (s)."""
    rows_read, cols_read = window.shape
    rows_skip = spec.height_px - rows_read
    cols_skip = spec.width_px - cols_read
    per_row = spec.readout_row_overhead_s + cols_read / spec.readout_pixel_rate_hz + cols_skip * spec.readout_skip_col_s
    return rows_read * per_row + rows_skip * spec.readout_skip_row_s


def frame_time_s(spec: SensorSpec, window: Window) -> float:
    """Frame period with integration overlapped: max(readout, integration) (s)."""
    return max(readout_time_s(spec, window), spec.integration_s)


def frame_rate_hz(spec: SensorSpec, window: Window) -> float:
    """Frame rate through ``window``: 1 / :func:`frame_time_s` (Hz)."""
    return 1.0 / frame_time_s(spec, window)


def quarter_window(spec: SensorSpec) -> Window:
    """Half the rows and half the columns, centred (the patent's quarter frame)."""
    h, w = spec.height_px // 2, spec.width_px // 2
    r0, c0 = (spec.height_px - h) // 2, (spec.width_px - w) // 2
    return Window(r0, r0 + h - 1, c0, c0 + w - 1)
