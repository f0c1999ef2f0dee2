"""Frame sources: where each sensor's recorded frames are, their times and windows, and how they
are read -- for every command that reads frames (``recover``; ``calibrate`` and ``inspect`` call
the same :func:`open_frames` and :func:`iter_frames`).

Where a sensor's frames are (a sensor is a ``[[sensor]]`` name of the rig):

1. ``sensor_paths[NAME]`` (``--sensor NAME=PATH``): a folder of frame files, a video file or a
   multi-page TIFF.  A relative PATH is taken from ``root`` (DIR) when it is given, else from the
   current folder; with every sensor mapped, DIR may be left out.
2. else ``DIR/NAME/`` (a folder of frame files) or ``DIR/NAME.EXT`` (a video or a multi-page
   TIFF); both at once are refused.
3. else the sensor has no frames: every frame says so in its reason and the other sensors
   carry on (no sensor with frames at all is an error).

**Frame files**: :data:`IMAGE_EXTENSIONS` (any letter case), grey or colour, 8 or 16 bit.  The
frame number is a run of digits in the file name (without its extension): the one that differs
from file to file (``img-12_cam0.tif``, ``img-13_cam0.tif``, ...: 12, 13, ...); when several
runs differ, the last of them (noted); in a folder of one file, its last run.  Frames are taken
in numerical order; two files of the same number are refused, naming both; names of different
patterns in one folder (``frame_0001.png`` beside ``calib_01.png``) are refused; hidden files
and images with no digits in their names are skipped (the latter noted).  A multi-page TIFF
inside a folder of frames is refused (give it as the sensor's path).

**Videos** (:data:`VIDEO_EXTENSIONS`, or any file that is not an image, through OpenCV's FFmpeg
backend): frames are numbered 0..n-1 in decoding order and n is counted by decoding (a
container's frame count can be wrong).  A 16-bit grey stream (FFV1 ``gray16le``) is read as
16-bit data; any other through OpenCV's conversion to 8-bit BGR, then grey (a grey stream's
three equal channels are taken as they are).  Reading is sequential: a reader that starts at a
later frame (a ``--workers`` chunk) opens its own capture and decodes its way there
(``grab``, without conversion), which is exact for any codec, where seeking is exact only to
key frames.  A codec not in :data:`LOSSLESS_CODECS` is noted as possibly lossy.

**Multi-page TIFF**: one frame per page, 0..n-1, read page by page (``tifffile``).

**Times** (``FrameSet.t_s``), the first that applies: ``timestamps_csv`` (``--timestamps``:
columns ``frame,t_s``, :func:`gridvision.io.read_timestamps`; every frame must have a row);
``DIR/truth.csv`` when it covers every frame; ``fps`` (``--fps``) as frame / fps; the frame rate
in ``DIR/dataset.json``; the videos' frame rate (they must agree); else 30 fps (noted).

**Windows** (the part of the sensor each stored frame holds): ``windows`` (``--window``), else
``DIR/dataset.json``'s, else the whole sensor.  Each sensor's first frame is read before any
work; one whose size is not its window's is refused, naming the size found, the size expected
and ``--window``.  JPEG is lossy: that is noted once per sensor, not per frame.  Run-level notes
are in ``FrameSet.notes`` (the CLI prints them on stderr); per-frame conversions and faults are
in each frame's ``problems``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..rig.spec import Rig
from ..rig.window import Window
from . import files as gio

__all__ = [
    "IMAGE_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "STACK_EXTENSIONS",
    "LOSSLESS_CODECS",
    "DEFAULT_FPS",
    "SensorSource",
    "FrameSet",
    "open_frames",
    "FrameReader",
    "iter_frames",
    "frame_numbers",
]

#: file name extensions of frame files (compared in lower case)
IMAGE_EXTENSIONS = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")
#: extensions that hold one frame per page when given as a sensor's path
STACK_EXTENSIONS = (".tif", ".tiff")
#: extensions looked for as ``DIR/<sensor>.EXT`` (a sensor's path may be any file OpenCV opens)
VIDEO_EXTENSIONS = (
    ".avi",
    ".mkv",
    ".mp4",
    ".mov",
    ".m4v",
    ".webm",
    ".mpg",
    ".mpeg",
    ".wmv",
    ".ogv",
    ".mj2",
    ".ts",
    ".flv",
)
_LOSSY_EXTENSIONS = (".jpg", ".jpeg")
#: video codecs (FourCC, lower case, trailing blanks stripped) that store frames without loss
LOSSLESS_CODECS = (
    "ffv1",
    "mpng",
    "png",
    "hfyu",
    "ffvh",
    "y800",
    "grey",
    "gray",
    "y8",
    "y16",
    "raw",
    "rawv",
    "lags",
    "utvd",
    "ulh0",
    "ulh2",
    "ulrg",
    "ulra",
    "ulh4",
    "ulw0",
    "magy",
    "r10k",
    "b16g",
    "b48r",
    "gray16",
)
#: frame rate (Hz) when nothing gives one (noted)
DEFAULT_FPS = 30.0
_MAX_FRAME = 2**31 - 1


@dataclass(frozen=True)
class SensorSource:
    """Where one sensor's frames come from.

    sensor : str
        The rig's sensor name.
    kind : str
        ``files`` (a folder of frame files), ``video``, ``stack`` (a multi-page TIFF) or
        ``none`` (no frames).
    path : Path or None
        The folder or file; for ``none`` the folder looked for (None without DIR).
    files : dict
        ``files``: frame number -> Path.
    count : int
        ``video``/``stack``: frames, numbered 0..count-1.
    fps : float or None
        ``video``: the container's frame rate (Hz), None when it gives none.
    pattern : str
        ``files``: the file name of frame ``k`` is ``pattern.format(k)`` (for messages).
    raw16 : bool
        ``video``: a 16-bit grey stream, read without OpenCV's 8-bit conversion.
    codec : str
        ``video``: the FourCC, lower case.
    """

    sensor: str
    kind: str
    path: Path | None = None
    files: dict = field(default_factory=dict)
    count: int = 0
    fps: float | None = None
    pattern: str = ""
    raw16: bool = False
    codec: str = ""

    def has(self, frame: int) -> bool:
        """Whether this source holds frame number ``frame``."""
        if self.kind == "files":
            return frame in self.files
        return self.kind in ("video", "stack") and 0 <= frame < self.count

    def numbers(self) -> set:
        """The frame numbers this source holds."""
        if self.kind == "files":
            return set(self.files)
        return set(range(self.count)) if self.kind in ("video", "stack") else set()

    def missing(self, frame: int) -> str:
        """The problem text for a frame this source does not hold."""
        if self.kind == "files":
            name = self.pattern.format(frame) if self.pattern else f"{frame:06d}.png"
            return f"{self.path / name}: frame file missing"
        if self.kind in ("video", "stack"):
            what = "video" if self.kind == "video" else "multi-page TIFF"
            return f"{self.path}: no frame {frame} (the {what} has {self.count}, numbered 0..{self.count - 1})"
        if self.path is not None:
            return f"{self.path / f'{frame:06d}.png'}: frame file missing"
        return f"sensor {self.sensor}: no frames (no DIR, no --sensor {self.sensor}=PATH)"

    def describe(self) -> str:
        """One line: what the source is."""
        if self.kind == "files":
            return f"{self.path}: {len(self.files)} frame files"
        if self.kind == "video":
            rate = f" at {self.fps:g} fps" if self.fps else ""
            return f"{self.path}: video ({self.codec or '?'}), {self.count} frames{rate}"
        if self.kind == "stack":
            return f"{self.path}: multi-page TIFF, {self.count} frames"
        return f"sensor {self.sensor}: no frames"


@dataclass(frozen=True)
class FrameSet:
    """What a recording holds: frame numbers, where each sensor's frames are, windows, times, truth.

    root : Path or None
        DIR (None when every sensor was given by path).
    frames : (n,) int ndarray
        Frame numbers, sorted: the union over the sensors (and ``dataset.json``'s count).
    paths : dict
        Sensor -> {frame: Path} of the sensors whose frames are files (empty for a video or a
        multi-page TIFF: see ``sources``).
    windows : dict
        Sensor -> :class:`~gridvision.rig.window.Window` the stored frames cover.
    t_s : (n,) float ndarray
        Time of each frame (s).
    truth_R : (n, 3, 3) ndarray or None
        ``R_stator_from_rotor`` per frame from ``DIR/truth.csv`` when it covers every frame.
    sources : dict
        Sensor -> :class:`SensorSource`.
    notes : tuple of str
        What a user should know about the run's input, once (lossy formats, assumed frame rate).
    source_frames, row_offsets : (n,) int ndarray or None
        Interlaced video (:mod:`gridvision.io.fields`): each entry is a field, ``frames`` holds
        the field numbers (2 f + k), ``t_s`` and ``truth_R`` are the fields', ``source_frames``
        the stored frame f each is read from and ``row_offsets`` its sensor-row parity (0 even
        rows, 1 odd rows).  None: each entry is a stored frame, one exposure.
    """

    root: Path | None
    frames: np.ndarray
    paths: dict
    windows: dict
    t_s: np.ndarray
    truth_R: np.ndarray | None
    sources: dict = field(default_factory=dict)
    notes: tuple = ()
    source_frames: np.ndarray | None = None
    row_offsets: np.ndarray | None = None


# --------------------------------------------------------------------------- frame numbers from names


def frame_numbers(names: list[str], where: str = "") -> tuple[dict, str, list, str]:
    """Frame numbers from file names (rules in the module docstring).

    Parameters
    ----------
    names : list of str
        File names (with their extensions).
    where : str
        The folder, for errors and notes.

    Returns
    -------
    numbers : dict
        File name -> frame number (names without digits left out).
    pattern : str
        ``pattern.format(k)`` is the name frame ``k`` would have.
    skipped : list of str
        Names without digits.
    note : str
        Non-empty when several digit runs change and the last was taken.

    Raises ValueError for names of different patterns, for two names of the same number and for
    a number beyond 2**31 - 1.
    """
    groups: dict = {}
    skipped = []
    for name in names:
        p = Path(name)
        parts = re.split(r"(\d+)", p.stem)
        if len(parts) == 1:
            skipped.append(name)
            continue
        template = tuple(parts[0::2])
        groups.setdefault(template, []).append((name, parts[1::2], p.suffix))
    if not groups:
        return {}, "", skipped, ""
    if len(groups) > 1:
        (t1, g1), (t2, g2) = sorted(groups.items(), key=lambda kv: -len(kv[1]))[:2]
        raise ValueError(
            f"{where}: file names of {len(groups)} patterns: {g1[0][0]} ({len(g1)} files) and "
            f"{g2[0][0]} ({len(g2)}); a sensor's folder holds one numbered sequence"
        )
    ((template, items),) = groups.items()
    runs = [r for _, r, _ in items]
    k = len(runs[0])
    changing = [j for j in range(k) if len({int(r[j]) for r in runs}) > 1]
    pick = changing[-1] if changing else k - 1
    note = ""
    if len(changing) > 1:
        note = (
            f"{where}: {len(changing)} runs of digits change between the file names (e.g. {items[0][0]}); "
            f"the frame number is the last of them"
        )
    numbers, first = {}, {}
    for name, r, _ in items:
        n = int(r[pick])
        if n > _MAX_FRAME:
            raise ValueError(
                f"{Path(where) / name}: frame number {n} is too large (frames are numbered 0 .. {_MAX_FRAME})"
            )
        if n in first:
            a, b = sorted((first[n], name))
            raise ValueError(
                f"{where}: {a} and {b} are both frame {n} (the frame number is the "
                f"{'changing' if changing else 'last'} run of digits in the name)"
            )
        first[n] = name
        numbers[name] = n
    widths = {len(r[pick]) for r in runs}
    spec = f"{{:0{widths.pop()}d}}" if len(widths) == 1 else "{}"
    exts = [e for _, _, e in items]
    ext = max(set(exts), key=exts.count)
    esc = [t.replace("{", "{{").replace("}", "}}") for t in template]
    pieces = []
    for j, t in enumerate(esc):
        pieces.append(t)
        if j < k:
            pieces.append(spec if j == pick else runs[0][j].replace("{", "{{"))
    return numbers, "".join(pieces) + ext, skipped, note


# --------------------------------------------------------------------------- finding the sources


def _open_capture(path: Path, raw: bool):
    """A capture of ``path``: OpenCV's 8-bit BGR conversion, or (``raw``) the decoded frame as it
    is (for 16-bit grey streams; OpenCV's warning that this is untested for other formats is
    silenced)."""
    import cv2

    log = cv2.utils.logging
    old = log.getLogLevel()
    if raw:
        log.setLogLevel(log.LOG_LEVEL_ERROR)
    try:
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0 if raw else 1])
    finally:
        log.setLogLevel(old)
    if not cap.isOpened():
        cap.release()
        raise ValueError(
            f"{path}: cannot be opened as a video (OpenCV's FFmpeg backend does not read it); "
            f"a sensor's path is a folder of frame files, a video or a multi-page TIFF"
        )
    return cap


def _fourcc(value: float) -> bytes:
    v = int(value)
    return v.to_bytes(4, "little") if 0 < v < 2**32 else b""


def _numbering_gaps(found: set, sources: dict, n_meta: int) -> set:
    """Frame numbers missing from every sensor's numbered folder (issue 19): without
    ``dataset.json`` nothing else says the frame existed, so a number between the first and the
    last that no folder holds becomes its own row (``bad-image``, the file named missing).  Only
    for folders of files numbered in steps of one (a folder of every other frame has no gaps), and
    only while at most as many are missing as are found (not a numbering by timestamp)."""
    if n_meta or not found or any(s.kind != "files" for s in sources.values() if s.kind != "none"):
        return set()
    nums = np.array(sorted(found), dtype=np.int64)
    gaps = int(nums[-1] - nums[0] + 1) - len(nums)
    if gaps <= 0 or gaps > len(nums) or int(np.gcd.reduce(np.diff(nums))) != 1:
        return set()
    return set(range(int(nums[0]), int(nums[-1]) + 1)) - found


def _video_source(name: str, path: Path) -> SensorSource:
    import cv2

    cap = _open_capture(path, raw=False)
    codec = _fourcc(cap.get(cv2.CAP_PROP_FOURCC)).decode("latin-1").strip("\0 ").lower()
    fps = float(cap.get(cv2.CAP_PROP_FPS))
    pix = _fourcc(cap.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT))
    # FFmpeg's grey formats deeper than 8 bits: 'Y1', 0, bits (gray16le: Y1 0 16)
    raw16 = len(pix) == 4 and pix[:2] == b"Y1" and pix[3] > 8
    if raw16:
        cap.release()
        cap = _open_capture(path, raw=True)
    try:
        ok, first = cap.read()
        if not ok or first is None:
            raise ValueError(f"{path}: a video with no readable frame")
        count = 1
        while cap.grab():
            count += 1
    finally:
        cap.release()
    return SensorSource(
        name,
        "video",
        path,
        count=count,
        fps=fps if math.isfinite(fps) and fps > 0 else None,
        raw16=raw16 and first.ndim == 2 and first.dtype == np.uint16,
        codec=codec,
    )


def _tiff_pages(path: Path) -> int:
    import tifffile

    try:
        with tifffile.TiffFile(path) as tf:
            return len(tf.pages)
    except (tifffile.TiffFileError, OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable TIFF ({exc})") from None


def _folder_source(name: str, folder: Path, notes: list) -> SensorSource:
    names = sorted(
        p.name
        for p in folder.iterdir()
        if not p.name.startswith(".") and p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()
    )
    numbers, pattern, skipped, note = frame_numbers(names, str(folder))
    if skipped:
        notes.append(
            f"{folder}: {len(skipped)} image file(s) without a frame number in the name skipped (e.g. {skipped[0]})"
        )
    if note:
        notes.append(note)
    files = {n: folder / f for f, n in numbers.items()}
    return SensorSource(name, "files", folder, files=dict(sorted(files.items())), pattern=pattern)


def _file_source(name: str, path: Path) -> SensorSource:
    ext = path.suffix.lower()
    if ext in STACK_EXTENSIONS:
        return SensorSource(name, "stack", path, count=_tiff_pages(path))
    if ext in IMAGE_EXTENSIONS:
        raise ValueError(
            f"{path}: a single image; a sensor's path is a folder of frame files, a video or a multi-page TIFF"
        )
    return _video_source(name, path)


def _source(name: str, root: Path | None, given: str | Path | None, notes: list) -> SensorSource:
    if given is not None:
        p = Path(given)
        if not p.is_absolute() and root is not None:
            p = root / p
        if not p.exists():
            where = (
                f" (a relative path is taken from DIR, {root})"
                if root is not None and not Path(given).is_absolute()
                else ""
            )
            raise FileNotFoundError(f"sensor {name}: {p}: no such file or folder{where}")
        return _folder_source(name, p, notes) if p.is_dir() else _file_source(name, p)
    if root is None:
        return SensorSource(name, "none", None)
    folder = root / name
    files = sorted(
        p
        for p in root.iterdir()
        if p.is_file() and p.stem == name and p.suffix.lower() in VIDEO_EXTENSIONS + STACK_EXTENSIONS
    )
    if folder.is_dir() and files or len(files) > 1:
        both = ([folder] if folder.is_dir() else []) + files
        raise ValueError(
            f"{root}: sensor {name} has {len(both)} sources ({', '.join(p.name for p in both)}); "
            f"choose one with --sensor {name}=PATH"
        )
    if folder.is_dir():
        return _folder_source(name, folder, notes)
    if files:
        return _file_source(name, files[0])
    return SensorSource(name, "none", folder)


# --------------------------------------------------------------------------- reading


class _Video:
    """One sensor's video, read forward; reopened to go back."""

    def __init__(self, src: SensorSource):
        self.src, self.cap, self.pos = src, None, 0

    def read(self, k: int) -> np.ndarray:
        if self.cap is None or k < self.pos:
            self.close()
            self.cap, self.pos = _open_capture(self.src.path, self.src.raw16), 0
        while self.pos < k:
            if not self.cap.grab():
                raise gio.FrameError(
                    f"{self.src.path}: frame {k} could not be decoded (the video ended at frame {self.pos})"
                )
            self.pos += 1
        ok, img = self.cap.read()
        if not ok or img is None:
            self.close()
            raise gio.FrameError(f"{self.src.path}: frame {k} could not be decoded")
        self.pos += 1
        if (
            img.ndim == 3
            and img.shape[2] >= 3
            and np.array_equal(img[..., 0], img[..., 1])
            and np.array_equal(img[..., 0], img[..., 2])
        ):
            img = img[..., 0]  # a grey stream through OpenCV's BGR conversion
        return img

    def close(self):
        if self.cap is not None:
            self.cap.release()
            self.cap = None


class _Stack:
    """One sensor's multi-page TIFF, kept open."""

    def __init__(self, src: SensorSource):
        self.src, self.tf = src, None

    def read(self, k: int) -> np.ndarray:
        import tifffile

        try:
            if self.tf is None:
                self.tf = tifffile.TiffFile(self.src.path)
            img = self.tf.pages[k].asarray()
        except (tifffile.TiffFileError, OSError, ValueError, IndexError) as exc:
            raise gio.FrameError(f"{self.src.path}: page {k} not readable ({exc})") from None
        if img.ndim == 3 and img.shape[0] in (3, 4) and img.shape[2] not in (3, 4):
            img = np.moveaxis(img, 0, -1)  # planar colour
        return img

    def close(self):
        if self.tf is not None:
            self.tf.close()
            self.tf = None


class FrameReader:
    """Reads a :class:`FrameSet`'s frames, each sensor's video or TIFF opened on first use and
    kept open (one reader per process; use it as a context manager, or :meth:`close` it).

    Reading frames in increasing order is sequential; going back reopens a video.
    """

    def __init__(self, fs: FrameSet, rig: Rig):
        self.fs, self.rig = fs, rig
        self.sources = fs.sources or {
            c.name: SensorSource(c.name, "files", (fs.root or Path(".")) / c.name, files=dict(fs.paths.get(c.name, {})))
            for c in rig.cameras
        }
        self._open: dict = {}
        self._hints: dict = {}

    def _decode(self, sensor: str, frame: int) -> tuple[np.ndarray, str, str]:
        """The stored image as decoded, what it is (for messages), its channel order."""
        src = self.sources[sensor]
        if not src.has(frame):
            raise gio.FrameError(src.missing(frame))
        if src.kind == "files":
            import cv2

            p = src.files[frame]
            if not p.is_file():
                raise gio.FrameError(f"{p}: frame file missing" if not p.exists() else f"{p}: not a file")
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise gio.FrameError(f"{p}: not a readable image")
            return img, str(p), "bgr"
        r = self._open.get(sensor)
        if r is None:
            r = self._open[sensor] = _Video(src) if src.kind == "video" else _Stack(src)
        what = "frame" if src.kind == "video" else "page"
        return r.read(frame), f"{src.path}: {what} {frame}", "bgr" if src.kind == "video" else "rgb"

    def _hint(self, sensor: str) -> str:
        if sensor not in self._hints:
            self._hints[sensor] = self._make_hint(sensor)
        return self._hints[sensor]

    def _make_hint(self, sensor: str) -> str:
        cam = self.rig.camera(sensor)
        w = self.fs.windows[sensor]
        if w == Window.full(cam.width_px, cam.height_px):
            return (
                f"; the {cam.width_px} x {cam.height_px} sensor {sensor}'s frames that hold only a readout "
                f"window need --window {sensor}=n-m:j-k (rows n..m, columns j..k)"
            )
        return f"; that is the size of {sensor}'s readout window {w} (from --window or dataset.json)"

    def image(self, sensor: str, frame: int, notes: list | None = None) -> np.ndarray:
        """Sensor ``sensor``'s frame ``frame``: grey, at the rig's bit depth, of its window's
        size (:func:`gridvision.io.frame_from_array`); :class:`gridvision.io.FrameError` names
        the file (and frame) and the fault; conversions are described in ``notes``."""
        img, where, order = self._decode(sensor, frame)
        cam = self.rig.camera(sensor)
        return gio.frame_from_array(
            img, where, self.fs.windows[sensor].shape, cam.spec.bit_depth, notes, order=order, hint=self._hint(sensor)
        )

    def check_first_frames(self) -> None:
        """Read each sensor's first frame and refuse (:class:`gridvision.io.FrameError`) one whose
        size is not its window's, or a multi-page TIFF in a folder of frames; a first frame that
        cannot be read is left to be reported with its frame."""
        for sensor, src in self.sources.items():
            nums = sorted(src.numbers())
            if not nums:
                continue
            try:
                img, where, _ = self._decode(sensor, nums[0])
            except gio.FrameError:
                continue
            if src.kind == "files" and src.files[nums[0]].suffix.lower() in STACK_EXTENSIONS:
                pages = _tiff_pages(src.files[nums[0]])
                if pages > 1:
                    raise gio.FrameError(
                        f"{where}: a TIFF of {pages} pages in a folder of frames; give a "
                        f"multi-page TIFF as the sensor's path (--sensor {sensor}=FILE)"
                    )
            shape = self.fs.windows[sensor].shape
            if img.shape[:2] != shape:
                odd = ""
                if src.kind == "video" and any(e % 2 == 1 and g == e - 1 for g, e in zip(img.shape[:2], shape)):
                    odd = (
                        "; OpenCV's video writer drops the last row or column of an odd-sized frame, so such a "
                        "video holds rows or columns 0..size-2: --window says which"
                    )
                raise gio.FrameError(
                    f"{where}: expected {shape[1]} x {shape[0]} pixels (w x h), got "
                    f"{img.shape[1]} x {img.shape[0]}{self._hint(sensor)}{odd}"
                )

    def close(self) -> None:
        """Close every open video and TIFF."""
        for r in self._open.values():
            r.close()
        self._open.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def iter_frames(rig: Rig, fs: FrameSet, lo: int = 0, hi: int | None = None):
    """The frames ``fs.frames[lo:hi]`` as :class:`gridvision.io.Frame`, in order: each
    sensor's image with the window it covers; a missing or unreadable frame of a sensor is a
    problem naming its file (the frame keeps the other sensors)."""
    from .fields import split_field
    from .frames import Frame

    fields = fs.source_frames is not None
    last: tuple = (None, None)  # (stored frame, (images, problems)): a frame's two fields read it once
    with FrameReader(fs, rig) as reader:
        for i in range(lo, len(fs.frames) if hi is None else hi):
            f = int(fs.source_frames[i]) if fields else int(fs.frames[i])
            if last[0] == f:
                images, problems = last[1]
            else:
                images, problems = {}, []
                for cam in rig.cameras:
                    try:
                        # a frame of another depth is brought to the rig's, a colour frame to grey;
                        # either is noted, with the path
                        img = reader.image(cam.name, f, notes=problems)
                    except gio.FrameError as exc:
                        problems.append(str(exc))
                        continue
                    images[cam.name] = (img, fs.windows[cam.name])
                last = (f, (images, problems))
            if fields:
                off = int(fs.row_offsets[i])
                images = {n: (split_field(img, w, off), w) for n, (img, w) in images.items()}
                yield Frame(int(fs.frames[i]), float(fs.t_s[i]), images, tuple(problems))
            else:
                yield Frame(f, float(fs.t_s[i]), images, tuple(problems))


# --------------------------------------------------------------------------- the frame set


def _windows(rig: Rig, root: Path | None, meta: dict, windows: dict | None) -> dict:
    out = {c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras}
    for i, s in enumerate(meta.get("sensors", [])):
        # a sensor entry without a window stands for the full frame
        if s["name"] in out and "window" in s:
            cam = rig.camera(s["name"])
            out[s["name"]] = Window.parse(s["window"]).check_fits(
                cam.width_px, cam.height_px, f"{root / 'dataset.json'}: sensors[{i}].window"
            )
    for name, w in (windows or {}).items():
        if name not in out:
            raise ValueError(
                f"--window {name}=...: the rig {rig.name} has no sensor {name!r} (sensors: {', '.join(out)})"
            )
        w = Window.parse(w) if isinstance(w, str) else w
        cam = rig.camera(name)
        out[name] = w.check_fits(cam.width_px, cam.height_px, f"--window {name}={w}:")
    return out


def _times(
    rig_frames: np.ndarray, root: Path | None, meta: dict, sources: dict, fps: float | None, timestamps_csv, notes: list
) -> tuple[np.ndarray, np.ndarray | None]:
    truth_R, t = None, None
    if root is not None and (root / "truth.csv").exists():
        f_idx, t_all, R_all = gio.read_truth(root / "truth.csv")
        lut = {int(f): i for i, f in enumerate(f_idx)}
        if all(int(f) in lut for f in rig_frames):
            sel = [lut[int(f)] for f in rig_frames]
            t, truth_R = t_all[sel], R_all[sel]
    if timestamps_csv is not None:
        f_idx, t_all = gio.read_timestamps(timestamps_csv)
        lut = {int(f): i for i, f in enumerate(f_idx)}
        missing = [int(f) for f in rig_frames if int(f) not in lut]
        if missing:
            raise ValueError(
                f"{timestamps_csv}: no row for frame {missing[0]} ({len(missing)} of the "
                f"{len(rig_frames)} frames have none); every frame needs a time"
            )
        return t_all[[lut[int(f)] for f in rig_frames]], truth_R
    if t is not None:
        return t, truth_R
    rate = fps or meta.get("frame_rate_hz")
    if rate is None:
        vids = [s for s in sources.values() if s.kind == "video" and s.fps]
        if vids:
            rates = {s.fps for s in vids}
            if max(rates) - min(rates) > 1e-6 * max(rates):
                raise ValueError(
                    "the videos' frame rates differ ("
                    + ", ".join(f"{s.path}: {s.fps:g} fps" for s in vids)
                    + "); give --fps or --timestamps"
                )
            rate = vids[0].fps
    if rate is None:
        rate = DEFAULT_FPS
        notes.append(
            f"no frame rate known (no truth.csv, dataset.json, video rate, --fps or --timestamps): "
            f"frames are taken {DEFAULT_FPS:g} per second"
        )
    return rig_frames / float(rate), truth_R


def open_frames(
    root: str | Path | None,
    rig: Rig,
    *,
    sensor_paths: dict | None = None,
    fps: float | None = None,
    timestamps_csv: str | Path | None = None,
    windows: dict | None = None,
    check: bool = True,
) -> FrameSet:
    """What a recording holds (:class:`FrameSet`): find each sensor's frames, their times and
    windows (every rule in the module docstring).

    Parameters
    ----------
    root : str, Path or None
        DIR: sensor folders or videos by sensor name, ``dataset.json``, ``truth.csv``; None when
        ``sensor_paths`` names the sources.
    rig : Rig
    sensor_paths : dict, optional
        Sensor name -> folder, video or multi-page TIFF (relative: from ``root``).
    fps : float, optional
        Frame rate (Hz, > 0) when neither ``timestamps_csv`` nor ``truth.csv`` gives times.
    timestamps_csv : str or Path, optional
        CSV with columns ``frame,t_s`` (s); not together with ``fps``.
    windows : dict, optional
        Sensor name -> :class:`~gridvision.rig.window.Window` (or ``"n-m:j-k"``) the stored frames hold.
    check : bool
        Read each sensor's first frame and refuse a wrong size (:meth:`FrameReader.check_first_frames`).

    Raises FileNotFoundError (no DIR, a path that does not exist, no frames at all) or
    ValueError (an unknown sensor, a video that cannot be opened, bad names, a bad
    ``dataset.json``, ``truth.csv`` or timestamps file, naming the file and the key or row;
    :class:`gridvision.io.FrameError` for a first frame of the wrong size).
    """
    from ..core.resources import check_memory

    root = Path(root) if root is not None else None
    if root is not None and not root.is_dir():
        raise FileNotFoundError(f"{root}: not a folder")
    if fps is not None and (not math.isfinite(fps) or fps <= 0):
        raise ValueError(f"frame rate {float(fps):g}: expected a finite number of frames per second > 0")
    if fps is not None and timestamps_csv is not None:
        raise ValueError("--fps and --timestamps both give the frames' times; give one")
    names = [c.name for c in rig.cameras]
    for name in sensor_paths or {}:
        if name not in names:
            raise ValueError(
                f"--sensor {name}=...: the rig {rig.name} has no sensor {name!r} (sensors: {', '.join(names)})"
            )
    if root is None and not sensor_paths:
        raise ValueError("no frames given: name a folder DIR or map sensors with --sensor NAME=PATH")
    meta = gio.read_dataset_meta(root) if root is not None and (root / "dataset.json").exists() else {}
    win = _windows(rig, root, meta, windows)
    notes: list = []
    sources = {n: _source(n, root, (sensor_paths or {}).get(n), notes) for n in names}
    found = set().union(*[s.numbers() for s in sources.values()])
    if not found:
        where = root if root is not None else "--sensor"
        raise FileNotFoundError(
            f"{where}: no frames found (for each sensor of the rig, {', '.join(names)}: a folder DIR/<sensor>/ of "
            f"numbered frame files {' '.join(IMAGE_EXTENSIONS)}, a video DIR/<sensor>.avi|.mkv|.mp4|..., a "
            f"multi-page DIR/<sensor>.tif, or --sensor NAME=PATH)"
        )
    jpeg = {s.path: sum(p.suffix.lower() in _LOSSY_EXTENSIONS for p in s.files.values()) for s in sources.values()}
    jpeg = {k: v for k, v in jpeg.items() if v}
    if jpeg:
        notes.append(
            "JPEG frames (" + ", ".join(f"{v} in {k}" for k, v in jpeg.items()) + "): JPEG is lossy, its "
            "8 x 8 block artefacts move grid edges by a fraction of a pixel (PNG, TIFF, BMP or a lossless "
            "video keep the frames as taken)"
        )
    starts = {n: min(s.numbers()) for n, s in sources.items() if s.numbers()}
    if len(set(starts.values())) > 1:
        notes.append(
            "the sensors' frames start at different numbers ("
            + ", ".join(f"{n} at {k}" for n, k in starts.items())
            + "); frames are paired by number"
        )
    for s in sources.values():
        if s.kind == "none" and root is None:
            notes.append(f"sensor {s.sensor}: no frames (no --sensor {s.sensor}=PATH); the other sensors carry on")
        if s.kind == "video" and s.codec not in LOSSLESS_CODECS:
            notes.append(
                f"{s.path}: codec {s.codec or 'unknown'!r} is not known to be lossless: compression "
                f"artefacts move grid edges (FFV1 or PNG in .avi/.mkv keep the frames as taken)"
            )
        elif s.kind == "video" and not s.raw16 and rig.camera(s.sensor).spec.bit_depth > 8:
            notes.append(
                f"{s.path}: an 8-bit video for the {rig.camera(s.sensor).spec.bit_depth}-bit sensor "
                f"{s.sensor}: its frames are shifted left to the sensor's depth"
            )
    # frames the dataset says it has count even when every sensor's file is gone
    n_meta = int(meta.get("frames", 0))
    check_memory(n_meta * 512, f"{root / 'dataset.json'}: frames = {n_meta}" if root else "frames")
    found = found | _numbering_gaps(found, sources, n_meta)
    frames = np.array(sorted(found | set(range(n_meta))), dtype=np.int64)
    t, truth_R = _times(frames, root, meta, sources, fps, timestamps_csv, notes)
    paths = {n: dict(s.files) for n, s in sources.items()}
    fs = FrameSet(root, frames, paths, win, t, truth_R, sources, tuple(notes))
    if check:
        with FrameReader(fs, rig) as reader:
            reader.check_first_frames()
    return _fields_of(fs, rig)


def _fields_of(fs: FrameSet, rig: Rig) -> FrameSet:
    """``fs`` split into fields when the rig's sensors are interlaced (:mod:`gridvision.io.fields`),
    else ``fs`` itself.  The fields' times and truth come from ``truth.csv`` when it has a row for
    every field number, else from the frames' times plus the field interval (no truth)."""
    import dataclasses

    from .fields import ONE_EXPOSURE_MODES, field_numbers, interlaced_mode

    mode, interval = interlaced_mode(rig)
    if mode in ONE_EXPOSURE_MODES:
        return fs
    numbers, src, offsets, t = field_numbers(fs.frames, fs.t_s, mode, interval)
    truth_R, notes = None, list(fs.notes)
    if fs.root is not None and (fs.root / "truth.csv").exists():
        f_idx, t_all, R_all = gio.read_truth(fs.root / "truth.csv")
        lut = {int(f): i for i, f in enumerate(f_idx)}
        if all(int(f) in lut for f in numbers):
            sel = [lut[int(f)] for f in numbers]
            t, truth_R = t_all[sel], R_all[sel]
        else:
            notes.append(
                f"{fs.root / 'truth.csv'}: no row for every field number (2 x frame + field, 0..{int(numbers[-1])}): "
                f"the fields have no truth (--init truth needs one)"
            )
    dt = float(np.median(t[1::2] - t[0::2])) if len(t) > 1 else 0.0
    notes.append(
        f"interlaced video ({mode}): {len(fs.frames)} frames split into {len(numbers)} fields "
        f"{1e3 * dt:.3f} ms apart, each tracked at its own time (rows are fields: frame = 2 x stored frame + field)"
    )
    return dataclasses.replace(
        fs, frames=numbers, t_s=t, truth_R=truth_R, notes=tuple(notes), source_frames=src, row_offsets=offsets
    )


def absolute_frame_set(fs: FrameSet) -> FrameSet:
    """``fs`` with every path made absolute against this process's working directory: what a
    worker of a cluster is sent (it runs in a directory of its own, where a relative path names
    another file or none; issue 21)."""
    import dataclasses

    def ab(p):
        return None if p is None else Path(p).absolute()

    sources = {
        n: dataclasses.replace(s, path=ab(s.path), files={k: ab(v) for k, v in s.files.items()})
        for n, s in fs.sources.items()
    }
    paths = {n: {k: ab(v) for k, v in d.items()} for n, d in fs.paths.items()}
    return dataclasses.replace(fs, root=ab(fs.root), paths=paths, sources=sources)
