"""Interlaced video: a stored frame that holds two fields, split into one image per field.

An interlaced camera (RS-170, the patent's live view) exposes the even sensor rows and the odd
sensor rows as two *fields*, one field interval apart (RS-170: 1/59.94 s), and stores them
interleaved in one frame.  Taken as one exposure, a moving grid then shows *combing*: its lines
jump back and forth from row to row.  ``[[sensor]] interlaced`` (or ``recover --interlaced``)
names the field order; each frame is then split into its two fields, each tracked at its own
time: the field rate is twice the frame rate.

**Rows.**  The field of row offset ``o`` (0: even sensor rows, 1: odd ones) holds the sensor rows
``2 i + o``.  :func:`split_field` places field row ``i`` back on sensor row ``2 i + o`` of the
frame's window and fills each row between two field rows with their mean (a row outside the
field at the window's edge copies its neighbour), so the camera model, the readout window and
every pixel position stay in sensor coordinates.  Between two field rows the extractor's
bilinear sampling of this image is the linear interpolation between those field rows, exactly
what sampling the field itself through a camera of half the vertical focal length
(``fy / 2``, ``cy' = (cy - o) / 2``) would give; nothing of the other field enters.

**Numbers and times** (:func:`field_numbers`).  Field ``2 f + k`` is the ``k``-th exposed field
of stored frame ``f`` (k = 0 first, 1 second); its time is the frame's time plus ``k`` field
intervals (``field_interval_s``, default half the frame interval).  ``even-first``: field
``2 f`` holds the even rows; ``odd-first``: the odd rows.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..rig.spec import INTERLACED_MODES, ONE_EXPOSURE_MODES  # re-exported here
from ..rig.window import Window

__all__ = [
    "INTERLACED_MODES",
    "ONE_EXPOSURE_MODES",
    "interlaced_mode",
    "with_interlaced",
    "row_offset",
    "field_numbers",
    "split_field",
]


def interlaced_mode(rig) -> tuple[str, float]:
    """The rig's ``(interlaced, field_interval_s)`` (every sensor states the same: the rig checks)."""
    s = rig.sensors[0]
    return s.interlaced, float(s.field_interval_s)


def with_interlaced(rig, mode: str | None, field_interval_s: float | None = None):
    """``rig`` with every sensor's ``interlaced`` set to ``mode`` (None: as the rig says) and,
    when given, its ``field_interval_s``."""
    if mode is None and field_interval_s is None:
        return rig
    if mode is not None and mode not in INTERLACED_MODES:
        raise ValueError(f"interlaced {mode!r}: expected one of {', '.join(INTERLACED_MODES)}")
    kw = {}
    if mode is not None:
        kw["interlaced"] = mode
    if field_interval_s is not None:
        kw["field_interval_s"] = float(field_interval_s)
    return dataclasses.replace(rig, sensors=tuple(dataclasses.replace(s, **kw) for s in rig.sensors))


def row_offset(mode: str, k: int) -> int:
    """Sensor-row parity (0 even rows, 1 odd rows) of the ``k``-th exposed field (k = 0, 1)."""
    if mode == "even-first":
        return int(k)
    if mode == "odd-first":
        return 1 - int(k)
    raise ValueError(f"interlaced {mode!r}: no fields (expected even-first or odd-first)")


def field_numbers(
    frames: np.ndarray, t_s: np.ndarray, mode: str, field_interval_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The fields of stored frames ``frames`` taken at ``t_s``: ``(field numbers 2 f + k,
    source frames f, row offsets, times)``, each ``(2 n,)`` in exposure order.

    ``field_interval_s`` 0: half the median frame interval (one frame: 1/59.94 s, RS-170's
    field interval)."""
    frames = np.asarray(frames, np.int64)
    t_s = np.asarray(t_s, float)
    dt = float(field_interval_s)
    if dt <= 0:
        dt = 0.5 * float(np.median(np.diff(t_s))) if len(t_s) > 1 else 1.0 / 59.94
    k = np.tile([0, 1], len(frames))
    src = np.repeat(frames, 2)
    numbers = 2 * src + k
    offsets = np.array([row_offset(mode, kk) for kk in (0, 1)] * len(frames), np.int64)
    times = np.repeat(t_s, 2) + k * dt
    return numbers, src, offsets, times


def split_field(img: np.ndarray, window: Window, offset: int) -> np.ndarray:
    """The field of sensor-row parity ``offset`` of ``img`` (the pixels of ``window``, as read),
    on the window's own rows: field rows in place, each row between two of them their mean, a
    row beyond the field's first or last copying it; float32 in the image's DN.  (Module
    docstring.)"""
    img = np.asarray(img)
    if img.ndim != 2:
        raise ValueError(f"split_field: expected a 2-D image, got shape {img.shape}")
    if offset not in (0, 1):
        raise ValueError(f"split_field: row offset {offset!r}: expected 0 (even rows) or 1 (odd rows)")
    h = img.shape[0]
    first = (offset - window.row0) % 2  # first local row of the field
    if first >= h:
        raise ValueError(f"split_field: window {window} has no row of parity {offset}")
    out = img.astype(np.float32)
    last = first + 2 * ((h - 1 - first) // 2)  # last local row of the field
    # rows between two field rows: their mean (slices: views, no index arrays)
    if last > first:
        np.add(out[first : last - 1 : 2], out[first + 2 : last + 1 : 2], out=out[first + 1 : last : 2])
        out[first + 1 : last : 2] *= np.float32(0.5)
    if first == 1:
        out[0] = out[1]
    if last < h - 1:
        out[h - 1] = out[last]
    return out
