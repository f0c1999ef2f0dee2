"""Fixtures of the live tests: one rendered recording (the demo motion, patent-dual, 70 frames
at 30 fps, full frames) and one live run over it, shared by the tests."""

import pytest


@pytest.fixture(scope="session")
def rig():
    from gridvision.rig import load_rig

    return load_rig("patent-dual")


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory, rig):
    from gridvision.dataset import render_dataset
    from gridvision.trajectory import load_trajectory

    out = tmp_path_factory.mktemp("live") / "demo"
    render_dataset(rig, load_trajectory("demo"), out)
    return out


@pytest.fixture(scope="session")
def replay_run(rig, demo_dir):
    """A live run over the recording at its own rate (30 fps), started from the rest pose:
    (estimates, stats, wall seconds)."""
    import time

    from gridvision import live

    live.engine.warmup(rig)
    stats = live.LiveStats()
    t0 = time.monotonic()
    out = list(live.track(rig, {"Q1": f"replay:{demo_dir}", "Q2": f"replay:{demo_dir}"}, init="1,0,0,0",
                          stats=stats))
    return out, stats, time.monotonic() - t0
