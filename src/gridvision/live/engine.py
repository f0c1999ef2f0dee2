"""The live pipeline: one capture thread per source -> pairing by capture time -> a bounded
queue that drops the oldest frame set -> the tracker (the stages of ``recover``, through
:func:`gridvision.encoder.sequence.drive`) -> each estimate with its times.

Pipelining (patent FIG. 8): each source's thread captures (decodes, renders, waits for the
camera) the next frame while the tracker computes the current one; the tracker never waits on
a capture, and a capture never waits on the tracker: when the tracker falls behind, the queue
(``queue_frames`` frame sets) drops its oldest frame set and counts it.

Pairing (several sensors): a frame set is one frame of every source whose capture times lie
within half a frame period of each other (the largest nominal period of the sources, or the
measured one); a frame that cannot be paired (its partner never came, or came too far apart in
time) is counted in ``unpaired`` and never mixed into another set.

Capture times: each source's times are checked frame by frame; one that goes back, or jumps by
more than 1.5 periods, is reported in that frame set's ``clock`` text and counted.

One clock: :func:`time.monotonic` (s) for ``t_capture_s`` (the earliest capture time of the
set, which is also the time the tracker is given) and ``t_sent_s`` (taken when the estimate is
handed on, right before the streams send it); latency is ``t_sent_s - t_capture_s``.
"""

from __future__ import annotations

import collections
import gc
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

from ..encoder.tracking import PoseEstimate, RecoverConfig, Tracker
from ..rig import Rig
from .sources import Captured, open_sources

__all__ = ["LiveEstimate", "LiveStats", "track", "warmup", "parse_init", "SWITCH_INTERVAL_S"]

#: Python's thread switch interval during a live run (s): a thread that holds the GIL gives it
#: up within this time when another wants it (default 5 ms, longer than a 480 fps frame period)
SWITCH_INTERVAL_S = 0.0005

_MAX_PENDING = 512  # frames per sensor held while waiting for a partner (a source starved of CPU
# lags the other: at 893 fps, half a second of frames)


@dataclass(frozen=True)
class LiveEstimate:
    """One frame set's result.

    frame : int
        The first source's own frame number when it has one (a recording's), else the count of
        frame sets since the start (0, 1, ...).
    estimate : PoseEstimate
        As ``recover`` would give it for the same frames.
    t_capture_s : float
        The frame set's capture time (s, :func:`time.monotonic`): the earliest of its sensors'.
    t_sent_s : float
        When the estimate was handed on (s, same clock).
    captures : dict
        Sensor -> its capture time (s).
    dropped : int
        Frame sets dropped so far (the tracker behind), run total.
    unpaired : int
        Frames that found no partner so far, run total.
    clock : str
        Capture-time faults of this frame set ("" when none).
    t_taken_s : float
        When the tracker took the frame set from the queue (s, same clock): latency is the wait
        ``t_taken_s - t_capture_s`` (delivery and queue) plus the computation ``t_sent_s - t_taken_s``.
    """

    frame: int
    estimate: PoseEstimate
    t_capture_s: float
    t_sent_s: float
    captures: dict = field(default_factory=dict)
    dropped: int = 0
    unpaired: int = 0
    clock: str = ""
    t_taken_s: float = float("nan")

    @property
    def latency_s(self) -> float:
        """``t_sent_s - t_capture_s`` (s)."""
        return self.t_sent_s - self.t_capture_s


@dataclass
class LiveStats:
    """Run counters, updated as the run goes (read them from another thread at will)."""

    frames: int = 0  # frame sets tracked
    captured: dict = field(default_factory=dict)  # sensor -> frames captured
    dropped: int = 0  # frame sets dropped by the queue
    unpaired: int = 0  # frames with no partner
    clock_faults: int = 0  # capture times that went back or jumped
    restarts: int = 0  # sources reopened (--on-source-end retry)
    skipped: dict = field(default_factory=dict)  # sensor -> frames the source skipped (it was behind)
    ended: list = field(default_factory=list)  # "sensor: why" of each source that ended
    counts: dict = field(default_factory=lambda: dict.fromkeys(("ok", "ambiguous", "lost", "bad-image"), 0))
    t_start_s: float = 0.0
    t_end_s: float = 0.0
    cpu_s: float = 0.0  # process CPU time over the run (s)


class _Queue:
    """Bounded FIFO of frame sets; a put into a full queue drops the oldest (counted)."""

    def __init__(self, size: int, stats: LiveStats):
        self.size, self.stats = max(1, int(size)), stats
        self.items: collections.deque = collections.deque()
        self.cond = threading.Condition(threading.Lock())

    def put(self, item) -> None:
        with self.cond:
            if len(self.items) >= self.size:
                self.items.popleft()
                self.stats.dropped += 1
            self.items.append(item)
            self.cond.notify()

    def get(self, timeout: float):
        with self.cond:
            if not self.items:
                self.cond.wait(timeout)
            return self.items.popleft() if self.items else None


class _Pairer:
    """Frame sets from the sources' frames (module docstring); called from the capture threads."""

    def __init__(self, names: list, periods: dict, queue: _Queue, stats: LiveStats):
        self.names, self.queue, self.stats = list(names), queue, stats
        self.periods = dict(periods)  # sensor -> nominal period or None
        self.measured: dict = dict.fromkeys(names)
        self.last: dict = dict.fromkeys(names)
        self.pending = {n: collections.deque() for n in names}
        self.lock = threading.Lock()
        self.single = len(names) == 1

    def _period(self, name: str) -> float | None:
        return self.periods.get(name) or self.measured.get(name)

    def _check_clock(self, name: str, t: float) -> str:
        last, self.last[name] = self.last[name], t
        if last is None:
            return ""
        dt = t - last
        p = self._period(name)
        if dt > 0 and self.periods.get(name) is None:
            m = self.measured[name]
            self.measured[name] = dt if m is None else (0.9 * m + 0.1 * min(dt, 3 * m))
        if dt <= 0:
            self.stats.clock_faults += 1
            return f"{name}: capture time went back {-dt * 1e3:.3f} ms"
        if p and dt > 1.5 * p:
            self.stats.clock_faults += 1
            return f"{name}: capture time jumped {dt * 1e3:.3f} ms ({dt / p:.1f} periods)"
        return ""

    def restart(self, name: str) -> None:
        """A source reopened: its capture times start afresh."""
        with self.lock:
            self.last[name] = None
            self.pending[name].clear()

    def add(self, name: str, cap: Captured) -> None:
        with self.lock:
            fault = self._check_clock(name, cap.t_capture_s)
            if self.single:
                self.queue.put(({name: cap}, fault))
                return
            pend = self.pending[name]
            pend.append((cap, fault))
            if len(pend) > _MAX_PENDING:  # a partner that stopped: the oldest is unpaired
                pend.popleft()
                self.stats.unpaired += 1
            half = 0.5 * max((self._period(n) or 0.0) for n in self.names)
            while all(self.pending[n] for n in self.names):
                heads = {n: self.pending[n][0] for n in self.names}
                ts = [h[0].t_capture_s for h in heads.values()]
                if max(ts) - min(ts) <= half:
                    for n in self.names:
                        self.pending[n].popleft()
                    faults = "; ".join(h[1] for h in heads.values() if h[1])
                    self.queue.put(({n: h[0] for n, h in heads.items()}, faults))
                    continue
                # the earliest head can never pair: every other frame is later still
                oldest = min(heads, key=lambda n: heads[n][0].t_capture_s)
                self.pending[oldest].popleft()
                self.stats.unpaired += 1


class _Capture(threading.Thread):
    """One source's capture thread: read, check, pair; on the source's end stop or reopen it."""

    def __init__(
        self, name: str, source, pairer: _Pairer, stats: LiveStats, stop: threading.Event, on_end: str, t0_s: float
    ):
        super().__init__(name=f"gridvision-live-{name}", daemon=True)
        self.sensor, self.source, self.pairer, self.stats = name, source, pairer, stats
        self.stop, self.on_end, self.t0_s = stop, on_end, t0_s
        self.done = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        src, name = self.source, self.sensor
        try:
            while not self.stop.is_set():
                try:
                    cap = src.read()
                    why = "ended"
                except OSError as exc:  # a camera unplugged
                    cap, why = None, str(exc)
                if self.stop.is_set():
                    break
                if cap is None:
                    self.stats.ended.append(f"{name}: {why}")
                    if self.on_end != "retry":
                        break
                    time.sleep(0.2)
                    try:
                        src.close()
                        src.open(time.monotonic())
                    except OSError as exc:
                        self.stats.ended.append(f"{name}: reopen failed: {exc}")
                        time.sleep(0.5)
                        continue
                    self.stats.restarts += 1
                    self.pairer.restart(name)
                    continue
                self.stats.captured[name] = self.stats.captured.get(name, 0) + 1
                self.pairer.add(name, cap)
        except BaseException as exc:  # reported by track(), not lost in a thread
            self.error = exc
        finally:
            self.done.set()


def check_one_exposure(rig: Rig) -> None:
    """A ValueError naming the rig when its sensors are interlaced: the live sources deliver
    frames, and the live pipeline does not split them into fields (``gridvision recover`` does)."""
    from ..io.fields import ONE_EXPOSURE_MODES, interlaced_mode

    mode = interlaced_mode(rig)[0]
    if mode not in ONE_EXPOSURE_MODES:
        raise ValueError(
            f"rig {rig.name}: its sensors are interlaced ({mode}), and gridvision live does not split frames "
            f"into fields yet: record the frames and run gridvision recover, which does"
        )


def parse_init(init) -> object:
    """``init``: None / "absolute" (acquire), "w,x,y,z", a (4,) quaternion or a (3, 3) matrix."""
    import numpy as np

    if init is None or (isinstance(init, str) and init == "absolute"):
        return None
    if isinstance(init, str):
        from ..encoder.batch import parse_init

        if init in ("truth", "each"):
            raise ValueError(f"--init {init}: a live run starts from absolute or a quaternion w,x,y,z")
        return parse_init(init, None)
    a = np.asarray(init, float)
    if a.shape == (4,):
        from ..core import conventions as cv

        return cv.matrix_from_quat_wxyz(a / np.linalg.norm(a))
    return a


_WARM: set = set()


def warmup(rig: Rig, config: RecoverConfig | None = None) -> float:
    """Run every stage once on a rendered frame at the rest pose (acquire, then track) with a
    throwaway tracker, so that the run's first frames do not pay the kernels' first-call cost
    (seconds: the queue would drop every frame meanwhile).  Once per rig and process; returns
    the seconds it took."""
    import numpy as np

    from ..render import RigRenderer
    from ..rig.readout import quarter_window

    key = (rig.name, id(rig))
    if key in _WARM:
        return 0.0
    t0 = time.perf_counter()
    wins = {c.name: quarter_window(c.spec) for c in rig.cameras}
    r = RigRenderer(rig, windows=wins)
    try:
        imgs = r.render(np.eye(3))
    finally:
        r.close()
    frames = {n: (img, wins[n]) for n, img in imgs.items()}
    for init in (None, np.eye(3)):
        t = Tracker(rig, config, init_R=init)
        for k in range(3):
            t.step(frames, k / 480.0)
    _WARM.add(key)
    return time.perf_counter() - t0


def _frame_sets(queue, threads, names: list, full: dict, stop: threading.Event, t_stop, meta: dict):
    """The paired frame sets of a run as :class:`gridvision.io.Frame` objects, until ``stop`` is
    set, ``t_stop`` (monotonic s) passes, a capture thread fails, or every source is done and the
    queue is empty; ``meta`` is told each frame's number, capture time, captures and clock fault."""
    from ..io.frames import Frame

    count = 0
    while True:
        if stop.is_set() or (t_stop is not None and time.monotonic() >= t_stop):
            return
        if any(th.error is not None for th in threads):  # raised by track()
            return
        item = queue.get(0.05)
        if item is None:
            if all(th.done.is_set() for th in threads):
                item = queue.get(0.0)
                if item is None:
                    return
            else:
                continue
        caps, fault = item
        images, problems = {}, []
        for n in names:
            cap = caps.get(n)
            if cap is None:
                continue
            if cap.problem:
                problems.append(cap.problem)
            if cap.image is not None:
                images[n] = (cap.image, cap.window if cap.window is not None else full[n])
        first = caps[next(n for n in names if n in caps)]
        t_cap = min(c.t_capture_s for c in caps.values())
        k = first.index if first.index is not None else count
        count += 1
        meta["k"], meta["t"], meta["caps"], meta["fault"] = k, t_cap, caps, fault
        meta["taken"] = time.monotonic()
        yield Frame(k, t_cap, images, tuple(problems))


def _move_windows(
    rig: Rig, tracker: Tracker, config: RecoverConfig, roi: dict, cams: dict, full: dict, t_next_s: float, on_window
) -> None:
    """The patent's moving window: each ROI source is given the window where the grid element
    predicted for ``t_next_s`` will be (and ``on_window`` is told)."""
    from ..encoder.tracking import choose_window

    R = tracker.predict(t_next_s)
    for n, src in roi.items():
        w = choose_window(rig, cams[n], R, config.window, full[n])
        if src is not None:
            src.set_window(w)
        if on_window is not None:
            on_window(n, w)


def track(
    rig: Rig,
    sources: dict,
    init=None,
    *,
    config: RecoverConfig | None = None,
    queue_frames: int = 2,
    duration_s: float | None = None,
    on_source_end: str = "stop",
    stop: threading.Event | None = None,
    stats: LiveStats | None = None,
    tracker: Tracker | None = None,
    start_delay_s: float = 0.25,
    on_window=None,
    warm: bool = True,
    start_at_rest: bool = False,
) -> Iterator[LiveEstimate]:
    """Track live frames; yield each frame set's :class:`LiveEstimate`, in capture order.

    Parameters
    ----------
    rig : Rig
    sources : dict
        Sensor name -> spec string (``replay:...``, ``sim:...``, ``opencv:...``, ``genicam:...``,
        :mod:`gridvision.live.sources`) or a :class:`~gridvision.live.sources.Source` object.
    init : None, "absolute", "w,x,y,z", (4,) quaternion or (3, 3) matrix
        The start (R_stator_from_rotor); None or "absolute" acquires the first frame.
    config : RecoverConfig, optional
        As for ``recover`` (default: quarter window, lsq).
    queue_frames : int
        Frame sets waiting for the tracker at most; a new one beyond that drops the oldest.
    duration_s : float, optional
        Stop after this long (s).
    on_source_end : {"stop", "retry"}
        A source that ends or fails: end the run (after what is queued), or reopen it.
    stop : threading.Event, optional
        Set it (from a signal handler, another thread) to end the run cleanly.
    stats : LiveStats, optional
        Filled as the run goes.
    tracker : Tracker, optional
        The tracker to step (default: a new one from ``rig``, ``config``, ``init``).
    start_delay_s : float
        The run's t0 is this long after the sources are opened (s).
    on_window : callable, optional
        ``on_window(sensor, Window)``: told the window predicted for the next frame (what a
        source with ``set_window`` is given).
    warm : bool
        :func:`warmup` before the sources open.
    start_at_rest : bool
        A given start is a joint at rest (zero velocity), as ``recover --start-at-rest``.

    A generator: the capture threads start at the first ``next()`` and stop when it is closed
    or exhausted (sources closed, threads joined).  A capture thread's unexpected error is
    raised here.
    """
    from ..encoder.sequence import drive

    if on_source_end not in ("stop", "retry"):
        raise ValueError(f"on_source_end {on_source_end!r}: expected stop or retry")
    check_one_exposure(rig)
    config = config or RecoverConfig()
    srcs = open_sources(rig, sources)
    stats = stats if stats is not None else LiveStats()
    stop = stop if stop is not None else threading.Event()
    if tracker is None:
        import numpy as np

        init_R = parse_init(init)
        tracker = Tracker(
            rig, config, init_R=init_R, init_w_rad_s=np.zeros(3) if start_at_rest and init_R is not None else None
        )
    names = [c.name for c in rig.cameras if c.name in srcs]
    for name in names:
        if hasattr(srcs[name], "stop_event"):
            srcs[name].stop_event = stop
    if warm:
        warmup(rig, config)
    run = _Run(rig, srcs, names, stats, stop)
    try:
        queue, threads = run.start(queue_frames, on_source_end, start_delay_s)
        roi = {n: srcs[n] for n in names if hasattr(srcs[n], "set_window")}
        if on_window is not None:
            roi.update({n: None for n in names if n not in roi})
        period = max((getattr(srcs[n], "period_s", None) or 0.0) for n in names) or None
        t_stop = stats.t_start_s + duration_s if duration_s is not None else None
        meta: dict = {}
        frames = _frame_sets(queue, threads, names, run.full, stop, t_stop, meta)
        for step in drive(frames, {"live": tracker}):
            est = step.estimates["live"]
            stats.frames += 1
            stats.counts[est.status] = stats.counts.get(est.status, 0) + 1
            if roi:
                _move_windows(rig, tracker, config, roi, run.cams, run.full, meta["t"] + (period or 0.0), on_window)
            t_sent = time.monotonic()
            yield LiveEstimate(
                meta["k"],
                est,
                meta["t"],
                t_sent,
                {n: c.t_capture_s for n, c in meta["caps"].items()},
                stats.dropped,
                stats.unpaired,
                meta["fault"],
                meta["taken"],
            )
        for th in threads:
            if th.error is not None:
                raise th.error
    finally:
        run.finish()


class _Run:
    """One live run's set-up and tear-down: sources opened, capture threads started, the thread
    switch interval and the garbage collector set for real time, and all of it undone."""

    def __init__(self, rig: Rig, srcs: dict, names: list, stats: LiveStats, stop: threading.Event):
        from ..rig.window import Window

        self.srcs, self.names, self.stats, self.stop = srcs, names, stats, stop
        self.cams = {c.name: c for c in rig.cameras}
        self.full = {n: Window.full(self.cams[n].width_px, self.cams[n].height_px) for n in names}
        self.opened: list = []
        self.threads: list = []
        self.cpu0 = None
        self.old_switch = None
        self.frozen = False

    def start(self, queue_frames: int, on_source_end: str, start_delay_s: float):
        """Open the sources (first frames due ``start_delay_s`` from now) and start their capture
        threads; returns (queue, threads)."""
        stats, srcs = self.stats, self.srcs
        queue = _Queue(queue_frames, stats)
        # what exists now (the rig, the kernels, the frames a replay holds) is never scanned
        # again during the run: a full collection of it took up to a millisecond, a frame
        # period at 893 fps
        gc.collect()
        gc.freeze()
        self.frozen = True
        t0 = time.monotonic() + start_delay_s
        for name in self.names:
            srcs[name].open(t0)
            self.opened.append(name)
        pairer = _Pairer(self.names, {n: getattr(srcs[n], "period_s", None) for n in self.names}, queue, stats)
        self.threads = [_Capture(n, srcs[n], pairer, stats, self.stop, on_source_end, t0) for n in self.names]
        self.old_switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        stats.t_start_s = t0
        self.cpu0 = time.process_time()
        for th in self.threads:
            th.start()
        return queue, self.threads

    def finish(self) -> None:
        """Stop the threads, close the sources, restore what :meth:`start` changed."""
        stats, srcs = self.stats, self.srcs
        self.stop.set()
        stats.t_end_s = time.monotonic()
        if self.cpu0 is not None:
            stats.cpu_s = time.process_time() - self.cpu0
        if self.old_switch is not None:
            sys.setswitchinterval(self.old_switch)
        if self.frozen:
            gc.unfreeze()
        for th in self.threads:
            th.join(timeout=2.0)
        stats.skipped = {n: srcs[n].skipped for n in self.opened if getattr(srcs[n], "skipped", 0)}
        for name in self.opened:
            try:
                srcs[name].close()
            except Exception:  # closing is best effort; the run's result stands
                pass
