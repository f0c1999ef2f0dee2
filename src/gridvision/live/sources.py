"""Live frame sources: the :class:`Source` protocol and the built-in sources behind the spec
strings of ``gridvision live --source NAME=SPEC`` and :func:`gridvision.live.track`.

One clock: every capture time is on :func:`time.monotonic` (seconds), the clock that
``t_capture_s`` and ``t_sent_s`` of every stream are on (LSL's ``local_clock`` is the same
clock on Linux).

Spec strings (one sensor each):

* ``replay:PATH[@FPS][#n-m:j-k]`` -- a recording: PATH is either a recording folder (``DIR/<sensor>/``,
  ``DIR/<sensor>.avi``, ``dataset.json``, ``truth.csv``: every layout ``gridvision recover``
  reads, through :func:`gridvision.io.sources.open_frames` and
  :class:`gridvision.io.sources.FrameReader`) or one sensor's folder of frame files, video or
  multi-page TIFF (``--sensor NAME=PATH`` of recover).  Frames are delivered in real time: frame
  k at ``t0 + (t_k - t_0)`` with the recording's own times (truth.csv, dataset.json's rate, the
  video's rate), or at ``t0 + k / FPS``; that scheduled time is its capture time.  A source more
  than a period behind (the machine cannot read the frames at the rate) skips to the frame due
  now, as a camera would, and counts the skipped frames (behind: by more than 50 ms and two
  periods, :data:`SKIP_AFTER_S`).  ``#n-m:j-k``:
  the readout window the stored frames hold (recover's ``--window``).
* ``sim:TRAJECTORY[@FPS]`` -- a virtual encoder: the trajectory (a built-in name, a TOML or a
  CSV, as ``gridvision render --trajectory``) resampled to the readout rate of the sensor's
  quarter window (:func:`gridvision.rig.readout.frame_rate_hz`, 482 fps for the TC211) or to FPS,
  rendered by :class:`gridvision.render.RigRenderer` through that window, frame k at
  ``t0 + t_k``.  The sensors of one rig given the same ``sim:`` spec share one renderer (each
  frame is rendered once for all of them).
* ``opencv:INDEX|URL|PIPELINE[#n-m:j-k]`` -- ``cv2.VideoCapture`` (a UVC camera by index, an
  RTSP/HTTP URL, a GStreamer pipeline, or a video file, which is paced at its own frame rate);
  ``#n-m:j-k``: the part of the sensor the frames hold (default: the whole sensor).  A camera's
  capture time is the driver's timestamp (``CAP_PROP_POS_MSEC``) when it is on the monotonic
  clock (V4L2), else the time ``read()`` returned.
* ``genicam:PRODUCER.cti[#SERIAL]`` -- an industrial camera through ``harvesters`` and a GenTL
  producer (optional extra ``live-genicam``); the camera's ROI is set to the readout window and
  moved as the grid element moves (:meth:`GenICamSource.set_window`), capture times are the
  camera's hardware timestamps mapped onto the monotonic clock at the first frame.
"""

from __future__ import annotations

import math
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from .. import io as gio
from ..rig import Rig
from ..rig.window import Window

__all__ = [
    "Captured",
    "Source",
    "ReplaySource",
    "SimSource",
    "OpenCVSource",
    "GenICamSource",
    "parse_source",
    "open_sources",
    "SOURCE_KINDS",
    "sleep_until",
    "behind_real_time",
]

SOURCE_KINDS = ("replay", "sim", "opencv", "genicam")

#: a ``replay:`` recording whose decoded frames fit in this many bytes (per sensor) is decoded
#: when the source is made and delivered from memory, as a camera delivers its frames (no
#: decoding competes with the tracker for the CPU during the run); a longer one is decoded frame
#: by frame in its capture thread, just before each frame is due
PRELOAD_BYTES = 256 * 2**20

#: a replayed or simulated source skips ahead when it is behind real time by more than this
#: (s) and more than two frame periods (a scheduling hiccup is not a skip; a host that cannot
#: keep up does not make latency grow without bound)
SKIP_AFTER_S = 0.05


def behind_real_time(late_s: float, period_s: float | None) -> bool:
    """Whether a source ``late_s`` behind its schedule skips ahead (:data:`SKIP_AFTER_S`, two periods)."""
    return late_s > SKIP_AFTER_S and (not period_s or late_s > 2 * period_s)


@dataclass(frozen=True)
class Captured:
    """One sensor's frame as a source delivers it.

    image : (h, w) ndarray or None
        Grey, at the rig's bit depth, of ``window``'s shape; None when the frame could not be
        read (``problem`` says why; the frame still counts and pairs).
    t_capture_s : float
        Capture (exposure) time, s, on :func:`time.monotonic`.
    window : Window or None
        The part of the sensor the image covers (None: the whole sensor).
    index : int or None
        The source's own frame number (a recording's frame number), when it has one.
    problem : str
        What went wrong reading it ("" when nothing did).
    """

    image: np.ndarray | None
    t_capture_s: float
    window: Window | None = None
    index: int | None = None
    problem: str = ""


@runtime_checkable
class Source(Protocol):
    """What :func:`gridvision.live.track` needs of a sensor's frame source.

    ``period_s``: the nominal frame period (s) or None when unknown (then it is measured).
    ``open(t0_s)``: start capturing; ``t0_s`` is the run's start on :func:`time.monotonic` (a
    recording or a simulation schedules its frames from it; a camera ignores it).
    ``read()``: block until the next frame and return it as :class:`Captured`, or None when the
    source has ended (a camera may raise OSError when it is unplugged).  Called from the
    source's own capture thread only.  ``close()``: release the device (idempotent).
    A source may also have ``set_window(window)``: the readout window for the next frames.
    """

    period_s: float | None

    def open(self, t0_s: float) -> None:
        """Start capturing; ``t0_s`` is the run's start on time.monotonic (s)."""

    def read(self) -> Captured | None:
        """Block until the next frame and return it, or None when the source has ended."""

    def close(self) -> None:
        """Release the device (idempotent)."""


def sleep_until(t_s: float, stop: threading.Event | None = None) -> None:
    """Sleep until ``time.monotonic() >= t_s`` (no busy wait: a spinning thread would hold the
    GIL the tracker needs)."""
    while True:
        dt = t_s - time.monotonic()
        if dt <= 0:
            return
        if stop is not None:
            if stop.wait(dt):
                return
        else:
            time.sleep(dt)


def _split_rate(rest: str, spec: str) -> tuple[str, float | None]:
    """``TEXT@FPS`` -> (TEXT, FPS) (FPS > 0, finite); a ``@`` not followed by a number stays in TEXT."""
    head, sep, tail = rest.rpartition("@")
    if not sep:
        return rest, None
    try:
        fps = float(tail)
    except ValueError:
        return rest, None
    if not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"{spec}: frame rate {tail!r} after '@': expected a number of frames per second > 0")
    return head, fps


def _split_window(rest: str, spec: str) -> tuple[str, Window | None]:
    """``TEXT#n-m:j-k`` -> (TEXT, Window); without such a tail, (TEXT, None)."""
    head, sep, tail = rest.rpartition("#")
    if not sep or not re.fullmatch(r"\d+-\d+:\d+-\d+", tail):
        return rest, None
    try:
        return head, Window.parse(tail)
    except ValueError as exc:
        raise ValueError(f"{spec}: {exc}") from None


# --------------------------------------------------------------------------- replay


class _SkipGroup:
    """The replay sources of one run that play the same recording on one schedule skip the same
    frames: only the one ahead (the leader) decides to skip; the others deliver the frames it
    delivered, so the sensors stay paired."""

    def __init__(self, offsets_s: np.ndarray, period_s: float | None):
        self.offsets_s, self.period_s = offsets_s, period_s
        self.lock = threading.Lock()
        self.frontier = -1  # the highest index any member has delivered
        self.skipped: set = set()
        self.pos: dict = {}

    def next_index(self, member, i: int, t0_s: float) -> int:
        """The index ``member``, whose next frame is ``i``, delivers (len(offsets) at the end)."""
        n = len(self.offsets_s)
        with self.lock:
            while i in self.skipped:
                i += 1
            if i < n and i > self.frontier:
                late = time.monotonic() - (t0_s + float(self.offsets_s[i]))
                if behind_real_time(late, self.period_s):
                    j = min(int(np.searchsorted(self.offsets_s, self.offsets_s[i] + late, side="right")) - 1, n - 1)
                    self.skipped.update(range(i, j))
                    i = j
                self.frontier = i
            self.pos[member] = i
            if len(self.skipped) > 100_000:  # a long run far behind: forget what all have passed
                low = min(self.pos.values())
                self.skipped = {k for k in self.skipped if k >= low}
            return i

    def restart(self) -> None:
        """A member reopened (``--on-source-end retry``): the schedule starts again."""
        with self.lock:
            self.frontier = -1
            self.skipped.clear()


class ReplaySource:
    """A recording delivered in real time (module docstring); reads through
    :class:`gridvision.io.sources.FrameReader`, so every layout and fault rule of ``recover`` holds.

    Parameters
    ----------
    rig : Rig
    sensor : str
        The rig's sensor this source feeds.
    path : str or Path
        A recording folder (with ``<sensor>/`` or ``<sensor>.EXT`` in it) or the sensor's own
        folder of frame files, video or multi-page TIFF.
    fps : float, optional
        Delivery rate (Hz); default: the recording's own times.
    spec : str
        The spec string, for messages.
    """

    def __init__(
        self,
        rig: Rig,
        sensor: str,
        path: str | Path,
        fps: float | None = None,
        spec: str = "",
        window: Window | None = None,
        preload_bytes: int | None = None,
    ):
        from ..io.sources import open_frames

        self.rig, self.sensor, self.spec = rig, sensor, spec or f"replay:{path}"
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"{self.spec}: {p} does not exist")
        names = [c.name for c in rig.cameras]
        if sensor not in names:
            raise ValueError(f"{self.spec}: the rig {rig.name} has no sensor {sensor!r} (sensors: {', '.join(names)})")
        as_root = p.is_dir() and ((p / sensor).exists() or any(p.glob(f"{sensor}.*")) or (p / "dataset.json").exists())
        try:
            wins = {sensor: window} if window is not None else None
            if as_root:
                fs = open_frames(p, rig, windows=wins)
            else:
                parent = p.resolve().parent
                root = parent if ((parent / "dataset.json").exists() or (parent / "truth.csv").exists()) else None
                fs = open_frames(root, rig, sensor_paths={sensor: p.resolve()}, windows=wins)
        except (ValueError, OSError) as exc:
            raise type(exc)(f"{self.spec}: {exc}") from None
        src = fs.sources[sensor]
        if not src.numbers():
            raise FileNotFoundError(f"{self.spec}: no frames of sensor {sensor} ({src.describe()})")
        self.fs = fs
        self.notes = fs.notes
        self.frames = np.array(sorted(src.numbers()), dtype=np.int64)
        lut = {int(f): i for i, f in enumerate(fs.frames)}
        t = np.array([float(fs.t_s[lut[int(f)]]) for f in self.frames])
        self.offsets_s = (np.arange(len(self.frames)) / fps) if fps else (t - t[0])
        if len(self.frames) > 1:
            steps = np.diff(self.offsets_s)
            self.period_s = float(np.median(steps)) if np.all(np.isfinite(steps)) else None
        else:
            self.period_s = 1.0 / fps if fps else None
        self.window = fs.windows[sensor]
        self.skipped = 0
        self.group = _SkipGroup(self.offsets_s, self.period_s)
        self._reader = None
        self._i = 0
        self._t0 = 0.0
        self.stop_event: threading.Event | None = None
        self._held: list | None = None
        if preload_bytes is None:
            preload_bytes = PRELOAD_BYTES
        if preload_bytes > 0 and len(self.frames) * self._frame_bytes() <= preload_bytes:
            self._held = self._decode_all()

    def __len__(self) -> int:
        return len(self.frames)

    def _frame_bytes(self) -> int:
        cam = next(c for c in self.rig.cameras if c.name == self.sensor)
        rows, cols = self.window.shape if self.window is not None else (cam.height_px, cam.width_px)
        return int(rows) * int(cols) * 2

    def _decode_all(self) -> list:
        """Every frame decoded now, as (image or None, problem): what a camera holds in memory."""
        from ..io.sources import FrameReader

        reader = FrameReader(self.fs, self.rig)
        try:
            return [self._decode(reader, int(f)) for f in self.frames]
        finally:
            reader.close()

    def _decode(self, reader, f: int) -> tuple:
        """Frame ``f`` read through ``reader``: (image or None, problem)."""
        notes: list = []
        img, problem = None, ""
        try:
            img = reader.image(self.sensor, f, notes=notes)
        except gio.FrameError as exc:
            problem = str(exc)
        if notes and not problem:
            problem = "; ".join(notes)
        return img, problem

    @property
    def preloaded(self) -> bool:
        """Whether the frames were decoded into memory when the source was made (:data:`PRELOAD_BYTES`)."""
        return self._held is not None

    def open(self, t0_s: float) -> None:
        """Open the recording; its first frame is due at ``t0_s`` (time.monotonic, s)."""
        from ..io.sources import FrameReader

        self.close()
        if self._held is None:
            self._reader = FrameReader(self.fs, self.rig)
        if self._i:
            self.group.restart()
        self._i, self._t0 = 0, float(t0_s)

    def read(self) -> Captured | None:
        """The next frame, decoded, delivered at its scheduled time (skipping ahead when behind), or None at the end."""
        if self._i >= len(self.frames):
            return None
        # as a camera, the recording does not wait for a host that is behind: the frames whose
        # time has passed are skipped (counted; the same for every sensor of the recording)
        i = self.group.next_index(self, self._i, self._t0)
        if i >= len(self.frames):
            return None
        self.skipped += i - self._i
        f = int(self.frames[i])
        self._i = i + 1
        # held in memory, or decoded before its time; delivered at it: the capture time is the
        # scheduled one
        img, problem = self._held[i] if self._held is not None else self._decode(self._reader, f)
        t = self._t0 + float(self.offsets_s[i])
        sleep_until(t, self.stop_event)
        return Captured(img, t, self.window, f, problem)

    def close(self) -> None:
        """Close the recording's open videos and TIFFs."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None


# --------------------------------------------------------------------------- sim


class _SimShared:
    """One renderer for every sensor of a rig fed by the same ``sim:`` spec: frame k is rendered
    once, by whichever sensor's thread asks first, and kept until every sensor has taken it."""

    def __init__(self, rig: Rig, trajectory: str, fps: float | None, spec: str):
        from ..motion.trajectory import load_trajectory, resample
        from ..rig.readout import frame_rate_hz, quarter_window

        try:
            traj = load_trajectory(trajectory)
        except (ValueError, OSError) as exc:
            raise type(exc)(f"{spec}: {exc}") from None
        self.windows = {c.name: quarter_window(c.spec) for c in rig.cameras}
        rate = fps or min(frame_rate_hz(c.spec, self.windows[c.name]) for c in rig.cameras)
        self.traj = resample(traj, rate)
        self.t_s = self.traj.t_s - self.traj.t_s[0]
        self.period_s = 1.0 / rate
        self.rate_hz = rate
        self.rig, self.spec = rig, spec
        self._renderer = None
        self._lock = threading.Lock()
        self._cache: dict = {}  # frame -> {sensor: image}
        self._taken: dict = {}  # frame -> sensors that took it
        self.users = 0

    def prepare(self, k: int) -> None:
        """Render frame ``k`` now, for the sensors to take later."""
        with self._lock:
            if k not in self._cache:
                self._render(k)

    def _render(self, k: int) -> dict:
        if self._renderer is None:
            from ..render import RigRenderer

            self._renderer = RigRenderer(self.rig, windows=self.windows)
        poses = self.traj.exposure_poses(k, self.rig.blur.exposure_s, self.rig.blur.motion_samples)
        imgs = self._cache[k] = self._renderer.render(poses, frame_index=k)
        self._taken[k] = set()
        return imgs

    def image(self, k: int, sensor: str, t0_s: float) -> tuple[int, np.ndarray]:
        """(frame, image) for ``sensor``, whose next frame is ``k``: a frame another sensor's
        thread already rendered (the smallest at or after ``k``), or else the frame being
        exposed now when ``k``'s time is more than a period past (frames skipped, as a camera
        skips them for a host that is behind), else ``k``.  Decided under one lock, so every
        sensor skips the same frames."""
        with self._lock:
            later = [j for j in self._cache if j >= k and self._taken[j]]  # another sensor has it
            if later:
                k = min(later)
            else:
                late = time.monotonic() - (t0_s + float(self.t_s[k]))
                if behind_real_time(late, self.period_s):
                    k = min(int(np.searchsorted(self.t_s, self.t_s[k] + late, side="right")) - 1, len(self.t_s) - 1)
            imgs = self._cache.get(k)
            if imgs is None:
                imgs = self._render(k)
            self._taken[k].add(sensor)
            img = imgs[sensor]
            if len(self._taken[k]) >= self.users:
                del self._cache[k], self._taken[k]
            for old in [j for j in self._cache if j < k - 64]:  # a sensor that stopped taking
                del self._cache[old], self._taken[old]
            return k, img

    def close(self) -> None:
        with self._lock:
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None
            self._cache.clear()
            self._taken.clear()


class SimSource:
    """A virtual encoder (module docstring): the rendered frames of a trajectory through the
    sensor's quarter readout window, frame k exposed at ``t0 + t_k`` and delivered when
    rendered (rendering stands for the readout).  Like a camera, it does not wait for a host
    that is behind: when the renderer falls more than a period behind real time, the frames
    whose time has passed are skipped (counted in ``skipped``) and the current one is rendered;
    the sensors sharing a renderer skip the same frames."""

    def __init__(self, shared: _SimShared, sensor: str):
        self.shared, self.sensor = shared, sensor
        shared.users += 1
        self.window = shared.windows[sensor]
        self.period_s = shared.period_s
        self.t_s = shared.t_s
        self.skipped = 0
        self._k, self._t0 = 0, 0.0
        self._closed = False
        self.stop_event: threading.Event | None = None

    def __len__(self) -> int:
        return len(self.t_s)

    def open(self, t0_s: float) -> None:
        """Start the simulation: frame 0 is exposed at ``t0_s`` (time.monotonic, s); it is rendered now."""
        if self._closed:
            self.shared.users += 1
            self._closed = False
        self._k, self._t0 = 0, float(t0_s)
        self.shared.prepare(0)  # the first frame is ready at t0 (the renderer's first call is slow)

    def read(self) -> Captured | None:
        """The next frame (or the one due now when behind), delivered when rendered and not before
        its time; None at the end."""
        k = self._k
        if k >= len(self.t_s):
            return None
        k2, img = self.shared.image(k, self.sensor, self._t0)
        self.skipped += k2 - k
        self._k = k2 + 1
        t = self._t0 + float(self.t_s[k2])
        sleep_until(t, self.stop_event)
        return Captured(img, t, self.window, k2)

    def close(self) -> None:
        """Leave the shared renderer (closed when its last sensor leaves)."""
        if self._closed:
            return
        self._closed = True
        self.shared.users -= 1
        if self.shared.users <= 0:
            self.shared.close()


# --------------------------------------------------------------------------- opencv


class OpenCVSource:
    """``cv2.VideoCapture`` of an index, URL, pipeline or video file (module docstring).  Frames
    are whole frames of the sensor (colour converted to grey, depth brought to the rig's)."""

    def __init__(self, rig: Rig, sensor: str, target: str, spec: str = "", window: Window | None = None):
        self.rig, self.sensor, self.spec = rig, sensor, spec or f"opencv:{target}"
        if not target:
            raise ValueError(f"{self.spec}: expected opencv:INDEX, opencv:URL or opencv:PIPELINE")
        self.target = int(target) if target.isdigit() else target
        self.is_file = isinstance(self.target, str) and Path(self.target).is_file()
        cam = rig.camera(sensor)
        full = Window.full(cam.width_px, cam.height_px)
        self.window = window.check_fits(cam.width_px, cam.height_px, f"{self.spec}: window") if window else full
        self.period_s = None
        self._cap = None
        self._k = 0
        self._t0 = 0.0
        self._clock_ok: bool | None = None
        self.stop_event: threading.Event | None = None

    def open(self, t0_s: float) -> None:
        """Open the capture; an OSError names the spec when it does not open."""
        import cv2

        self.close()
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # our one line says it
        try:
            cap = cv2.VideoCapture(self.target)
        finally:
            cv2.utils.logging.setLogLevel(level)
        if not cap.isOpened():
            cap.release()
            what = "no such video file or camera" if not self.is_file else "not a video OpenCV can open"
            raise OSError(f"{self.spec}: {what} (cv2.VideoCapture({self.target!r}) did not open)")
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.period_s = 1.0 / fps if fps and math.isfinite(fps) and fps > 0 else None
        self._cap, self._k, self._t0 = cap, 0, float(t0_s)

    def read(self) -> Captured | None:
        """The next frame, grey at the rig's depth, with its capture time; None when the capture ends."""
        import cv2

        if self._cap is None:
            return None
        if self.is_file and self.period_s:
            # a file is paced at its own rate, as a camera would deliver it
            sleep_until(self._t0 + self._k * self.period_s, self.stop_event)
        ok, img = self._cap.read()
        t_read = time.monotonic()
        if not ok or img is None:
            return None
        k = self._k
        self._k += 1
        t = t_read
        if self.is_file and self.period_s:
            t = self._t0 + k * self.period_s
        else:
            t_drv = self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            if self._clock_ok is None:
                # the driver's timestamp is used when it is on this monotonic clock (V4L2)
                self._clock_ok = bool(t_drv > 0 and abs(t_drv - t_read) < 1.0)
            if self._clock_ok and t_drv > 0:
                t = t_drv
        cam = self.rig.camera(self.sensor)
        problem = ""
        notes: list = []
        try:
            grey = gio.frame_from_array(
                img,
                f"{self.spec}: frame {k}",
                self.window.shape,
                cam.spec.bit_depth,
                notes,
                order="bgr",
                hint=f"; give the part of the sensor the frames hold as {self.spec}#n-m:j-k (rows n..m, columns j..k)",
            )
        except gio.FrameError as exc:
            grey, problem = None, str(exc)
        return Captured(grey, t, self.window, k, problem)

    def close(self) -> None:
        """Release the capture."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None


# --------------------------------------------------------------------------- genicam


class GenICamSource:
    """An industrial camera through ``harvesters`` and a GenTL producer (``.cti``).

    The camera's ROI (``Width``, ``Height``, ``OffsetX``, ``OffsetY``) is set to the sensor's
    quarter window at open; :meth:`set_window` moves it (the offsets only, which cameras accept
    while acquiring) to the window the tracker predicts for the next frame, as the patent moves
    its readout window with the grid element.  Capture times are the buffers' hardware
    timestamps (``timestamp_ns``), mapped onto :func:`time.monotonic` by the offset measured at
    the first frame (so the camera's own spacing of frames is kept).
    """

    def __init__(self, rig: Rig, sensor: str, producer: str, serial: str = "", spec: str = ""):
        self.rig, self.sensor, self.spec = rig, sensor, spec or f"genicam:{producer}"
        self.producer, self.serial = Path(producer), serial
        if self.producer.suffix.lower() != ".cti":
            raise ValueError(f"{self.spec}: expected genicam:PRODUCER.cti[#SERIAL] (a GenTL producer file)")
        if not self.producer.is_file():
            raise FileNotFoundError(f"{self.spec}: no GenTL producer {self.producer}")
        from ..rig.readout import frame_rate_hz, quarter_window

        cam = rig.camera(sensor)
        self.window = quarter_window(cam.spec)
        self.period_s = 1.0 / frame_rate_hz(cam.spec, self.window)
        self._h = self._ia = None
        self._offset = None
        self._pending: Window | None = None

    def open(self, t0_s: float) -> None:
        """Open the camera through the producer, set its ROI to the window and start acquiring
        (OSError naming the spec when there is no camera)."""
        try:
            from harvesters.core import Harvester
        except ImportError:
            raise OSError(
                f"{self.spec}: the harvesters package is not installed (pip install 'gridvision[live-genicam]')"
            ) from None
        self.close()
        h = Harvester()
        h.add_file(str(self.producer))
        h.update()
        if not h.device_info_list:
            h.reset()
            raise OSError(f"{self.spec}: the producer {self.producer} finds no camera")
        try:
            ia = h.create({"serial_number": self.serial} if self.serial else 0)
        except Exception as exc:  # harvesters raises its own types for an unknown device
            h.reset()
            raise OSError(f"{self.spec}: no camera {self.serial or 0} ({exc})") from None
        self._h, self._ia, self._offset = h, ia, None
        self._set_roi(self.window, full=True)
        ia.start()

    def _set_roi(self, w: Window, full: bool = False) -> None:
        nm = self._ia.remote_device.node_map
        if full:
            nm.OffsetX.value = 0
            nm.OffsetY.value = 0
            nm.Width.value = w.shape[1]
            nm.Height.value = w.shape[0]
        nm.OffsetX.value = w.col0
        nm.OffsetY.value = w.row0
        self.window = Window(w.row0, w.row0 + self.window.shape[0] - 1, w.col0, w.col0 + self.window.shape[1] - 1)

    def set_window(self, w: Window) -> None:
        """Move the ROI to ``w`` (its size stays the open window's) before the next exposures."""
        self._pending = w

    def read(self) -> Captured | None:
        """The next buffer as a frame with its hardware capture time (moving the ROI first when
        asked); OSError when the camera stops."""
        if self._ia is None:
            return None
        if self._pending is not None:
            try:
                self._set_roi(self._pending)
            except Exception:  # a camera that refuses a move keeps its window
                pass
            self._pending = None
        win = self.window
        try:
            with self._ia.fetch(timeout=max(1.0, 20 * self.period_s)) as buf:
                comp = buf.payload.components[0]
                img = np.array(comp.data.reshape(comp.height, comp.width), copy=True)
                ts = float(buf.timestamp_ns) * 1e-9
        except Exception as exc:
            raise OSError(f"{self.spec}: camera stopped delivering ({exc})") from None
        if self._offset is None:
            self._offset = time.monotonic() - ts
        cam = self.rig.camera(self.sensor)
        problem = ""
        try:
            img = gio.frame_from_array(img, self.spec, win.shape, cam.spec.bit_depth, [], order="bgr")
        except gio.FrameError as exc:
            img, problem = None, str(exc)
        return Captured(img, ts + self._offset, win, None, problem)

    def close(self) -> None:
        """Stop acquiring and release the camera and the producer."""
        if self._ia is not None:
            try:
                self._ia.stop()
                self._ia.destroy()
            finally:
                self._ia = None
        if self._h is not None:
            self._h.reset()
            self._h = None


# --------------------------------------------------------------------------- specs


def parse_source(spec: str, rig: Rig, sensor: str, shared: dict | None = None):
    """The source a spec string names (module docstring) for ``sensor`` of ``rig``.

    ``shared``: a dict kept across the calls of one run, so that sensors given the same
    ``sim:`` spec share a renderer.  Raises ValueError (a bad spec, naming it and the kinds) or
    FileNotFoundError (a path that does not exist).
    """
    kind, sep, rest = spec.partition(":")
    if not sep or kind not in SOURCE_KINDS:
        raise ValueError(
            f"source {spec!r}: expected KIND:ARGS with KIND one of " + ", ".join(f"{k}:" for k in SOURCE_KINDS)
        )
    if kind == "replay":
        rest, window = _split_window(rest, spec)
        path, fps = _split_rate(rest, spec)
        if not path:
            raise ValueError(f"{spec}: expected replay:PATH[@FPS]")
        src = ReplaySource(rig, sensor, path, fps, spec, window)
        if shared is not None:
            # sensors of one recording on one schedule share their skips (they stay paired)
            key = ("replay", str(src.fs.root or Path(path).resolve()), fps)
            group = shared.get(key)
            if group is not None and np.array_equal(group.offsets_s, src.offsets_s):
                src.group = group
            else:
                shared[key] = src.group
        return src
    if kind == "sim":
        traj, fps = _split_rate(rest, spec)
        if not traj:
            raise ValueError(f"{spec}: expected sim:TRAJECTORY[@FPS]")
        shared = {} if shared is None else shared
        key = ("sim", traj, fps)
        if key not in shared:
            shared[key] = _SimShared(rig, traj, fps, spec)
        return SimSource(shared[key], sensor)
    if kind == "opencv":
        target, window = _split_window(rest, spec)
        return OpenCVSource(rig, sensor, target, spec, window)
    producer, _, serial = rest.partition("#")
    return GenICamSource(rig, sensor, producer, serial, spec)


def open_sources(rig: Rig, specs: dict) -> dict:
    """Sensor name -> source for a mapping sensor -> spec string or :class:`Source` object
    (objects are taken as they are).  Unknown sensors and a rig sensor with no source are
    refused (a rig's sensors may be fed by a subset: the others then have no frames)."""
    names = [c.name for c in rig.cameras]
    shared: dict = {}
    out = {}
    for name, spec in specs.items():
        if name not in names:
            raise ValueError(
                f"--source {name}=...: the rig {rig.name} has no sensor {name!r} (sensors: {', '.join(names)})"
            )
        out[name] = parse_source(spec, rig, name, shared) if isinstance(spec, str) else spec
    if not out:
        raise ValueError("no source given: one --source NAME=SPEC per sensor")
    return out
