"""Files: dataset layout, truth tables, frames, atomic writes.

Dataset layout (``docs/schema.md`` documents every column and field)::

    DIR/dataset.json          format version, rig name, backend, sensors, windows, frame count
    DIR/rig.toml              the resolved rig (loads back with ``load_rig``)
    DIR/truth.csv             one row per frame: time and orientation in every convention
    DIR/<sensor>/<frame:06d>.png   8-bit PNG, or 16-bit PNG of raw DN for 10/12-bit sensors
    DIR/schema.md             the schema document
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from . import conventions as cv

__all__ = ["TRUTH_COLUMNS", "DATASET_FORMAT", "atomic_write_text", "truth_rows", "write_truth",
           "read_truth", "write_frame", "read_frame", "FrameError", "staged_directory",
           "read_dataset_meta"]

DATASET_FORMAT = "gridvision-dataset/1"

TRUTH_COLUMNS = ("frame", "t_s", "qw", "qx", "qy", "qz", "A_deg", "Phi_deg", "Theta_deg",
                 "spin_deg", "phi_x_deg", "phi_y_deg", "phi_z_deg", "alpha_deg", "gamma_deg",
                 "label")


class FrameError(ValueError):
    """A frame file that is missing, unreadable or of the wrong size; names the path."""


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and ``os.replace``:
    readers see the old file or the whole new one, never a part."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def truth_rows(t_s: np.ndarray, R_stator_from_rotor: np.ndarray, labels=()) -> list[dict]:
    """Truth table rows: quaternion (w, x, y, z) of R_stator_from_rotor, patent and paper angles
    in degrees (conventions in ``gridvision.conventions``)."""
    # round then add 0.0 so that tiny negatives do not print as "-0.000000000"
    q = np.round(cv.quat_wxyz_from_matrix(R_stator_from_rotor), 12) + 0.0
    pat = np.round(np.rad2deg(cv.patent_angles_from_matrix(R_stator_from_rotor)), 9) + 0.0
    pap = np.round(np.rad2deg(cv.paper_angles_from_matrix(R_stator_from_rotor)), 9) + 0.0
    rows = []
    for i in range(len(t_s)):
        rows.append({
            "frame": i, "t_s": f"{t_s[i]:.9g}",
            **{k: f"{q[i, j]:.12f}" for j, k in enumerate(("qw", "qx", "qy", "qz"))},
            **{k: f"{pat[i, j]:.9f}" for j, k in enumerate(("A_deg", "Phi_deg", "Theta_deg",
                                                             "spin_deg"))},
            **{k: f"{pap[i, j]:.9f}" for j, k in enumerate(("phi_x_deg", "phi_y_deg",
                                                             "phi_z_deg", "alpha_deg",
                                                             "gamma_deg"))},
            "label": labels[i] if len(labels) else "",
        })
    return rows


def _csv_text(rows: list[dict], columns) -> str:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def write_truth(path: str | Path, t_s, R_stator_from_rotor, labels=()) -> None:
    atomic_write_text(path, _csv_text(truth_rows(t_s, R_stator_from_rotor, labels), TRUTH_COLUMNS))


def read_truth(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a truth CSV -> (frame ``(n,)`` int, t_s ``(n,)``, R_stator_from_rotor ``(n, 3, 3)``)."""
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: truth file not found") from None
    if not rows:
        raise ValueError(f"{path}: no rows")
    missing = [c for c in ("frame", "t_s", "qw", "qx", "qy", "qz") if c not in rows[0]]
    if missing:
        raise ValueError(f"{path}: missing column {missing[0]!r}")
    try:
        frame = np.array([int(r["frame"]) for r in rows])
        t = np.array([float(r["t_s"]) for r in rows])
        q = np.array([[float(r[k]) for k in ("qw", "qx", "qy", "qz")] for r in rows])
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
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


def read_frame(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a single-channel 8/16-bit frame; :class:`FrameError` names the path and the fault."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FrameError(f"{path}: frame file missing")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FrameError(f"{path}: not a readable image")
    if img.ndim == 3:
        raise FrameError(f"{path}: expected a single-channel image, got {img.shape[2]} channels")
    if img.dtype not in (np.uint8, np.uint16):
        raise FrameError(f"{path}: expected 8- or 16-bit pixels, got {img.dtype}")
    if shape is not None and img.shape != tuple(shape):
        raise FrameError(f"{path}: expected {shape[1]} x {shape[0]} pixels (w x h), got "
                         f"{img.shape[1]} x {img.shape[0]}")
    return img


def read_dataset_meta(root: str | Path) -> dict:
    path = Path(root) / "dataset.json"
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: not a gridvision dataset (no dataset.json); an "
                                f"interrupted render leaves no dataset.json") from None
    if meta.get("format") != DATASET_FORMAT:
        raise ValueError(f"{path}: unknown format {meta.get('format')!r}")
    return meta


@contextmanager
def staged_directory(out_dir: str | Path, force: bool = False):
    """Build a folder under a hidden temporary name beside ``out_dir``; rename it into place
    only when the block finishes.

    An existing non-empty ``out_dir`` is an error unless ``force``; then it is replaced only
    after the new one is complete.  An interrupted run leaves ``.NAME.partial-*`` and no
    ``out_dir``, so a half-written dataset never looks complete.
    """
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not force:
        raise FileExistsError(f"{out}: exists and is not empty (use --force to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
