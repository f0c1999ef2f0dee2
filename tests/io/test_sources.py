"""Frame sources (gridvision.io.sources) read in any order give the frame asked for (issue 21:
a reader that re-read the frame just read, going backwards, passed every test)."""

import dataclasses

import numpy as np
import pytest

from gridvision.io.sources import FrameReader, open_frames
from gridvision.rig import preset

N = 12


def _rig():
    rig = preset("patent-single")
    return dataclasses.replace(rig, sensors=tuple(dataclasses.replace(s, height_px=164) for s in rig.sensors))


def _frames():
    # every frame different everywhere: frame k is k*16 + noise, so any mix-up shows
    rng = np.random.default_rng(21)
    return [(rng.integers(0, 8, (164, 192)) + 16 * k).astype(np.uint8) for k in range(N)]


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    import cv2

    d = tmp_path_factory.mktemp("vid")
    frames = _frames()
    vw = cv2.VideoWriter(
        str(d / "Q1.mkv"), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (192, 164), isColor=False
    )
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()
    return d, frames


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    import tifffile

    d = tmp_path_factory.mktemp("stack")
    frames = _frames()
    tifffile.imwrite(d / "Q1.tif", np.stack(frames))
    return d / "Q1.tif", frames


ORDERS = {
    "backwards": list(range(N - 1, -1, -1)),
    "each-twice": [k for k in range(N) for _ in (0, 1)],
    "backwards-each-twice": [k for k in range(N - 1, -1, -1) for _ in (0, 1)],
    "zigzag": [0, 1, 0, 2, 1, 3, 2, 5, 4, 11, 10, 9, 0],
}


@pytest.mark.parametrize("order", ORDERS, ids=list(ORDERS))
def test_a_video_gives_the_frame_asked_for_in_any_order(video, order):
    d, frames = video
    fs = open_frames(d, _rig())
    assert fs.sources["Q1"].kind == "video" and fs.sources["Q1"].count == N
    with FrameReader(fs, _rig()) as r:
        for k in ORDERS[order]:
            img = r.image("Q1", k)
            assert np.array_equal(img, frames[k]), (order, k, int(img[0, 0]) // 16)


@pytest.mark.parametrize("order", ORDERS, ids=list(ORDERS))
def test_a_tiff_stack_gives_the_frame_asked_for_in_any_order(stack, order):
    path, frames = stack
    fs = open_frames(None, _rig(), sensor_paths={"Q1": path})
    with FrameReader(fs, _rig()) as r:
        for k in ORDERS[order]:
            assert np.array_equal(r.image("Q1", k), frames[k]), (order, k)
