"""Fixtures of the live tests: one rendered recording (the demo motion, patent-dual, 70 frames
at 30 fps, full frames) and one live run over it, shared by the tests."""

import pytest


@pytest.fixture(scope="session")
def rig():
    from gridvision.rig import load_rig

    return load_rig("patent-dual")


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory, rig):
    from gridvision.motion.trajectory import load_trajectory
    from gridvision.render.dataset import render_dataset

    out = tmp_path_factory.mktemp("live") / "demo"
    render_dataset(rig, load_trajectory("demo"), out)
    return out


@pytest.fixture(scope="session")
def replay_run(rig, demo_dir):
    """A live run over the recording at its own rate (30 fps), started from the rest pose:
    (estimates, stats, wall seconds).  Skipping when behind real time is turned off for it
    (it is tested on its own): on this shared machine a stall of 70 ms would skip a frame, and
    the run is compared frame for frame with recover's."""
    import time

    from gridvision import live
    from gridvision.live import sources

    live.engine.warmup(rig)
    stats = live.LiveStats()
    t0 = time.monotonic()
    keep, sources.SKIP_AFTER_S = sources.SKIP_AFTER_S, 1e9
    try:
        # a queue long enough that a loaded machine drops nothing: every frame reaches the tracker
        out = list(
            live.track(
                rig,
                {"Q1": f"replay:{demo_dir}", "Q2": f"replay:{demo_dir}"},
                init="1,0,0,0",
                stats=stats,
                queue_frames=1000,
            )
        )
    finally:
        sources.SKIP_AFTER_S = keep
    return out, stats, time.monotonic() - t0
