"""Replay at a real rate, and the live pipeline's estimates equal to recover's on the same frames."""

import csv

import numpy as np
import pytest

from gridvision import io as gio

#: the tests of the one real-rate run (tests/live/conftest.py: replay_run) on one worker, which
#: makes the run once (./run test: --dist loadgroup)
ONE_RUN = pytest.mark.xdist_group("live-replay-run")


@ONE_RUN
def test_replay_delivers_every_frame_at_the_recordings_rate(replay_run, demo_dir):
    out, stats, wall = replay_run
    f_idx, t_truth, _ = gio.read_truth(demo_dir / "truth.csv")
    assert [le.frame for le in out] == list(range(70))
    assert stats.dropped == 0 and stats.unpaired == 0 and stats.clock_faults == 0
    t_cap = np.array([le.t_capture_s for le in out])
    # the capture times keep the recording's spacing (truth.csv's t_s, 1/30 s) on the monotonic clock
    np.testing.assert_allclose(t_cap - t_cap[0], t_truth - t_truth[0], atol=1e-9)
    # ... and the run took real time: 69 periods, not the tracker's speed
    assert wall >= (t_truth[-1] - t_truth[0]) - 0.01
    # nothing is sent before its frame was captured; both sensors' times are the frame set's
    assert all(le.t_sent_s >= le.t_capture_s for le in out)
    assert all(le.captures["Q1"] == le.captures["Q2"] == le.t_capture_s for le in out)


class _Instant:
    """A tracker that answers at once (the pacing of the sources alone is under test: replayed
    4x faster than recorded, the real tracker would see 4x the motion and re-acquire)."""

    class config:
        solver = "lsq"

    def step(self, frames, t_s):
        from gridvision.encoder.tracking import PoseEstimate

        return PoseEstimate("lost", f"{sorted(frames)} at {t_s}")

    def predict(self, t_s):
        return None


def test_replay_at_a_given_rate(rig, demo_dir):
    from gridvision import live

    stats = live.LiveStats()
    out = list(
        live.track(
            rig,
            {"Q1": f"replay:{demo_dir}@120", "Q2": f"replay:{demo_dir / 'Q2'}@120"},
            tracker=_Instant(),
            stats=stats,
        )
    )
    t = np.array([le.t_capture_s for le in out])
    # every frame reached the tracker, or both sensors skipped it (a stall of > 50 ms on a busy machine)
    skipped = stats.skipped.get("Q1", 0)
    assert stats.skipped.get("Q2", 0) == skipped and skipped <= 5
    assert len(out) + skipped == 70 and stats.dropped == 0 and stats.unpaired == 0
    steps = np.diff(t) * 120
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)  # on the 1/120 s grid
    assert np.sum(np.round(steps) - 1) == skipped
    # both sensors' frames reached the tracker, at the frame set's capture time
    assert out[5].estimate.reason == f"['Q1', 'Q2'] at {t[5]}"
    assert stats.t_end_s - stats.t_start_s >= 69 / 120 - 0.005


@ONE_RUN
def test_live_equals_recover(replay_run, rig, demo_dir, tmp_path):
    from gridvision.encoder.batch import recover_folder

    out, _, _ = replay_run
    _, ref = recover_folder(demo_dir, rig, tmp_path / "poses.csv", init="1,0,0,0")
    assert len(ref) == len(out) == 70
    assert [e.status for e in ref] == [le.estimate.status for le in out]
    assert [e.reason for e in ref] == [le.estimate.reason for le in out]
    for e, le in zip(ref, out):
        if e.R_stator_from_rotor is None:
            assert le.estimate.R_stator_from_rotor is None
            continue
        # the tracker gets the same time differences up to the rounding of t0 + t (1e-16 s)
        np.testing.assert_allclose(le.estimate.R_stator_from_rotor, e.R_stator_from_rotor, atol=1e-9)
        assert le.estimate.protection_deg == pytest.approx(e.protection_deg, abs=1e-9)


@ONE_RUN
def test_file_stream_rows_equal_recovers_csv(replay_run, rig, demo_dir, tmp_path):
    """The --out file written from the live estimates holds recover's CSV row for row (but t_s,
    which is the capture time since the run's start)."""
    from gridvision import live
    from gridvision.encoder.batch import recover_folder

    out, stats, _ = replay_run
    recover_folder(demo_dir, rig, tmp_path / "ref.csv", init="1,0,0,0")
    fs = live.FileStream(tmp_path / "live.csv", rig, stats.t_start_s)
    for le in out:
        fs.send(live.record_of(le))
    fs.close()
    assert not (tmp_path / "live.csv.partial").exists()
    ref = list(csv.DictReader(open(tmp_path / "ref.csv")))
    got = list(csv.DictReader(open(tmp_path / "live.csv")))
    assert len(got) == len(ref)
    # the angle columns are computed by numpy's vectorised trigonometry over a batch (recover:
    # its part of the recording; the file: 32 rows), which can round the last of their 9 printed
    # decimals differently: they agree to 2e-9 deg, every other column (the quaternion included)
    # exactly
    angles = ("A_deg", "Phi_deg", "Theta_deg", "spin_deg", "phi_x_deg", "phi_y_deg", "phi_z_deg", "alpha_deg")
    angles += ("gamma_deg",)
    for r, g in zip(ref, got):
        assert {k: v for k, v in r.items() if k not in ("t_s", *angles)} == {
            k: g[k] for k in r if k not in ("t_s", *angles)
        }
        for k in angles:
            assert (r[k] == g[k] == "") or abs(float(r[k]) - float(g[k])) <= 2e-9, (k, r[k], g[k])
        assert float(g["latency_ms"]) == pytest.approx((float(g["t_sent_s"]) - float(g["t_capture_s"])) * 1e3, abs=1e-3)


def test_replay_behind_real_time_skips_to_the_frame_due(rig, demo_dir):
    import time

    from gridvision import live

    src = live.parse_source(f"replay:{demo_dir}", rig, "Q1")
    src.open(time.monotonic() - 1.0)  # a second behind: frame 30 of the 30 fps recording is due
    cap = src.read()
    nxt = src.read()
    src.close()
    assert 30 <= cap.index <= 33 and src.skipped == cap.index
    assert nxt.index == cap.index + 1  # then frame by frame again (each due in turn)


def test_the_sensors_of_one_recording_skip_the_same_frames(rig, demo_dir):
    import time

    from gridvision import live

    shared: dict = {}
    q1 = live.parse_source(f"replay:{demo_dir}", rig, "Q1", shared)
    q2 = live.parse_source(f"replay:{demo_dir / 'Q2'}", rig, "Q2", shared)
    assert q1.group is q2.group
    t0 = time.monotonic() - 1.0
    q1.open(t0)
    q2.open(t0)
    a = q1.read()
    time.sleep(0.2)  # Q2 comes later still: it follows Q1, it does not skip further
    b = q2.read()
    q1.close()
    q2.close()
    assert a.index >= 30 and b.index == a.index and b.t_capture_s == a.t_capture_s
    assert q1.skipped == q2.skipped == a.index


def test_a_preloaded_recording_delivers_what_one_decoded_frame_by_frame_does(rig, demo_dir):
    """A recording that fits in memory is decoded when the source is made (no decoding during
    the run); one that does not (``preload_bytes=0``) is decoded frame by frame: the same
    frames, problems and capture schedule either way."""
    import time

    from gridvision.live.sources import ReplaySource

    held = ReplaySource(rig, "Q1", demo_dir, fps=1000.0)
    lazy = ReplaySource(rig, "Q1", demo_dir, fps=1000.0, preload_bytes=0)
    assert held.preloaded and not lazy.preloaded
    assert not ReplaySource(rig, "Q1", demo_dir, preload_bytes=len(held) * 192 * 165 * 2 - 1).preloaded
    t0 = time.monotonic() + 0.05
    got = []
    for src in (held, lazy):
        src.open(t0)
        caps = [src.read() for _ in range(5)]
        src.close()
        got.append(caps)
    for a, b in zip(*got):
        assert a.index == b.index and a.t_capture_s == b.t_capture_s and a.problem == b.problem == ""
        np.testing.assert_array_equal(a.image, b.image)
        np.testing.assert_array_equal(a.image, gio.read_frame(demo_dir / "Q1" / f"{a.index:06d}.png"))


def test_the_refinement_runs_live_as_it_runs_in_recover(rig, demo_dir, tmp_path):
    """``--refine photometric`` through the live pipeline (30 fps replay, from the rest pose):
    every frame reaches the tracker and is refined as ``recover`` refines it."""
    from gridvision import live
    from gridvision.encoder.batch import recover_folder
    from gridvision.encoder.tracking import RecoverConfig
    from gridvision.live import sources

    cfg = RecoverConfig(refine="photometric")
    keep, sources.SKIP_AFTER_S = sources.SKIP_AFTER_S, 1e9  # a loaded machine must not skip frames
    try:
        stats = live.LiveStats()
        out = list(
            live.track(
                rig,
                {"Q1": f"replay:{demo_dir}", "Q2": f"replay:{demo_dir}"},
                init="1,0,0,0",
                start_at_rest=True,
                config=cfg,
                stats=stats,
                queue_frames=1000,
            )
        )
    finally:
        sources.SKIP_AFTER_S = keep
    _, ref = recover_folder(demo_dir, rig, tmp_path / "poses.csv", init="1,0,0,0", start_at_rest=True, config=cfg)
    assert len(out) == len(ref) == 70 and stats.dropped == 0
    assert [le.estimate.refine for le in out] == [e.refine for e in ref] == ["photometric"] * 70
    for e, le in zip(ref, out):
        np.testing.assert_allclose(le.estimate.R_stator_from_rotor, e.R_stator_from_rotor, atol=1e-9)
        assert le.estimate.protection_deg == pytest.approx(e.protection_deg, abs=1e-9)
