"""Readout timing model: calibrated to the patent's quarter-frame figure."""

from gridvision import readout
from gridvision.rig import Window, preset


def test_quarter_window_reads_at_the_patents_rate():
    s = preset("patent-dual").sensors[0]
    q = readout.quarter_window(s)
    assert q.shape == (82, 96)
    fps = readout.frame_rate_hz(s, q)
    assert abs(fps - readout.PATENT_QUARTER_FPS) / readout.PATENT_QUARTER_FPS < 0.02


def test_smaller_windows_read_faster_and_integration_bounds_the_rate():
    import dataclasses

    s = preset("patent-dual").sensors[0]
    full = readout.frame_rate_hz(s, Window.full(192, 165))
    q = readout.frame_rate_hz(s, readout.quarter_window(s))
    tiny = readout.frame_rate_hz(s, Window(80, 89, 90, 99))
    assert full < q < tiny
    slow = dataclasses.replace(s, integration_s=0.01)
    assert abs(readout.frame_rate_hz(slow, Window(80, 89, 90, 99)) - 100.0) < 1e-9
