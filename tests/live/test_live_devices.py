"""``opencv:`` on a video file, and ``genicam:`` (skipped, with the reason, where no GenTL
producer is installed)."""

import glob
import os
import time

import cv2
import numpy as np
import pytest

from gridvision import live


@pytest.fixture(scope="module")
def video(demo_dir, tmp_path_factory):
    """Q1's first 24 frames as a lossless FFV1 video at 60 fps (OpenCV's writer drops the last of
    the 165 rows: the video holds rows 0-163)."""
    path = tmp_path_factory.mktemp("video") / "Q1.mkv"
    frames = [cv2.imread(str(demo_dir / "Q1" / f"{k:06d}.png"), cv2.IMREAD_GRAYSCALE) for k in range(24)]
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 60.0, (192, 165), True)
    assert w.isOpened()
    for f in frames:
        w.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    w.release()
    return path, frames


def test_opencv_source_on_a_video_file(rig, video):
    path, frames = video
    src = live.parse_source(f"opencv:{path}#0-163:0-191", rig, "Q1")
    t0 = time.monotonic() + 0.05
    src.open(t0)
    caps = []
    while (c := src.read()) is not None:
        caps.append(c)
    src.close()
    assert len(caps) == 24 and src.period_s == pytest.approx(1 / 60)
    # the frames as written (FFV1 is lossless), paced at the file's rate, stamped on the monotonic clock
    for c, f in zip(caps, frames):
        assert np.array_equal(c.image, f[:164])
    np.testing.assert_allclose([c.t_capture_s - t0 for c in caps], np.arange(24) / 60, atol=1e-9)
    assert time.monotonic() >= t0 + 23 / 60


def test_opencv_tracks_as_replay_of_the_same_video(rig, video, monkeypatch):
    from gridvision.live import sources

    monkeypatch.setattr(sources, "SKIP_AFTER_S", 1e9)  # frame for frame (opencv: does not skip)
    path, _ = video
    # a queue long enough that a loaded machine drops nothing: the same frames reach both trackers
    a = list(live.track(rig, {"Q1": f"opencv:{path}#0-163:0-191"}, init="1,0,0,0", queue_frames=100))
    b = list(live.track(rig, {"Q1": f"replay:{path}#0-163:0-191"}, init="1,0,0,0", queue_frames=100))
    assert len(a) == len(b) == 24
    assert [x.estimate.status for x in a] == [y.estimate.status for y in b]
    assert all(x.estimate.status != "bad-image" for x in a)
    for x, y in zip(a, b):
        if x.estimate.R_stator_from_rotor is not None:
            np.testing.assert_allclose(x.estimate.R_stator_from_rotor, y.estimate.R_stator_from_rotor, atol=1e-9)


def test_opencv_frame_of_another_size_names_the_window_to_give(rig, video):
    path, _ = video
    src = live.parse_source(f"opencv:{path}", rig, "Q1")
    src.open(time.monotonic())
    c = src.read()
    src.close()
    assert c.image is None
    assert "expected 192 x 165 pixels (w x h), got 192 x 164" in c.problem and "#n-m:j-k" in c.problem


def _producers() -> list:
    dirs = [
        d
        for var in ("GENICAM_GENTL64_PATH", "GENICAM_GENTL32_PATH")
        for d in os.environ.get(var, "").split(os.pathsep)
        if d
    ]
    return sorted(p for d in dirs for p in glob.glob(os.path.join(d, "*.cti")))


def test_genicam_camera(rig):
    try:
        import harvesters.core  # noqa: F401
    except ImportError:
        pytest.skip("genicam: needs the optional harvesters package (pip install 'gridvision[live-genicam]')")
    cti = _producers()
    if not cti:
        pytest.skip(
            "genicam: no GenTL producer (.cti) is installed here (none in GENICAM_GENTL64_PATH); a camera "
            "vendor's SDK or a simulated producer provides one"
        )
    stats = live.LiveStats()
    out = list(live.track(rig, {"Q1": f"genicam:{cti[0]}"}, stats=stats, duration_s=1.0))
    assert out, "the camera delivered no frame in 1 s"
    t = [le.t_capture_s for le in out]
    assert t == sorted(t)
