"""The pipeline's accounting: drops under a slowed tracker, pairing by capture time, capture-time
faults, sources of one's own (the Source protocol), retry at a source's end, the moving window."""

import time

import cv2
import numpy as np
import pytest

from gridvision import live
from gridvision.encoder.tracking import PoseEstimate
from gridvision.live.sources import Captured


class _Slow:
    """A tracker made slow: every step sleeps ``delay_s`` (and answers at once otherwise: the
    real one, fed a recording replayed 6.7x faster than it was taken, would re-acquire)."""

    delay_s = 0.03

    class config:
        solver = "lsq"

    def step(self, frames, t_s=0.0):
        time.sleep(self.delay_s)
        return PoseEstimate("lost", "slowed")

    def predict(self, t_s):
        return None


def test_drops_under_a_slowed_tracker(rig, demo_dir):
    stats = live.LiveStats()
    # 70 frames at 200 fps (5 ms apart) into a tracker that needs > 30 ms each
    out = list(
        live.track(
            rig,
            {"Q1": f"replay:{demo_dir}@200", "Q2": f"replay:{demo_dir}@200"},
            tracker=_Slow(),
            stats=stats,
            queue_frames=2,
        )
    )
    frames = [le.frame for le in out]
    assert stats.dropped > 30
    # every frame set was either tracked or dropped; none lost otherwise, none tracked twice
    # (or skipped by both sources, had the machine stalled them by > 50 ms)
    assert len(out) + stats.dropped + stats.skipped.get("Q1", 0) == 70 and stats.unpaired == 0
    assert frames == sorted(set(frames))
    # the oldest are dropped: the newest frame always reaches the tracker
    assert frames[-1] == 69
    # each estimate carries the drops so far, and they add up to the summary's
    assert [le.dropped for le in out] == sorted(le.dropped for le in out)
    assert out[-1].dropped == stats.dropped
    # a frame set waits at most for the queue ahead of it and the step in progress (+ slack)
    lat = np.array([le.latency_s for le in out])
    assert np.median(lat) < 4 * _Slow.delay_s + 0.05


class _Listed:
    """A source of one's own (the Source protocol): frames and capture times from lists."""

    def __init__(self, images, times, window, period_s):
        self.images, self.times, self.window, self.period_s = images, times, window, period_s
        self.k = 0
        self.opened = self.closed = 0

    def open(self, t0_s):
        self.t0, self.k = t0_s, 0
        self.opened += 1

    def read(self):
        if self.k >= len(self.times):
            return None
        k = self.k
        self.k += 1
        t = self.t0 + self.times[k]
        while time.monotonic() < t:
            time.sleep(0.001)
        return Captured(self.images[k], t, self.window, k)

    def close(self):
        self.closed += 1


@pytest.fixture(scope="module")
def frames(demo_dir, rig):
    from gridvision.rig.window import Window

    imgs = {
        n: [cv2.imread(str(demo_dir / n / f"{k:06d}.png"), cv2.IMREAD_UNCHANGED) for k in range(12)]
        for n in ("Q1", "Q2")
    }
    return imgs, Window.full(192, 165)


def test_pairing_by_capture_time_and_clock_faults(rig, frames):
    imgs, full = frames
    p = 0.01
    t1 = [k * p for k in range(12)]
    # Q2: jitter within half a period (pairs), frame 4 missing (Q1's 4 is unpaired), frame 8
    # 0.7 periods late (unpairable: Q1's 8 and Q2's 8 both unpaired), then a time that goes back
    t2 = [k * p + (0.3 * p if k % 2 else -0.2 * p) for k in range(12)]
    t2[8] = 8 * p + 0.7 * p
    del t2[4]
    i2 = [im for k, im in enumerate(imgs["Q2"]) if k != 4]
    t2[-1] = t2[-2] - 0.001  # Q2's last frame goes back in time
    s1 = _Listed(imgs["Q1"], t1, full, p)
    s2 = _Listed(i2, t2, full, p)
    stats = live.LiveStats()
    out = list(live.track(rig, {"Q1": s1, "Q2": s2}, init="1,0,0,0", stats=stats, queue_frames=100))
    paired = [le.frame for le in out]
    assert 4 not in paired and 8 not in paired
    # the partner of each set is within half a period
    assert all(abs(le.captures["Q1"] - le.captures["Q2"]) <= p / 2 + 1e-12 for le in out)
    assert stats.unpaired == 3 + 1  # Q1's 4, Q1's 8, Q2's 8; Q2's last (back in time) finds no partner
    assert stats.clock_faults >= 2  # the jump over the missing frame... and the step back
    faults = " ".join(le.clock for le in out)
    assert "Q2: capture time jumped" in faults
    assert s1.opened == s2.opened == 1 and s1.closed == s2.closed == 1
    assert out[0].estimate.status == "ok"


def test_capture_time_going_back_is_reported_in_its_frame(rig, frames):
    imgs, full = frames
    p = 0.01
    t = [0.0, p, 2 * p, 1.5 * p, 4 * p, 5 * p]
    s = _Listed(imgs["Q1"][:6], t, full, p)
    out = list(live.track(rig, {"Q1": s}, init="1,0,0,0"))
    assert [le.clock for le in out][3].startswith("Q1: capture time went back 5.000 ms")
    assert "jumped 25.000 ms" in out[4].clock
    assert [le.clock for le in out][:3] == ["", "", ""] and out[5].clock == ""


def test_retry_reopens_a_source_that_ended(rig, frames):
    import threading

    imgs, full = frames
    s = _Listed(imgs["Q1"][:3], [0.0, 0.01, 0.02], full, 0.01)
    stop = threading.Event()
    stats = live.LiveStats()
    got = []
    for le in live.track(rig, {"Q1": s}, init="1,0,0,0", on_source_end="retry", stop=stop, stats=stats):
        got.append(le)
        if len(got) >= 7:
            stop.set()
    assert s.opened >= 3 and stats.restarts >= 2 and len(got) >= 7
    assert s.closed >= s.opened  # closed at every reopen and at the end


def test_moving_window_follows_the_prediction(rig, frames):
    from gridvision.encoder.tracking import choose_window

    imgs, full = frames
    told = []
    s = _Listed(imgs["Q1"][:5], [k * 0.01 for k in range(5)], full, 0.01)
    out = list(live.track(rig, {"Q1": s}, init="1,0,0,0", on_window=lambda n, w: told.append((n, w))))
    assert [n for n, _ in told] == ["Q1"] * len(out)
    cam = rig.camera("Q1")
    # the window told after the last frame is the quarter window around the last pose's prediction
    R = out[-1].estimate.R_stator_from_rotor
    w = told[-1][1]
    assert w.shape == (82, 96)
    assert (
        w == choose_window(rig, cam, R, "quarter", full)
        or abs(w.row0 - choose_window(rig, cam, R, "quarter", full).row0) <= 1
    )


def test_bad_specs_are_one_line_errors(rig, tmp_path):
    with pytest.raises(ValueError, match="source 'foo:1': expected KIND:ARGS with KIND one of replay:, sim:"):
        live.parse_source("foo:1", rig, "Q1")
    with pytest.raises(FileNotFoundError, match="replay:/nonexistent-gv: /nonexistent-gv does not exist"):
        live.parse_source("replay:/nonexistent-gv", rig, "Q1")
    with pytest.raises(ValueError, match="frame rate '-3' after '@'"):
        live.parse_source(f"replay:{tmp_path}@-3", rig, "Q1")
    with pytest.raises(ValueError, match="the rig patent-dual has no sensor 'Q3'"):
        live.open_sources(rig, {"Q3": "sim:demo"})
    with pytest.raises(ValueError, match="sim:nonexistent.toml: nonexistent.toml: TOML file not found"):
        live.parse_source("sim:nonexistent.toml", rig, "Q1")
    src = live.parse_source("opencv:7", rig, "Q1")
    with pytest.raises(OSError, match="opencv:7: no such video file or camera"):
        src.open(time.monotonic())


def test_sim_renders_each_frame_once_for_both_sensors(rig):
    from gridvision.motion.trajectory import load_trajectory, resample
    from gridvision.render import RigRenderer
    from gridvision.rig.readout import frame_rate_hz, quarter_window

    stats = live.LiveStats()
    shared: dict = {}
    s1 = live.parse_source("sim:spin@240", rig, "Q1", shared)
    s2 = live.parse_source("sim:spin@240", rig, "Q2", shared)
    assert s1.shared is s2.shared and s1.window == quarter_window(rig.camera("Q1").spec)
    assert live.parse_source("sim:spin", rig, "Q1").period_s == pytest.approx(
        1 / frame_rate_hz(rig.camera("Q1").spec, s1.window)
    )
    got = []
    for le in live.track(rig, {"Q1": s1, "Q2": s2}, init="1,0,0,0", stats=stats, duration_s=0.5):
        got.append(le)
    assert len(got) > 10
    assert all(le.captures["Q1"] == le.captures["Q2"] for le in got)
    # the frames are the renderer's at the trajectory resampled to 240 fps, through the quarter window
    traj = resample(load_trajectory("spin"), 240)
    s = live.parse_source("sim:spin@240", rig, "Q2", {})
    k = 40
    s.open(time.monotonic() - traj.t_s[k])  # frame k is being exposed now: the earlier are skipped
    cap = s.read()
    s.close()
    assert cap.index >= k and s.skipped == cap.index  # (opening renders frame 0: a few more are due)
    r = RigRenderer(rig, windows={n: quarter_window(rig.camera(n).spec) for n in ("Q1", "Q2")})
    j = cap.index
    ref = r.render(traj.exposure_poses(j, rig.blur.exposure_s, rig.blur.motion_samples), frame_index=j)
    r.close()
    assert np.array_equal(cap.image, ref["Q2"])
    assert cap.t_capture_s <= time.monotonic()
    ok = [le for le in got if le.estimate.status == "ok"]
    assert ok
    for le in ok:
        np.testing.assert_allclose(le.estimate.R_stator_from_rotor, traj.R_stator_from_rotor[le.frame], atol=2e-3)


def test_the_docs_worked_example_is_a_source(tmp_path):
    """docs/live.md's camera of one's own satisfies the Source protocol and refuses a camera
    that is not there with an OSError naming it."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "live.md").read_text()
    block = next(b for b in text.split("```python")[1:] if "class MyCamera" in b).split("```")[0]
    ns: dict = {}
    exec(compile(block.split("rig = load_rig")[0], "docs/live.md", "exec"), ns)
    cam = ns["MyCamera"](str(tmp_path / "no-such-camera.avi"))
    assert isinstance(cam, live.Source)
    with pytest.raises(OSError, match="not found"):
        cam.open(time.monotonic())
    cam.close()


def test_a_capture_threads_error_ends_the_run_and_is_raised(rig, frames, tmp_path):
    imgs, full = frames

    class Broken(_Listed):
        def read(self):
            if self.k == 3:
                raise RuntimeError("the SDK crashed")
            return super().read()

    s = Broken(imgs["Q1"], [k * 0.01 for k in range(12)], full, 0.01)
    got = []
    with pytest.raises(RuntimeError, match="the SDK crashed"):
        for le in live.track(rig, {"Q1": s}, init="1,0,0,0"):
            got.append(le)
    assert len(got) <= 3 and s.closed == 1
    # the output file of a failed run stays FILE.partial: FILE is only ever a complete run's
    fs = live.FileStream(tmp_path / "p.csv", rig, 0.0)
    for le in got:
        fs.send(live.record_of(le))
    fs.abort()
    assert not (tmp_path / "p.csv").exists() and (tmp_path / "p.csv.partial").exists()
    assert "(the run failed)" in fs.summary()
