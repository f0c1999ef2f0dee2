"""The motor's closed loop through the live pipeline (``motor simulate --encoder live``): the
camera the loop feeds, every exposed frame accounted for, the controller given only what has
arrived, drops under a slowed tracker, and the command line."""

import json
import threading
import time

import numpy as np
import pytest

from gridvision.motor import load_motor
from gridvision.motor import sim as ms
from gridvision.rig import load_rig


@pytest.fixture(scope="module")
def rig():
    return load_rig("patent-dual")


def _run(rig, fps=120.0, duration_s=0.25, **cfg):
    motor = load_motor("dodeca-cube")
    c = ms.SimConfig(feedback="encoder", encoder="live", allocation="ideal", frame_rate_hz=fps, **cfg)
    return ms.simulate(
        ms.RotorPlant.from_motor(motor), ms.ideal_actuator, ms.load_reference("slew"), rig, c, duration_s=duration_s
    )


def test_the_camera_gives_every_sensor_the_same_frames_and_skips_when_behind(rig):
    from gridvision.motor.liveloop import PlantCamera, PlantSource
    from gridvision.rig.readout import quarter_window

    cam = PlantCamera(rig, quarter_window(rig.cameras[0].spec), 100.0)
    q1, q2 = PlantSource(cam, "Q1"), PlantSource(cam, "Q2")
    t0 = time.monotonic()
    q1.open(t0)
    q2.open(t0)
    assert cam.started.is_set() and cam.t0_s == t0
    got = {}
    th = threading.Thread(target=lambda: got.setdefault("first", q1.read()))
    th.start()
    time.sleep(0.05)
    assert "first" not in got  # nothing exposed yet: the source waits for the loop
    cam.expose(0, np.eye(3)[None])
    th.join(5)
    a, b = got["first"], q2.read()
    assert a.index == b.index == 0 and a.t_capture_s == b.t_capture_s == t0
    assert a.image.shape == b.image.shape == cam.window.shape and not np.array_equal(a.image, b.image)
    # far behind real time (frames 1..9 exposed at once, 80 ms of frames): both take the newest
    for k in range(1, 10):
        cam.expose(k, np.eye(3)[None])
    a, b = q1.read(), q2.read()
    assert a.index == b.index == 9 and q1.skipped == q2.skipped == 8
    assert a.t_capture_s == pytest.approx(t0 + 9 * 0.01)
    # one frame behind is not behind: it is taken in turn
    cam.expose(10, np.eye(3)[None])
    cam.expose(11, np.eye(3)[None])
    assert q1.read().index == 10 and q1.read().index == 11
    assert q2.read().index == 10 and q2.read().index == 11
    cam.end()
    assert q1.read() is None and q2.read() is None
    cam.close()


def test_every_exposed_frame_is_accounted_for_and_the_controller_waits_for_its_arrival(rig):
    r = _run(rig)
    assert r.seconds >= 0.25  # simulated time kept to the wall clock: the loop ran in real time
    n_exposed = int(np.floor((0.25 - 1.0 / 120.0) * 120.0 + 1e-9)) + 1  # latency_frames = 1 nominal
    assert sorted(int(round(t * 120.0)) for t in r.frame_t_s) == list(range(n_exposed))
    live = r.live
    tracked = r.frame_status != "dropped"
    assert live["frames_tracked"] == tracked.sum() and (~tracked).sum() == n_exposed - tracked.sum()
    assert r.summary()["frame_counts"]["dropped"] == (~tracked).sum()
    # a tracked frame arrives after its exposure's centre: the measured latency, on one clock
    lat = (r.frame_avail_s - r.frame_t_s)[tracked]
    assert np.all(lat > 0) and live["latency_p50_ms"] == pytest.approx(1e3 * np.median(lat), rel=1e-6)
    assert np.all(np.isnan(r.frame_avail_s[~tracked]))
    # the controller's pose is never younger than the newest frame that had arrived by the tick
    ok_t, ok_avail = r.frame_t_s[r.frame_status == "ok"], r.frame_avail_s[r.frame_status == "ok"]
    for t, age in zip(r.t_s[::10], r.age_s[::10]):
        arrived = ok_t[ok_avail <= t]
        if len(arrived):
            assert age >= t - arrived.max() - 1e-9
    # the frames that came back ok are right (the tracker on the rendered rotor)
    ok = r.frame_status == "ok"
    assert ok.sum() >= 0.5 * n_exposed and np.nanmax(r.frame_err_deg[ok]) < 0.05


def test_a_slowed_tracker_drops_frames_and_the_controller_predicts_over_them(rig, monkeypatch):
    from gridvision.encoder import tracking

    step = tracking.Tracker.step

    def slow(self, *a, **k):
        time.sleep(0.03)  # 30 ms a frame set at 120 fps: the queue must drop
        return step(self, *a, **k)

    monkeypatch.setattr(tracking.Tracker, "step", slow)
    r = _run(rig, duration_s=0.4)
    dropped = r.frame_status == "dropped"
    assert r.live["dropped"] + r.live["skipped"] > 0 and dropped.sum() > 0
    assert dropped.sum() == r.live["dropped"] + r.live["skipped"]
    assert all("never tracked" in why for why in r.frame_reason[dropped])
    assert r.live["latency_p50_ms"] > 25.0  # the slow step is in the latency
    assert np.any(r.feedback == "predict")  # between the frames that come through


def test_cli_motor_simulate_through_the_live_pipeline(tmp_path, capsys):
    from gridvision.cli import main

    out = tmp_path / "sim"
    args = ["motor", "simulate", "--trajectory", "slew", "--duration-s", "0.2", "--feedback", "encoder"]
    args += ["--encoder", "live", "--allocation", "ideal", "--frame-rate-hz", "120", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert "through the live pipeline, latency p50" in line and "dropped by the queue" in line
    run = json.loads((out / "summary.json").read_text())["runs"]["encoder"]
    assert run["encoder"] == "live" and run["live"]["frames_tracked"] > 0
    assert set(run["live"]) >= {"latency_p99_ms", "dropped", "skipped", "late_ticks", "late_max_ms"}
