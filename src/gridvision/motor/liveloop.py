"""The motor's closed loop through the live encoder (``gridvision motor simulate --encoder live``).

The offline loop (:class:`gridvision.motor.sim._EncoderFeed`) renders and tracks each frame in
step with simulated time and hands the pose to the controller a fixed latency later.  Here the
loop runs in real time and the frames go through :func:`gridvision.live.track`, the pipeline
``gridvision live`` runs, so that the controller sees the latency and the drops that pipeline
really has on this machine:

* **Real time.**  Simulated time ``t`` is wall time ``t0 + t`` on :func:`time.monotonic`, where
  ``t0`` is the live run's start (its first frame's exposure centre).  Before control tick ``i``
  the loop waits until ``t0 + i dt``; a tick that starts more than a tick late (the machine
  cannot run the loop in real time) is counted in ``late_ticks``, with the largest lateness.
* **The camera** (:class:`PlantCamera`, one :class:`PlantSource` per sensor, the live
  :class:`~gridvision.live.sources.Source` protocol): when the plant's integration has passed
  frame k's exposure (its poses sampled over the exposure, motion blur included), the frame is
  rendered once for every sensor, in the first sensor's capture thread, and delivered no earlier
  than the exposure's end, ``t0 + t_k + exposure / 2``, stamped with its exposure centre
  ``t0 + t_k``.  The rendering stands for the readout.  Like a camera, it does not wait for a
  host that is behind: a sensor that comes to read frame k when a later frame's exposure is
  already complete takes the latest one (the frames in between counted in ``skipped``).
* **The pipeline**: capture threads, pairing, the drop-oldest queue (``queue_frames``), the
  tracker; its consumer, a thread of this module, stamps each estimate's arrival ``t_sent_s``.
* **The controller** receives at tick ``t`` every estimate that has arrived by ``t0 + t``: frame
  k's pose, if ``ok``, corrects the observer at ``t_k`` (:meth:`FrameEstimator.measure`), exactly
  as offline; a frame that was dropped, skipped or not ``ok`` never reaches it.

The frames log (``frames_encoder.csv``) then holds every frame exposed: its status from the
tracker, or ``dropped`` (the queue dropped it, or the camera skipped it) with the reason; its
``t_avail_s`` is the measured arrival (simulated time).  The run's summary adds the live figures
(:func:`LiveFeed.figures`): latency ``t_sent - t_capture`` p50/p99/max, drops, skips, late ticks.
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

from ..live.sources import Captured, behind_real_time, sleep_until
from .framelog import frame_log_entry

__all__ = ["PlantCamera", "PlantSource", "LiveFeed"]


class PlantCamera:
    """The rotor seen by the rig's sensors as the real-time plant moves it: frame k's exposure
    poses come from the loop (:meth:`expose`), the frame is rendered once for all sensors and
    kept until each has taken it (or skipped past it)."""

    def __init__(self, rig, window, frame_rate_hz: float):
        self.rig, self.window = rig, window
        self.period_s = 1.0 / frame_rate_hz
        self.exposure_s = rig.blur.exposure_s if rig.blur.motion_samples > 1 else 0.0
        self.names = [c.name for c in rig.cameras]
        self.cond = threading.Condition(threading.Lock())
        self.exposed: dict = {}  # k -> exposure poses, (n, 3, 3)
        self.rendered: dict = {}  # k -> {sensor: image}
        self.taken: dict = {}  # k -> sensors that took it
        self.rendering: set = set()  # frames a sensor's thread is rendering now
        self.latest = -1  # the latest frame whose exposure is complete
        self.ended = False
        self.t0_s: float | None = None
        self.started = threading.Event()
        from ..render import RigRenderer

        # made and run once now: its first frame costs far more than the next (not in the run)
        self._renderer = RigRenderer(rig, windows={n: window for n in self.names})
        self._renderer.render(np.eye(3))

    def expose(self, k: int, poses: np.ndarray) -> None:
        """Frame ``k``'s exposure is complete (from the loop's thread; never waits on a render)."""
        with self.cond:
            self.exposed[k] = np.asarray(poses, float)
            self.latest = max(self.latest, k)
            self.cond.notify_all()

    def end(self) -> None:
        """No more frames: every sensor's read returns None once it has taken what is there."""
        with self.cond:
            self.ended = True
            self.cond.notify_all()

    def take(self, k: int, sensor: str, stop: threading.Event | None) -> tuple:
        """(frame, image) for ``sensor`` whose next frame is ``k``: waits until a frame at or
        after ``k`` is exposed; takes ``k``, or the latest exposed frame when ``k`` is behind real
        time (a camera's newest frame), or one another sensor already has; (None, None) at the
        end.  The rendering runs outside the lock: the loop's :meth:`expose` never waits on it."""
        with self.cond:
            while True:
                if stop is not None and stop.is_set():
                    return None, None
                have = [j for j in (*self.rendered, *self.rendering) if j >= k]
                if have:
                    k = min(have)
                    break
                if self.latest >= k:
                    if behind_real_time((self.latest - k) * self.period_s, self.period_s):
                        k = self.latest  # behind: the newest frame, as a camera gives it
                    break
                if self.ended:
                    return None, None
                self.cond.wait(0.05)
            if k in self.rendered or k in self.rendering:
                while k not in self.rendered:  # another sensor's thread is rendering it
                    self.cond.wait(0.05)
                return k, self._give(k, sensor)
            poses = self.exposed.pop(k)
            for j in [j for j in self.exposed if j < k]:
                del self.exposed[j]
            self.rendering.add(k)
        imgs = self._renderer.render(poses, frame_index=k)
        with self.cond:
            self.rendering.discard(k)
            self.rendered[k] = imgs
            self.taken[k] = set()
            self.cond.notify_all()
            return k, self._give(k, sensor)

    def _give(self, k: int, sensor: str):
        """``sensor``'s image of rendered frame ``k`` (under the lock); a frame every sensor has
        taken, and any left far behind, are let go."""
        self.taken[k].add(sensor)
        img = self.rendered[k][sensor]
        if len(self.taken[k]) >= len(self.names):
            del self.rendered[k], self.taken[k]
        for j in [j for j in self.rendered if j < k - 64]:  # a sensor that stopped taking
            del self.rendered[j], self.taken[j]
        return img

    def close(self) -> None:
        """Release the renderer."""
        with self.cond:
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None


class PlantSource:
    """One sensor of a :class:`PlantCamera` as a live source (``open`` / ``read`` / ``close``)."""

    def __init__(self, camera: PlantCamera, sensor: str):
        self.camera, self.sensor = camera, sensor
        self.window = camera.window
        self.period_s = camera.period_s
        self.skipped = 0
        self.stop_event: threading.Event | None = None
        self._k = 0

    def open(self, t0_s: float) -> None:
        """The live run starts: frame 0's exposure is centred at ``t0_s`` (time.monotonic, s)."""
        self._k = 0
        self.camera.t0_s = float(t0_s)
        self.camera.started.set()

    def read(self):
        """The next frame (or the latest when behind), delivered at its exposure's end at the earliest."""
        k, img = self.camera.take(self._k, self.sensor, self.stop_event)
        if k is None:
            return None
        self.skipped += k - self._k
        self._k = k + 1
        t_k = self.camera.t0_s + k * self.camera.period_s
        sleep_until(t_k + 0.5 * self.camera.exposure_s, self.stop_event)
        return Captured(img, t_k, self.window, k)

    def close(self) -> None:
        """Nothing to release here (the camera's renderer is the feed's)."""


class LiveFeed:
    """The frames of a real-time closed-loop run through the live pipeline; the interface of
    :class:`gridvision.motor.sim._EncoderFeed` (``frame_poses``, ``pending``, ``frame_log``,
    ``take_frame``, ``close``) plus :meth:`pace`, called at the start of every control tick."""

    def __init__(self, rig, cfg, window, frame_rate: float, R: np.ndarray, w: np.ndarray, queue_frames: int = 2):
        from .. import live
        from ..encoder.tracking import RecoverConfig, Tracker

        self.cfg, self.frame_rate = cfg, frame_rate
        self.frame_poses: dict = {}
        self.pending: list = []
        self.frame_log: list = []
        self.R_true: dict = {}  # k -> the pose at the exposure's centre
        self.camera = PlantCamera(rig, window, frame_rate)
        self.stats = live.LiveStats()
        self.stop = threading.Event()
        self.arrived: collections.deque = collections.deque()
        self.latencies: list = []
        self.late_ticks, self.late_max_s = 0, 0.0
        self.error: BaseException | None = None
        # the loop renders every frame itself, one exposure each: no combing test
        tracker = Tracker(
            rig, RecoverConfig(window="full", solver=cfg.solver, combing=False), init_R=R, init_w_rad_s=R @ w
        )
        sources = {n: PlantSource(self.camera, n) for n in self.camera.names}
        self._gen = live.track(
            rig, sources, tracker=tracker, queue_frames=queue_frames, stop=self.stop, stats=self.stats
        )
        self._thread = threading.Thread(target=self._consume, name="gridvision-motor-live", daemon=True)
        self._thread.start()
        if not self.camera.started.wait(30.0):
            self.close()
            raise RuntimeError("the live pipeline did not start within 30 s") from self.error
        self.t0_s = self.camera.t0_s

    def _consume(self) -> None:
        try:
            for le in self._gen:
                self.arrived.append(le)
        except BaseException as exc:  # reported by close()
            self.error = exc

    def pace(self, t: float) -> None:
        """Wait until wall time ``t0 + t``; queue the estimates that have arrived by then."""
        now = time.monotonic()
        due = self.t0_s + t
        if now < due:
            time.sleep(due - now)
        else:
            late = now - due
            if late > 1.0 / self.cfg.control_rate_hz:
                self.late_ticks += 1
            self.late_max_s = max(self.late_max_s, late)
        while self.arrived:
            self._arrive(self.arrived.popleft())

    def _arrive(self, le) -> None:
        est = le.estimate
        k = int(le.frame)
        t_k, t_avail = le.t_capture_s - self.t0_s, le.t_sent_s - self.t0_s
        self.latencies.append(le.t_sent_s - le.t_capture_s)
        self.pending.append((t_avail, k, t_k, est.R_stator_from_rotor if est.status == "ok" else None))
        self.frame_log.append(frame_log_entry(k, t_k, t_avail, est, self.R_true.pop(k, None)))

    def take_frame(self, k: int) -> None:
        """Frame ``k``'s exposure is complete: hand its poses to the camera (never waits)."""
        poses = np.array(self.frame_poses.pop(k))
        self.R_true[k] = poses[len(poses) // 2]
        self.camera.expose(k, poses)

    def figures(self) -> dict:
        """The live run's figures (JSON-ready): latency (ms), drops, skips, unpaired, late ticks."""
        lat = np.array(self.latencies) * 1e3
        pct = (lambda q: float(np.percentile(lat, q))) if len(lat) else (lambda q: float("nan"))
        return {
            "frames_tracked": int(self.stats.frames),
            "latency_p50_ms": pct(50),
            "latency_p99_ms": pct(99),
            "latency_max_ms": float(lat.max()) if len(lat) else float("nan"),
            "dropped": int(self.stats.dropped),
            "skipped": int(max(self.stats.skipped.values(), default=0)),
            "unpaired": int(self.stats.unpaired),
            "late_ticks": int(self.late_ticks),
            "late_max_ms": 1e3 * self.late_max_s,
        }

    def close(self) -> None:
        """End the live run; every frame exposed but never tracked is logged as ``dropped``."""
        self.camera.end()  # the sources end, the pipeline tracks what it holds and ends
        self._thread.join(timeout=10.0)
        self.stop.set()
        self._thread.join(timeout=5.0)
        self.camera.close()
        while self.arrived:
            self._arrive(self.arrived.popleft())
        for k, R_mid in sorted(self.R_true.items()):
            why = "never tracked: the live queue dropped it (tracker behind) or the camera skipped it (renderer behind)"
            self.frame_log.append(
                (
                    k,
                    k / self.frame_rate,
                    float("nan"),
                    "dropped",
                    why,
                    float("nan"),
                    float("nan"),
                    np.full((3, 3), np.nan),
                    R_mid,
                )
            )
        self.R_true.clear()
        self.frame_log.sort(key=lambda f: f[0])
        if self.error is not None:
            raise self.error
