"""Readout timing model against the TC211's clocking counted row by row and pixel by pixel,
and its calibration to the patent's quarter-frame figure (a calibration, not a derivation)."""

import dataclasses

import numpy as np

from gridvision.rig import readout
from gridvision.rig.spec import Window, preset

from tolerances import CLOCK_SUM_REL, PATENT_QUARTER_FPS_REL


def clocked_readout_s(spec, window):
    """One frame shifted out of a TC211 through ``window`` (patent FIG. 8A-8B), counted clock
    by clock without gridvision.rig.readout: each of the sensor's rows is either outside the window
    (dumped with one fast parallel shift) or inside it (transferred into the serial register,
    the row overhead, then every one of the row's pixels clocked out: converted at the pixel
    rate inside the window's columns, shifted fast outside them)."""
    t = 0.0
    for row in range(spec.height_px):
        if not window.row0 <= row <= window.row1:
            t += spec.readout_skip_row_s
            continue
        t += spec.readout_row_overhead_s
        for col in range(spec.width_px):
            t += 1.0 / spec.readout_pixel_rate_hz if window.col0 <= col <= window.col1 else spec.readout_skip_col_s
    return t


def test_readout_time_is_the_tc211_clocking_counted_pixel_by_pixel():
    # random windows and random clock constants (so a row constant used for a column, or the
    # width used for the rows, cannot cancel out), integration too short to bind
    base = preset("patent-dual").sensors[0]
    rng = np.random.default_rng(0)
    for _ in range(12):
        spec = dataclasses.replace(
            base,
            readout_pixel_rate_hz=rng.uniform(1e6, 3e7),
            readout_row_overhead_s=rng.uniform(0, 1e-5),
            readout_skip_row_s=rng.uniform(0, 5e-6),
            readout_skip_col_s=rng.uniform(0, 2e-7),
            integration_s=0.0,
        )
        r0, c0 = rng.integers(0, spec.height_px), rng.integers(0, spec.width_px)
        w = Window(int(r0), int(rng.integers(r0, spec.height_px)), int(c0), int(rng.integers(c0, spec.width_px)))
        want = clocked_readout_s(spec, w)
        assert abs(readout.frame_time_s(spec, w) - want) < CLOCK_SUM_REL * want
        assert abs(readout.frame_rate_hz(spec, w) * want - 1.0) < CLOCK_SUM_REL


def test_pure_pixel_clocking_scales_with_the_pixels_read():
    # with no row overhead and free skips only the converted pixels cost time: the frame rate
    # is pixel_rate / (rows x columns), whatever the window's place on the sensor
    s = dataclasses.replace(
        preset("patent-dual").sensors[0],
        readout_row_overhead_s=0.0,
        readout_skip_row_s=0.0,
        readout_skip_col_s=0.0,
        integration_s=0.0,
        readout_pixel_rate_hz=1e6,
    )
    for w in (Window.full(192, 165), Window(0, 9, 0, 19), Window(150, 164, 100, 191), Window(3, 3, 7, 7)):
        rows, cols = w.row1 - w.row0 + 1, w.col1 - w.col0 + 1
        assert abs(readout.frame_rate_hz(s, w) - 1e6 / (rows * cols)) < CLOCK_SUM_REL * 1e6 / (rows * cols)


def test_defaults_are_calibrated_to_the_patents_quarter_frame_figure():
    # a calibration: the pixel rate was chosen so that this holds (readout.py says so); what
    # is checked independently is the window (half the rows and columns of the TC211, centred)
    # and the figures the docs derive from the same constants (482 quarter, 173 full; 893 and
    # 519 with the flash ADC's 25 MHz)
    s = preset("patent-dual").sensors[0]
    q = readout.quarter_window(s)
    assert (q.row0, q.row1, q.col0, q.col1) == (41, 122, 48, 143) and q.shape == (82, 96)
    fps = readout.frame_rate_hz(s, q)
    assert abs(fps - readout.PATENT_QUARTER_FPS) / readout.PATENT_QUARTER_FPS < PATENT_QUARTER_FPS_REL
    full = Window.full(192, 165)
    assert round(1 / clocked_readout_s(s, q)) == round(fps) == 482
    assert round(1 / clocked_readout_s(s, full)) == round(readout.frame_rate_hz(s, full)) == 173
    adc = dataclasses.replace(s, readout_pixel_rate_hz=25e6)
    assert round(readout.frame_rate_hz(adc, q)) == round(1 / clocked_readout_s(adc, q)) == 893
    assert round(readout.frame_rate_hz(adc, full)) == round(1 / clocked_readout_s(adc, full)) == 519


def test_smaller_windows_read_faster_and_integration_bounds_the_rate():
    s = preset("patent-dual").sensors[0]
    full = readout.frame_rate_hz(s, Window.full(192, 165))
    q = readout.frame_rate_hz(s, readout.quarter_window(s))
    tiny = readout.frame_rate_hz(s, Window(80, 89, 90, 99))
    assert full < q < tiny
    slow = dataclasses.replace(s, integration_s=0.01)
    assert abs(readout.frame_rate_hz(slow, Window(80, 89, 90, 99)) - 100.0) < 1e-9
