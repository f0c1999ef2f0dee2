"""Files: dataset layout, truth tables, frames, atomic writes.

Dataset layout (``docs/schema.md`` documents every column and field)::

    DIR/dataset.json          format version, rig name, backend, sensors, windows, frame count
    DIR/rig.toml              the resolved rig (loads back with ``load_rig``)
    DIR/truth.csv             one row per frame: time and orientation in every convention
    DIR/<sensor>/<frame:06d>.png   8-bit PNG, or 16-bit PNG of raw DN for deeper sensors
    DIR/schema.md             the schema document

Frames from other cameras (other names, formats, videos) are found by :mod:`gridvision.io.sources`;
this module reads one image (:func:`read_frame`, :func:`frame_from_array`) and brings it to grey
at the rig's bit depth.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from io import StringIO as io_StringIO
from pathlib import Path

import numpy as np

from ..core import conventions as cv
from ..core.resources import dir_mode, file_mode

__all__ = [
    "TRUTH_COLUMNS",
    "DATASET_FORMAT",
    "atomic_write_text",
    "truth_rows",
    "write_truth",
    "read_truth",
    "write_frame",
    "read_frame",
    "frame_from_array",
    "to_bit_depth",
    "FrameError",
    "CHANNEL_SHIFT_MARGIN",
    "read_timestamps",
    "staged_directory",
    "read_dataset_meta",
    "check_output_file",
    "check_output_dir",
]

DATASET_FORMAT = "gridvision-dataset/1"

TRUTH_COLUMNS = (
    "frame",
    "t_s",
    "qw",
    "qx",
    "qy",
    "qz",
    "A_deg",
    "Phi_deg",
    "Theta_deg",
    "spin_deg",
    "phi_x_deg",
    "phi_y_deg",
    "phi_z_deg",
    "alpha_deg",
    "gamma_deg",
    "label",
)


class FrameError(ValueError):
    """A frame file that is missing, unreadable or of the wrong size; names the path."""


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and ``os.replace``:
    readers see the old file or the whole new one, never a part.  The file gets the mode a
    plain ``open`` would give it (0o666 minus the user's umask), not ``mkstemp``'s 0o600."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _check_field_count(path, line: int, r: dict) -> None:
    """A csv.DictReader row with more or fewer fields than the header is refused, naming the row."""
    if None in r:
        raise ValueError(f"{path}: row {line}: {len(r) - 1 + len(r[None])} fields, the header has {len(r) - 1}")
    if any(v is None for v in r.values()):
        raise ValueError(
            f"{path}: row {line}: {sum(v is not None for v in r.values())} fields, the header has {len(r)}"
        )


def truth_rows(t_s: np.ndarray, R_stator_from_rotor: np.ndarray, labels=()) -> list[dict]:
    """Truth table rows: quaternion (w, x, y, z) of R_stator_from_rotor, patent and paper angles
    in degrees (conventions in ``gridvision.core.conventions``)."""
    # round then add 0.0 so that tiny negatives do not print as "-0.000000000"
    q = np.round(cv.quat_wxyz_from_matrix(R_stator_from_rotor), 12) + 0.0
    pat = np.round(np.rad2deg(cv.patent_angles_from_matrix(R_stator_from_rotor)), 9) + 0.0
    pap = np.round(np.rad2deg(cv.paper_angles_from_matrix(R_stator_from_rotor)), 9) + 0.0
    rows = []
    for i in range(len(t_s)):
        rows.append(
            {
                "frame": i,
                "t_s": f"{t_s[i]:.9g}",
                **{k: f"{q[i, j]:.12f}" for j, k in enumerate(("qw", "qx", "qy", "qz"))},
                **{k: f"{pat[i, j]:.9f}" for j, k in enumerate(("A_deg", "Phi_deg", "Theta_deg", "spin_deg"))},
                **{
                    k: f"{pap[i, j]:.9f}"
                    for j, k in enumerate(("phi_x_deg", "phi_y_deg", "phi_z_deg", "alpha_deg", "gamma_deg"))
                },
                "label": labels[i] if len(labels) else "",
            }
        )
    return rows


def csv_text(rows: list[dict], columns) -> str:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def write_truth(path: str | Path, t_s, R_stator_from_rotor, labels=()) -> None:
    """Write a truth CSV (``TRUTH_COLUMNS``) of poses ``(n, 3, 3)`` at times ``(n,)`` s, atomically."""
    atomic_write_text(path, csv_text(truth_rows(t_s, R_stator_from_rotor, labels), TRUTH_COLUMNS))


def read_truth(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a truth CSV -> (frame ``(n,)`` int, t_s ``(n,)``, R_stator_from_rotor ``(n, 3, 3)``).

    Errors name the file and the line: a missing column, a row with more or fewer fields than
    the header, a value that is not a number, a non-finite time or quaternion, times that do not
    increase strictly, a zero quaternion or one whose norm is more than
    ``QUAT_NORM_TOLERANCE`` (5 %) from 1 (nearer ones are normalised).
    """
    from ..core.config import check_quaternions, read_text_file

    path = Path(path)
    text = read_text_file(path, "truth file")
    rows = list(csv.DictReader(io_StringIO(text)))
    if not rows:
        raise ValueError(f"{path}: no rows")
    missing = [c for c in ("frame", "t_s", "qw", "qx", "qy", "qz") if c not in rows[0]]
    if missing:
        raise ValueError(f"{path}: missing column {missing[0]!r}")
    frame = np.empty(len(rows), np.int64)
    t = np.empty(len(rows))
    q = np.empty((len(rows), 4))
    for i, r in enumerate(rows):
        line = i + 2
        _check_field_count(path, line, r)
        try:
            frame[i] = int(r["frame"])
            t[i] = float(r["t_s"])
            q[i] = [float(r[k]) for k in ("qw", "qx", "qy", "qz")]
        except ValueError as exc:
            raise ValueError(f"{path}: row {line}: {exc}") from None
        if not np.isfinite(t[i]):
            raise ValueError(f"{path}: row {line}: t_s = {r['t_s']!r} is not finite")
    check_quaternions(q, lambda i: f"{path}: row {i + 2}")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        raise ValueError(f"{path}: row {i + 2}: t_s = {t[i]:.9g} after {t[i - 1]:.9g}; times must increase strictly")
    return frame, t, cv.matrix_from_quat_wxyz(q)


def frame_path(root: str | Path, sensor: str, frame: int, ext: str = ".png") -> Path:
    return Path(root) / sensor / f"{frame:06d}{ext}"


def write_frame(path: str | Path, image: np.ndarray) -> None:
    """Write an 8-bit or 16-bit single-channel PNG/TIFF (lossless)."""
    import cv2

    if image.dtype not in (np.uint8, np.uint16) or image.ndim != 2:
        raise ValueError(f"{path}: frames are 2-D uint8 or uint16, got {image.dtype} {image.shape}")
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: could not write image")


#: a colour frame is refused as misregistered when shifting its red or blue channel by one pixel
#: (any of the 8 neighbours) against the green one raises their correlation by more than this
#: above the unshifted correlation: the channels then show the grid displaced by half a pixel or
#: more, which no grey conversion can undo.  White balance (gain, offset per channel), sensor
#: noise (uncorrelated between the photosites of a Bayer mosaic, so it lowers every shift's
#: correlation alike) and demosaicing leave the unshifted correlation the largest; a 1 px shift
#: of one channel of the default grid raises it by about 0.25, noise moves it by < 0.01
CHANNEL_SHIFT_MARGIN = 0.01

#: the central part of a colour frame the channel test looks at (rows, columns at most)
_CHANNEL_TEST_SIZE = 512


def _check_channels_agree(img: np.ndarray, where: str) -> None:
    """Refuse a colour frame whose red or blue channel is displaced against the green one by
    about a pixel or more (see :data:`CHANNEL_SHIFT_MARGIN`); ``img`` is ``(h, w, 3)`` with green
    in the middle (BGR or RGB)."""
    h, w = img.shape[:2]
    r0, c0 = max(0, (h - _CHANNEL_TEST_SIZE) // 2), max(0, (w - _CHANNEL_TEST_SIZE) // 2)
    x = img[r0 : r0 + _CHANNEL_TEST_SIZE, c0 : c0 + _CHANNEL_TEST_SIZE, :3].astype(np.float64)
    if x.shape[0] < 3 or x.shape[1] < 3:
        return
    g = x[1:-1, 1:-1, 1]
    g = g - g.mean()
    gn = float(np.sqrt((g * g).sum()))
    if gn < 1e-9 * max(1.0, float(np.abs(x).max())):
        return  # a flat channel: nothing to compare (the judge sees a frame with no lines)
    for ch, name in ((0, "first"), (2, "third")):
        best, best_shift, corr0 = -2.0, (0, 0), None
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                c = x[1 + dy : x.shape[0] - 1 + dy, 1 + dx : x.shape[1] - 1 + dx, ch]
                c = c - c.mean()
                cn = float(np.sqrt((c * c).sum()))
                r = float((g * c).sum() / (gn * cn)) if cn > 0 else 0.0
                if (dy, dx) == (0, 0):
                    corr0 = r
                if r > best:
                    best, best_shift = r, (dy, dx)
        if best_shift != (0, 0) and best > corr0 + CHANNEL_SHIFT_MARGIN:
            raise FrameError(
                f"{where}: colour channels misregistered: the {name} channel matches the green one "
                f"best shifted by {best_shift[0]:+d} row(s), {best_shift[1]:+d} column(s) "
                f"(correlation {best:.3f} against {corr0:.3f} unshifted); a grey grid needs "
                f"registered channels -- convert the frame yourself if this is intended"
            )


def frame_from_array(
    img: np.ndarray,
    where: str,
    shape: tuple[int, int] | None = None,
    bit_depth: int | None = None,
    notes: list | None = None,
    *,
    order: str = "bgr",
    hint: str = "",
) -> np.ndarray:
    """A decoded image as a grey frame at the rig's bit depth; :class:`FrameError` names ``where``.

    Parameters
    ----------
    img : (h, w) or (h, w, 3 | 4) uint8 or uint16 ndarray
        As a decoder gave it; colour channels in ``order`` (``"bgr"``: OpenCV, ``"rgb"``:
        tifffile), a fourth channel is alpha and ignored.
    where : str
        What the image is (a path, or ``VIDEO: frame K``), for notes and errors.
    shape : (rows, columns), optional
        The size the frame must have (the readout window it covers); another size is refused
        with the size found, the size expected and ``hint`` appended.
    bit_depth : int, optional
        The rig's ADC resolution, 8 to 16: the frame is brought to it (rules in :func:`read_frame`).
    notes : list, optional
        Each conversion is described here, naming ``where``.

    A colour frame is converted to grey with ITU-R BT.601 weights (``cv2.cvtColor``), unless its
    channels are misregistered (:data:`CHANNEL_SHIFT_MARGIN`).
    """
    import cv2

    if img.ndim == 3:
        channels = img.shape[2]
        if channels not in (3, 4):
            raise FrameError(f"{where}: expected a grey or colour image, got {channels} channels")
        if img.dtype not in (np.uint8, np.uint16):
            raise FrameError(f"{where}: expected 8- or 16-bit pixels, got {img.dtype}")
        _check_channels_agree(img[..., :3], where)
        rgb = order == "rgb"
        conv = {
            3: cv2.COLOR_RGB2GRAY if rgb else cv2.COLOR_BGR2GRAY,
            4: cv2.COLOR_RGBA2GRAY if rgb else cv2.COLOR_BGRA2GRAY,
        }[channels]
        img = cv2.cvtColor(np.ascontiguousarray(img), conv)
        if notes is not None:
            notes.append(f"{where}: colour frame ({channels} channels) converted to grey")
    elif img.ndim != 2:
        raise FrameError(f"{where}: expected a 2-D grey or 3-D colour image, got shape {img.shape}")
    if img.dtype not in (np.uint8, np.uint16):
        raise FrameError(f"{where}: expected 8- or 16-bit pixels, got {img.dtype}")
    if shape is not None and img.shape != tuple(shape):
        raise FrameError(
            f"{where}: expected {shape[1]} x {shape[0]} pixels (w x h), got {img.shape[1]} x {img.shape[0]}{hint}"
        )
    if bit_depth is not None:
        before = img.dtype
        img, how = _to_bit_depth(img, bit_depth)
        if how and notes is not None:
            notes.append(
                f"{where}: {np.dtype(before).itemsize * 8}-bit frame brought to the sensor's {bit_depth} bits as {how}"
            )
    return img


def read_frame(
    path: str | Path,
    shape: tuple[int, int] | None = None,
    bit_depth: int | None = None,
    notes: list | None = None,
    *,
    hint: str = "",
) -> np.ndarray:
    """Read a grey 8/16-bit frame file (PNG, TIFF, JPEG, BMP: whatever ``cv2.imread`` reads;
    of a multi-page TIFF its first page); :class:`FrameError` names the path and the fault.

    A colour frame (3 or 4 channels) is converted to grey (``cv2.cvtColor``, ITU-R BT.601
    weights) unless its channels are misregistered (:data:`CHANNEL_SHIFT_MARGIN`).  A frame
    whose size is not ``shape`` (rows, columns) is refused, with ``hint`` appended.  With
    ``bit_depth`` (the rig's ADC resolution, 8 to 16 bits) the frame is brought to that depth
    (uint8 for 8 bit, else uint16 holding the raw DN), so the pixel values mean what the rig's
    sensor would output:

    * a 16-bit frame whose values all fit the bit depth holds raw DN (how gridvision writes
      frames deeper than 8 bits) and is kept as it is; so is every 16-bit frame of a 16-bit rig;
    * a 16-bit frame with larger values is taken as MSB-aligned data: shifted right by
      ``16 - bit_depth`` bits (a 16-bit PNG of an 8-bit sensor reads as ``value >> 8``, a
      12-bit camera's MSB-aligned 16-bit TIFF as ``value >> 4``);
    * an 8-bit frame given to a deeper rig is shifted left by ``bit_depth - 8`` bits.

    Each such conversion is described (naming the path) in ``notes`` when a list is given.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FrameError(f"{path}: frame file missing" if not path.exists() else f"{path}: not a file")
    try:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # pragma: no cover - OpenCV reports most faults by returning None
        raise FrameError(f"{path}: not a readable image ({exc})") from None
    if img is None:
        raise FrameError(f"{path}: not a readable image")
    return frame_from_array(img, str(path), shape, bit_depth, notes, hint=hint)


def to_bit_depth(img: np.ndarray, bit_depth: int) -> np.ndarray:
    """A uint8/uint16 frame at ``bit_depth`` bits (8 to 16; rules in :func:`read_frame`)."""
    return _to_bit_depth(img, bit_depth)[0]


def _to_bit_depth(img: np.ndarray, bit_depth: int) -> tuple[np.ndarray, str]:
    if isinstance(bit_depth, bool) or not isinstance(bit_depth, (int, np.integer)) or not 8 <= bit_depth <= 16:
        raise ValueError(f"bit depth {bit_depth}: expected a whole number of bits from 8 to 16")
    out_dtype = np.uint8 if bit_depth == 8 else np.uint16
    how = ""
    if img.dtype == np.uint16:
        if bit_depth < 16 and int(img.max(initial=0)) >= (1 << bit_depth):
            img = img >> np.uint16(16 - bit_depth)
            how = f"value >> {16 - bit_depth} (MSB-aligned 16-bit data)"
    elif bit_depth > 8:
        img = img.astype(np.uint16) << np.uint16(bit_depth - 8)
        how = f"value << {bit_depth - 8}"
    return img.astype(out_dtype, copy=False), how


def read_timestamps(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a timestamps CSV -> (frame ``(n,)`` int, t_s ``(n,)`` s), sorted by frame.

    Columns by header name: ``frame`` (the frame number, as the file names or the video's
    position give it) and ``t_s`` (seconds); other columns are ignored, so a ``truth.csv``
    serves.  Errors name the file and the line: a missing column, a row with more or fewer
    fields than the header, a value that is not a number, a negative frame, a frame given
    twice, a non-finite time, times that do not increase strictly with the frame number.
    """
    from ..core.config import read_text_file

    path = Path(path)
    text = read_text_file(path, "timestamps file")
    reader = csv.DictReader(io_StringIO(text))
    rows = list(reader)
    header = reader.fieldnames or []
    missing = [c for c in ("frame", "t_s") if c not in header]
    if missing:
        raise ValueError(
            f"{path}: missing column {missing[0]!r} (a timestamps file has a header with columns frame,t_s)"
        )
    if not rows:
        raise ValueError(f"{path}: no rows")
    frame = np.empty(len(rows), np.int64)
    t = np.empty(len(rows))
    line_of = {}
    for i, r in enumerate(rows):
        line = i + 2
        _check_field_count(path, line, r)
        try:
            frame[i] = int(r["frame"])
        except ValueError:
            raise ValueError(f"{path}: row {line}: frame = {r['frame']!r} is not a whole number") from None
        try:
            t[i] = float(r["t_s"])
        except ValueError:
            raise ValueError(f"{path}: row {line}: t_s = {r['t_s']!r} is not a number") from None
        if frame[i] < 0:
            raise ValueError(f"{path}: row {line}: frame = {frame[i]} is negative")
        if not np.isfinite(t[i]):
            raise ValueError(f"{path}: row {line}: t_s = {r['t_s']!r} is not finite")
        if int(frame[i]) in line_of:
            raise ValueError(f"{path}: row {line}: frame {frame[i]} again (first on row {line_of[int(frame[i])]})")
        line_of[int(frame[i])] = line
    order = np.argsort(frame, kind="stable")
    frame, t = frame[order], t[order]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        raise ValueError(
            f"{path}: row {line_of[int(frame[i])]}: frame {frame[i]} at t_s = {t[i]:.9g}, not after "
            f"frame {frame[i - 1]} at {t[i - 1]:.9g}; times must increase strictly with the frame"
        )
    return frame, t


def read_dataset_meta(root: str | Path) -> dict:
    """``DIR/dataset.json``, checked: every error names the file and the key.

    A sensor entry without ``window`` stands for the sensor's full frame.
    """
    import math

    from ..core.config import read_text_file

    path = Path(root) / "dataset.json"
    if not path.exists():
        raise FileNotFoundError(
            f"{path}: not a gridvision dataset (no dataset.json); an interrupted render leaves no dataset.json"
        )
    text = read_text_file(path, "dataset.json")
    try:
        meta = json.loads(text, parse_constant=_reject_json_constant)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(meta).__name__}")
    if meta.get("format") != DATASET_FORMAT:
        raise ValueError(f"{path}: unknown format {meta.get('format')!r} (expected {DATASET_FORMAT!r})")

    def bad(key, want, got):
        return ValueError(f"{path}: {key}: expected {want}, got {got!r}")

    if "frames" in meta:
        f = meta["frames"]
        if isinstance(f, bool) or not isinstance(f, int) or f < 0:
            raise bad("frames", "a whole number >= 0", f)
    if meta.get("frame_rate_hz") is not None:
        r = meta["frame_rate_hz"]
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
            raise bad("frame_rate_hz", "a number > 0 or null", r)
    sensors = meta.get("sensors", [])
    if not isinstance(sensors, list):
        raise bad("sensors", "a list of sensor objects", sensors)
    for i, sen in enumerate(sensors):
        key = f"sensors[{i}]"
        if not isinstance(sen, dict):
            raise bad(key, "an object", sen)
        if not isinstance(sen.get("name"), str):
            raise bad(f"{key}.name", "a string", sen.get("name"))
        for k in ("width_px", "height_px", "bit_depth"):
            v = sen.get(k)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
                raise bad(f"{key}.{k}", "a whole number > 0", v)
        if "window" in sen:
            from ..rig.window import Window

            if not isinstance(sen["window"], str):
                raise bad(f"{key}.window", "a string n-m:j-k", sen["window"])
            try:
                Window.parse(sen["window"])
            except ValueError as exc:
                raise ValueError(f"{path}: {key}.window: {exc}") from None
    return meta


def _reject_json_constant(name):
    raise ValueError(f"{name} is not a valid JSON value")


def check_output_dir(out_dir: str | Path, force: bool = False) -> Path:
    """Refuse, before any work, an output folder that would replace something: an existing
    file or non-empty folder of that name, unless ``force``."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir() and not force:
        raise FileExistsError(f"{out}: exists and is a file, not a folder (use --force to replace it)")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise FileExistsError(f"{out}: exists and is not empty (use --force to replace it)")
    return out


@contextmanager
def staged_directory(out_dir: str | Path, force: bool = False):
    """Build a folder under a hidden temporary name beside ``out_dir``; rename it into place
    only when the block finishes.

    An existing non-empty ``out_dir`` (or a file of that name) is an error unless ``force``;
    then it is replaced only after the new one is complete.  The folder gets the mode ``mkdir``
    would give it (0o777 minus the user's umask).  An interrupted run leaves ``.NAME.partial-*`` and no
    ``out_dir``, so a half-written dataset never looks complete.
    """
    out = check_output_dir(out_dir, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        os.chmod(tmp, dir_mode())  # mkdtemp makes it 0o700; a folder gets the umask's mode
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
        os.replace(tmp, out)
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.unlink(missing_ok=True)
    else:
        os.replace(tmp, out)


def check_output_file(path: str | Path, force: bool = False, flag: str = "--out") -> Path:
    """Refuse, before any work, an output file that would replace something: an existing
    folder (always) or an existing file (unless ``force``)."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder; {flag} names the file to write")
    if path.exists() and not force:
        raise FileExistsError(f"{path}: exists (use --force to replace it)")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise NotADirectoryError(f"{path}: {parent} is a file, not a folder")
            break
    return path
