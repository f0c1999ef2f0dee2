"""The patent's video controller for a person setting up hardware: every frame of every sensor
with what recovery saw drawn on it (the library under ``gridvision inspect``).

Per sensor and frame, :func:`draw_sensor` upscales the image ``scale`` times (nearest
neighbour, so pixels stay pixels) and draws on it, with OpenCV:

* the readout window that was read (cyan rectangle round its pixels);
* the grid projected at the predicted pose (magenta) and at the drawn pose (green): the
  estimate, or the pose of a poses CSV; alpha- and beta-lines are polylines through points
  sampled along each visible line and projected by :meth:`gridvision.rig.camera.Camera.project`
  (:func:`grid_polylines`), so a lens with distortion is drawn as the camera model has it;
* the centre-line points measured at that pose (crosses: red on alpha-lines, blue on
  beta-lines) and the nodes located from them (yellow dots, labelled ``k,j``: the alpha-line
  index k and the beta-line index j, patent FIG. 2C);
* the grid element ``k:j`` that holds the optical centre (orange outline; patent FIG. 2C-2D)
  and the optical centre Q itself (white +);
* a banner above the image: frame, time, sensor, the status in a coloured box, what the pose
  drawn is, points, nodes, element, window, and the reason; a legend below it.

:func:`write_inspection` does this for a sequence and writes ``OUT/<sensor>/<frame:06d>.png``,
``OUT/contact_sheet.png`` (one thumbnail per frame, its number and status) and
``OUT/inspect.mp4`` (``mp4v``; an MJPG ``inspect.avi`` when this OpenCV cannot write MP4).

Coordinates: a source pixel position ``uv_px = (u, v)`` (column, row, integer at pixel centres,
:mod:`gridvision.rig.camera`) lands at overlay position ``((u + 0.5) s - 0.5, (v + 0.5) s - 0.5 +
top)`` (:func:`overlay_px`; ``top`` is the banner's height); markers are drawn at the nearest
overlay pixel, which :class:`SensorOverlay` returns with the source positions.
"""

from __future__ import annotations

import collections
import csv
import dataclasses
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.conventions import direction_from_rotor_alpha_beta, matrix_from_quat_wxyz
from ..encoder import extract
from ..encoder.tracking import RecoverConfig, Tracker, choose_window, element_of_centre
from ..io import files as gio
from ..rig.camera import Camera
from ..rig.optics import line_width_px, search_radius_px
from ..rig.spec import GridSpec, Rig
from ..rig.window import Window

__all__ = [
    "GridLine",
    "SensorOverlay",
    "FrameRecord",
    "PoseRow",
    "InspectSummary",
    "grid_polylines",
    "overlay_px",
    "measure_at",
    "draw_sensor",
    "read_poses",
    "select_frames",
    "parse_frame_range",
    "write_inspection",
    "STATUS_BGR",
    "ALPHA_BGR",
    "BETA_BGR",
    "NODE_BGR",
    "POSE_GRID_BGR",
    "PREDICTED_GRID_BGR",
    "WINDOW_BGR",
    "ELEMENT_BGR",
    "CONTACT_SHEET_MAX",
]

# colours (OpenCV's B, G, R order); saturated, so none is a grey of the image
ALPHA_BGR = (0, 0, 255)  #: measured points on alpha-lines
BETA_BGR = (255, 150, 0)  #: measured points on beta-lines
NODE_BGR = (0, 255, 255)  #: located nodes and their k,j labels
POSE_GRID_BGR = (0, 200, 0)  #: the grid at the drawn pose
PREDICTED_GRID_BGR = (255, 0, 255)  #: the grid at the predicted pose
WINDOW_BGR = (255, 255, 0)  #: the readout window
ELEMENT_BGR = (0, 140, 255)  #: the grid element of the optical centre
CENTRE_BGR = (255, 255, 255)  #: the optical centre Q
#: status box colours of the banner and the contact sheet
STATUS_BGR = {"ok": (60, 190, 40), "ambiguous": (0, 190, 255), "lost": (50, 50, 230), "bad-image": (170, 60, 170)}
_OTHER_STATUS_BGR = (128, 128, 128)
_BANNER_BGR = (32, 32, 32)
_NO_IMAGE_BGR = (48, 24, 24)  # sensor pixels outside the stored image (never a grey)

_FONT = 0  # cv2.FONT_HERSHEY_SIMPLEX
_TEXT_SCALE = 0.45
_LINE_PX = 18  # banner text line pitch
_BANNER_LINES = 4
_LEGEND_PX = 22

#: the contact sheet holds at most this many thumbnails (evenly spaced over the frames drawn)
CONTACT_SHEET_MAX = 120


# --------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class GridLine:
    """One visible piece of a grid line at a pose: family (0 alpha-line, 1 beta-line), index (k
    or j), the grid angles of its samples alpha_rad, beta_rad ``(m,)`` (rotor frame) and their
    projections uv_px ``(m, 2)`` (full-frame pixels, integer at pixel centres)."""

    family: int
    index: int
    alpha_rad: np.ndarray
    beta_rad: np.ndarray
    uv_px: np.ndarray


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices, inclusive, of the runs of True in a 1-D mask."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


#: rotor directions of the coarse samples of every line (pose-independent), per grid
_COARSE_CACHE: dict = {}


def _view_cap(camera: Camera, n: int = 24) -> tuple[np.ndarray, float] | None:
    """A spherical cap (unit stator centre ``(3,)``, half-angle rad) holding the part of the
    sphere the image sees: the rays through the image border meet the sphere within it.  None
    when a border ray misses the sphere (the view reaches the limb: no cap is drawn round it)."""
    W, H = camera.width_px, camera.height_px
    s = np.linspace(0.0, 1.0, n)
    u = np.concatenate([s * W, np.full(n, W), (1 - s) * W, np.zeros(n)]) - 0.5
    v = np.concatenate([np.zeros(n), s * H, np.full(n, H), (1 - s) * H]) - 0.5
    p, rng = camera.intersect_sphere(np.stack([u, v], -1))
    if not np.all(np.isfinite(rng)):
        return None
    d = p / np.linalg.norm(p, axis=1, keepdims=True)
    m = d.mean(axis=0)
    m /= np.linalg.norm(m)
    # the border's rays between the samples bulge by at most a sample spacing
    step = np.max(np.arccos(np.clip(np.sum(d * np.roll(d, 1, axis=0), axis=1), -1, 1)))
    return m, float(np.max(np.arccos(np.clip(d @ m, -1, 1))) + step)


def grid_polylines(
    camera: Camera, R_stator_from_rotor: np.ndarray, grid: GridSpec, radius_mm: float, step_px: float = 1.0
) -> tuple[GridLine, ...]:
    """The grid lines a camera sees at a pose, as polylines of projected points (patent FIG. 2A).

    Every alpha-line (alpha = k d_alpha, k = 1 .. n) and beta-line (beta = j d_beta) is sampled
    coarsely (an eighth of a cell) to find where it is visible (:meth:`Camera.visible`: facing
    the pinhole, inside the image); those stretches are resampled so that consecutive points are
    about ``step_px`` apart in the image, and split where they leave the view.  Points are
    ``R_stator_from_rotor @ d_rotor(alpha, beta) * radius_mm`` (design notes sec. 2) projected
    by :meth:`Camera.project`.
    """
    R = np.asarray(R_stator_from_rotor, float)
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    coarse = min(da, db) / 8.0
    ks = np.arange(1, grid.n_alpha_lines + 1)
    js = np.arange(grid.n_beta_lines)
    families = (
        (extract.ALPHA, ks, ks * da, np.linspace(0.0, 2 * np.pi, int(np.ceil(2 * np.pi / coarse)) + 1)),
        (extract.BETA, js, js * db, np.linspace(0.0, np.pi, int(np.ceil(np.pi / coarse)) + 1)),
    )
    cap = _view_cap(camera)
    pieces = []  # (family, index, alpha (m,), beta (m,)) of the stretches to resample
    for fam, idx, fixed, param in families:
        key = (fam, grid.d_alpha_deg, grid.d_beta_deg, len(idx), len(param))
        d_rotor = _COARSE_CACHE.get(key)
        if d_rotor is None:
            F, P = np.meshgrid(fixed, param, indexing="ij")
            d_rotor = direction_from_rotor_alpha_beta(*((F, P) if fam == extract.ALPHA else (P, F)))
            if len(_COARSE_CACHE) > 64:
                _COARSE_CACHE.clear()
            _COARSE_CACHE[key] = d_rotor
        p = d_rotor @ (R.T * radius_mm)
        # only samples near the view are projected (the projection is the costly part)
        near = np.ones(p.shape[:-1], bool) if cap is None else (p @ cap[0]) > radius_mm * np.cos(cap[1] + coarse)
        vis = np.zeros(p.shape[:-1], bool)
        uv_all = np.full(p.shape[:-1] + (2,), np.nan)
        vis[near] = camera.visible(p[near])
        uv_all[near] = camera.project(p[near])[0]
        for li in np.flatnonzero(vis.any(axis=1)):
            v = vis[li]
            wide = v.copy()
            wide[1:] |= v[:-1]
            wide[:-1] |= v[1:]
            both = v[1:] & v[:-1]
            gap = np.linalg.norm(np.diff(uv_all[li], axis=0), axis=1)[both]
            per = int(np.clip(np.ceil((gap.max() if len(gap) else 1.0) / step_px), 1, 64))
            for s, e in _runs(wide):
                if e > s:
                    t = np.linspace(param[s], param[e], (e - s) * per + 1)
                    f = np.full_like(t, fixed[li])
                    pieces.append((int(fam), int(idx[li]), *((f, t) if fam == extract.ALPHA else (t, f))))
    if not pieces:
        return ()
    # one pass over every resampled point: visibility and projection
    aa = np.concatenate([pc[2] for pc in pieces])
    bb = np.concatenate([pc[3] for pc in pieces])
    pf = direction_from_rotor_alpha_beta(aa, bb) @ R.T * radius_mm
    vf = camera.visible(pf)
    uv, _ = camera.project(pf)
    out = []
    start = 0
    for fam, index, a, _ in pieces:
        sl = slice(start, start + len(a))
        start += len(a)
        for s2, e2 in _runs(vf[sl]):
            if e2 > s2:
                r = slice(sl.start + s2, sl.start + e2 + 1)
                out.append(GridLine(fam, index, aa[r], bb[r], uv[r]))
    return tuple(out)


def _element_outline(
    camera: Camera, R: np.ndarray, grid: GridSpec, radius_mm: float, element, n: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """Projected outline ``(4n, 2)`` of grid element (k, j) (alpha in [k, k+1] d_alpha, beta in
    [j, j+1] d_beta) and the projection ``(2,)`` of its centre."""
    k, j = element
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    a0, a1, b0, b1 = k * da, (k + 1) * da, j * db, (j + 1) * db
    s = np.linspace(0.0, 1.0, n, endpoint=False)
    a = np.concatenate([a0 + (a1 - a0) * s, np.full(n, a1), a1 - (a1 - a0) * s, np.full(n, a0)])
    b = np.concatenate([np.full(n, b0), b0 + (b1 - b0) * s, np.full(n, b1), b1 - (b1 - b0) * s])
    uv, z = camera.project(direction_from_rotor_alpha_beta(a, b) @ R.T * radius_mm)
    c, _ = camera.project(direction_from_rotor_alpha_beta(0.5 * (a0 + a1), 0.5 * (b0 + b1)) @ R.T * radius_mm)
    return (uv if np.all(z > 0) and np.isfinite(uv).all() else np.zeros((0, 2))), c


def overlay_px(uv_px: np.ndarray, scale: int, top_px: int = 0) -> np.ndarray:
    """Overlay positions ``(..., 2)`` (column, row; integer at overlay pixel centres) of source
    pixel positions ``(..., 2)`` on an image upscaled ``scale`` times below a ``top_px`` banner:
    source pixel u covers overlay pixels u s .. u s + s - 1, so its centre is at (u + 0.5) s - 0.5."""
    xy = (np.asarray(uv_px, float) + 0.5) * scale - 0.5
    return xy + np.array([0.0, float(top_px)])


def measure_at(
    rig: Rig,
    camera: Camera,
    image: np.ndarray,
    image_window: Window,
    window: Window,
    R_stator_from_rotor: np.ndarray,
    search_px: float,
    config: RecoverConfig | None = None,
) -> tuple[extract.LinePoints, extract.Nodes]:
    """Centre-line points and nodes measured in ``window`` around their places at a pose, as the
    tracker's measure stage does (:func:`gridvision.encoder.extract.measure_lines` within ``search_px``
    of the predicted lines, then :func:`gridvision.encoder.extract.nodes_from_lines`).

    ``image`` as read, covering ``image_window`` (full-frame pixel indices); ``window`` must lie
    inside it.  Positions are full-frame pixels.
    """
    th = (config or RecoverConfig()).thresholds
    a, w = image_window, window
    if w.row0 < a.row0 or w.col0 < a.col0 or w.row1 > a.row1 or w.col1 > a.col1:
        raise ValueError(f"window {w} is not inside the image's {a}")
    sub = image[w.row0 - a.row0 : w.row1 - a.row0 + 1, w.col0 - a.col0 : w.col1 - a.col0 + 1]
    f = extract.normalise_image(sub, camera.spec.bit_depth)
    R = np.asarray(R_stator_from_rotor, float)
    lp = extract.measure_lines(
        f,
        w,
        camera,
        R,
        rig.grid,
        rig.radius_mm,
        search_px,
        line_width_px(rig, camera),
        th.min_contrast,
        th.faint_fraction,
    )
    return lp, extract.nodes_from_lines(lp, camera, R, rig.grid, rig.radius_mm)


# --------------------------------------------------------------------------- drawing


@dataclass(frozen=True)
class SensorOverlay:
    """What :func:`draw_sensor` drew for one sensor of one frame.

    Source positions are full-frame pixels (``uv_px``, integer at pixel centres); ``*_xy_px``
    are the overlay pixels ``(n, 2)`` int (column, row) at which each marker's centre was drawn
    (the nearest pixel to :func:`overlay_px`).  ``grid``: the lines drawn, as :class:`GridLine`
    tuples at the drawn pose and at the predicted one.  ``top_px``: the banner's height.
    """

    sensor: str
    scale: int
    top_px: int
    status: str
    reason: str
    points_uv_px: np.ndarray
    points_family: np.ndarray
    points_index: np.ndarray
    points_xy_px: np.ndarray
    nodes_uv_px: np.ndarray
    nodes_k: np.ndarray
    nodes_j: np.ndarray
    nodes_xy_px: np.ndarray
    grid_pose: tuple = ()
    grid_predicted: tuple = ()
    element: tuple | None = None
    window: Window | None = None
    status_box_xy_px: tuple = (0, 0, 0, 0)  # x0, y0, x1, y1 (inclusive) of the status box
    has_image: bool = True


def _ascii(text: str) -> str:
    return text.encode("ascii", "replace").decode("ascii")


def _fit_lines(text: str, width_px: int, max_lines: int, scale: float = _TEXT_SCALE) -> list[str]:
    """Word-wrap ``text`` to lines no wider than ``width_px`` (OpenCV's Hershey font); the
    last line ends in ``...`` when it does not all fit."""
    import cv2

    def width(s):
        return cv2.getTextSize(s, _FONT, scale, 1)[0][0]

    lines, cur = [], ""
    words = _ascii(text).split()
    for word in words:
        trial = f"{cur} {word}".strip()
        if width(trial) <= width_px or not cur:
            cur = trial
            continue
        lines.append(cur)
        cur = word
        if len(lines) == max_lines:
            break
    else:
        if cur:
            lines.append(cur)
        return lines
    last = lines[-1]
    while last and width(last + " ...") > width_px:
        last = last[:-1]
    lines[-1] = last + " ..."
    return lines


def _label(img: np.ndarray, text: str, org: tuple, colour) -> None:
    """Text at ``org`` (its baseline's left end) on a dark box, legible on any background."""
    import cv2

    (w, h), base = cv2.getTextSize(text, _FONT, _TEXT_SCALE, 1)
    x, y = org
    cv2.rectangle(img, (x - 2, y - h - 2), (x + w + 1, y + base), _BANNER_BGR, -1)
    cv2.putText(img, text, (x, y), _FONT, _TEXT_SCALE, colour, 1, cv2.LINE_AA)


def _status_colour(status: str):
    return STATUS_BGR.get(status, _OTHER_STATUS_BGR)


def _to_grey8(image: np.ndarray, bit_depth: int) -> np.ndarray:
    f = extract.normalise_image(image, bit_depth)
    return np.clip(np.rint(f * 255.0), 0, 255).astype(np.uint8)


def draw_sensor(
    camera: Camera,
    rig: Rig,
    image: np.ndarray | None,
    image_window: Window | None,
    *,
    R_pose: np.ndarray | None = None,
    R_predicted: np.ndarray | None = None,
    points: extract.LinePoints | None = None,
    nodes: extract.Nodes | None = None,
    window: Window | None = None,
    element: tuple | None = None,
    status: str = "",
    reason: str = "",
    frame: int = 0,
    t_s: float = 0.0,
    pose_source: str = "",
    scale: int = 4,
) -> tuple[np.ndarray, SensorOverlay]:
    """One sensor's frame with what recovery saw drawn on it (module docstring).

    Parameters
    ----------
    camera, rig
        The sensor and its rig (grid, sphere radius).
    image : (h, w) uint8/uint16 array or None
        The pixels as read, covering ``image_window`` (full-frame indices); None: no image
        (drawn as an empty frame).
    R_pose, R_predicted : (3, 3) arrays, optional
        R_stator_from_rotor of the drawn pose (green grid) and of the prediction (magenta).
    points, nodes
        Measured centre-line points and nodes (full-frame pixels), drawn as crosses and dots.
    window : Window, optional
        The readout window read.  element : (k, j), optional, the grid element of the optical
        centre (drawn at ``R_pose``, else at ``R_predicted``).
    status, reason, frame, t_s, pose_source
        For the banner; ``pose_source`` says what ``R_pose`` is (``recovered``, ``poses.csv``).
    scale : int
        Upscaling factor (nearest neighbour).

    Returns the overlay (BGR uint8, ``(top + h s + legend, w s, 3)``) and a
    :class:`SensorOverlay` with the coordinates of everything drawn.
    """
    import cv2

    s = int(scale)
    if s < 1:
        raise ValueError(f"scale {scale}: expected a whole number >= 1")
    W, H = camera.width_px, camera.height_px
    top = _BANNER_LINES * _LINE_PX + 8
    canvas = np.zeros((top + H * s + _LEGEND_PX, W * s, 3), np.uint8)
    canvas[:] = _BANNER_BGR
    area = canvas[top : top + H * s]  # a view: what is drawn on it lands in the canvas
    _draw_image(area, camera, image, image_window, s)
    grids = _draw_grids(area, camera, rig, R_pose, R_predicted, s)
    if window is not None:
        cv2.rectangle(
            area,
            (window.col0 * s, window.row0 * s),
            ((window.col1 + 1) * s - 1, (window.row1 + 1) * s - 1),
            WINDOW_BGR,
            1,
            cv2.LINE_8,
        )
    _draw_element_and_centre(area, camera, rig, R_pose if R_pose is not None else R_predicted, element, s)
    (pt_uv, pt_fam, pt_idx, pt_xy), (nd_uv, nd_k, nd_j, nd_xy) = _draw_measurements(area, points, nodes, s)
    info = [f"pose: {pose_source or 'none'}", f"points {len(pt_uv)}", f"nodes {len(nd_uv)}"]
    if element is not None:
        info.append(f"element {element[0]}:{element[1]}")
    if window is not None:
        info.append(f"window {window}")
    if image is None:
        info.append("no image")
    box = _draw_banner(canvas, camera, status, reason, frame, t_s, info, W * s - 12)
    _draw_legend(canvas, top + H * s + 15)
    ov = SensorOverlay(
        camera.name,
        s,
        top,
        status,
        reason,
        np.asarray(pt_uv, float).reshape(-1, 2),
        np.asarray(pt_fam, int),
        np.asarray(pt_idx, int),
        pt_xy + np.array([0, top]),
        np.asarray(nd_uv, float).reshape(-1, 2),
        np.asarray(nd_k, int),
        np.asarray(nd_j, int),
        nd_xy + np.array([0, top]),
        grids["pose"],
        grids["predicted"],
        None if element is None else (int(element[0]), int(element[1])),
        window,
        box,
        image is not None,
    )
    return canvas, ov


_SUBPIXEL_BITS = 4  # subpixel bits of cv2's polyline coordinates


def _fixed(uv, s: int) -> np.ndarray:
    """Overlay coordinates of sensor pixels ``uv`` in cv2's fixed point (:data:`_SUBPIXEL_BITS`)."""
    return np.rint(overlay_px(uv, s) * (1 << _SUBPIXEL_BITS)).astype(np.int32)


def _pixel(uv, s: int) -> np.ndarray:
    """Overlay coordinates of sensor pixels ``uv``, rounded to whole pixels, ``(n, 2)`` int32."""
    return np.rint(overlay_px(np.asarray(uv, float).reshape(-1, 2), s)).astype(np.int32)


def _draw_image(area: np.ndarray, camera: Camera, image, image_window, s: int) -> None:
    """Fill ``area`` with the grey image upscaled ``s`` times (outside ``image_window``: no image)."""
    import cv2

    W, H = camera.width_px, camera.height_px
    src = np.zeros((H, W, 3), np.uint8)
    src[:] = _NO_IMAGE_BGR
    if image is not None:
        a = image_window or Window.full(W, H)
        g = _to_grey8(image, camera.spec.bit_depth)
        src[a.row0 : a.row1 + 1, a.col0 : a.col1 + 1] = g[..., None]
    area[:] = cv2.resize(src, (W * s, H * s), interpolation=cv2.INTER_NEAREST)


def _draw_grids(area: np.ndarray, camera: Camera, rig: Rig, R_pose, R_predicted, s: int) -> dict:
    """Draw the grid at the prediction and at the pose; returns their polylines by name (() where no pose)."""
    import cv2

    grids = {}
    for name, R, colour in (("predicted", R_predicted, PREDICTED_GRID_BGR), ("pose", R_pose, POSE_GRID_BGR)):
        if R is None:
            grids[name] = ()
            continue
        lines = grid_polylines(camera, R, rig.grid, rig.radius_mm, step_px=1.0)
        grids[name] = lines
        cv2.polylines(area, [_fixed(gl.uv_px, s) for gl in lines], False, colour, 1, cv2.LINE_AA, _SUBPIXEL_BITS)
    return grids


def _draw_element_and_centre(area: np.ndarray, camera: Camera, rig: Rig, R_el, element, s: int) -> None:
    """Draw the grid element ``element`` at ``R_el`` (tinted, labelled k:j) and the optical centre Q."""
    import cv2

    sh = _SUBPIXEL_BITS
    if element is not None and R_el is not None:
        outline, centre = _element_outline(camera, R_el, rig.grid, rig.radius_mm, element)
        if len(outline):
            # a translucent fill, so that the lines along its edges stay visible
            tint = area.copy()
            cv2.fillPoly(tint, [_fixed(outline, s)], ELEMENT_BGR, cv2.LINE_AA, sh)
            cv2.addWeighted(tint, 0.22, area, 0.78, 0.0, dst=area)
            cv2.polylines(area, [_fixed(outline, s)], True, ELEMENT_BGR, 1, cv2.LINE_AA, sh)
            cx, cy = _pixel(np.nan_to_num(centre, nan=-1e3), s)[0]
            _label(area, f"{element[0]}:{element[1]}", (int(cx) + 6, int(cy) + 16), ELEMENT_BGR)
    if R_el is not None:
        q_uv, q_z = camera.project(camera.q_stator * rig.radius_mm)
        if q_z > 0 and np.isfinite(q_uv).all():
            qx, qy = (int(v) for v in _pixel(q_uv, s)[0])
            a = max(3, 2 * s)
            for colour, thick in (((0, 0, 0), 3), (CENTRE_BGR, 1)):
                cv2.line(area, (qx - a, qy), (qx + a, qy), colour, thick, cv2.LINE_8)
                cv2.line(area, (qx, qy - a), (qx, qy + a), colour, thick, cv2.LINE_8)


def _draw_measurements(area: np.ndarray, points, nodes, s: int) -> tuple[tuple, tuple]:
    """Draw the nodes (labels, rings) and line points (crosses); returns their (uv, ids, overlay xy) tuples."""
    import cv2

    ring = max(3, 3 * s)
    nd_uv = nodes.uv_px if nodes is not None and len(nodes) else np.zeros((0, 2))
    nd_k = nodes.k if nodes is not None and len(nodes) else np.zeros(0, int)
    nd_j = nodes.j if nodes is not None and len(nodes) else np.zeros(0, int)
    nd_xy = _pixel(nd_uv, s)
    for (x, y), k, j in zip(nd_xy, nd_k, nd_j):
        _label(area, f"{k},{j}", (int(x) + ring + 2, int(y) - ring - 2), NODE_BGR)
    pt_uv = points.uv_px if points is not None and len(points) else np.zeros((0, 2))
    pt_fam = points.family if points is not None and len(points) else np.zeros(0, int)
    pt_idx = points.index if points is not None and len(points) else np.zeros(0, int)
    pt_xy = _pixel(pt_uv, s)
    arm = max(2, s)
    for (x, y), fam in zip(pt_xy, pt_fam):
        colour = ALPHA_BGR if fam == extract.ALPHA else BETA_BGR
        x, y = int(x), int(y)
        cv2.line(area, (x - arm, y - arm), (x + arm, y + arm), colour, 1, cv2.LINE_8)
        cv2.line(area, (x - arm, y + arm), (x + arm, y - arm), colour, 1, cv2.LINE_8)
    for x, y in nd_xy:
        cv2.circle(area, (int(x), int(y)), ring, NODE_BGR, 1, cv2.LINE_8)
        cv2.circle(area, (int(x), int(y)), max(1, s // 2), NODE_BGR, -1, cv2.LINE_8)
    return (pt_uv, pt_fam, pt_idx, pt_xy), (nd_uv, nd_k, nd_j, nd_xy)


def _draw_banner(canvas: np.ndarray, camera: Camera, status, reason, frame, t_s, info: list, width: int) -> tuple:
    """Draw the banner (status box, frame line, ``info``, the reason); returns the status box's corners."""
    import cv2

    # the banner: status box, then the lines of text
    label = (status or "-").upper()
    (tw, th_), _ = cv2.getTextSize(label, _FONT, _TEXT_SCALE, 1)
    box = (4, 4, 4 + tw + 10, 4 + _LINE_PX - 1)
    cv2.rectangle(canvas, box[:2], box[2:], _status_colour(status), -1)
    cv2.putText(canvas, label, (box[0] + 5, box[1] + 13), _FONT, _TEXT_SCALE, (0, 0, 0), 1, cv2.LINE_AA)
    head = f"frame {frame:06d}  t {t_s:.4f} s  sensor {camera.name}"
    cv2.putText(canvas, _ascii(head), (box[2] + 8, box[1] + 13), _FONT, _TEXT_SCALE, (255, 255, 255), 1, cv2.LINE_AA)
    text = [*_fit_lines("  ".join(info), width, 1), *_fit_lines(reason or "", width, _BANNER_LINES - 2)]
    for i, line in enumerate(text):
        cv2.putText(canvas, line, (6, 4 + (i + 2) * _LINE_PX - 5), _FONT, _TEXT_SCALE, (230, 230, 230), 1, cv2.LINE_AA)
    return box


def _draw_legend(canvas: np.ndarray, y: int) -> None:
    """Draw the colour legend along the row ``y`` of ``canvas``."""
    import cv2

    x = 6
    for txt, colour in (
        ("x alpha point", ALPHA_BGR),
        ("x beta point", BETA_BGR),
        ("o node k,j", NODE_BGR),
        ("grid at pose", POSE_GRID_BGR),
        ("predicted", PREDICTED_GRID_BGR),
        ("window", WINDOW_BGR),
        ("element k:j", ELEMENT_BGR),
        ("+ Q", CENTRE_BGR),
    ):
        cv2.putText(canvas, txt, (x, y), _FONT, 0.4, colour, 1, cv2.LINE_AA)
        x += cv2.getTextSize(txt, _FONT, 0.4, 1)[0][0] + 12


# --------------------------------------------------------------------------- poses CSV


@dataclass(frozen=True)
class PoseRow:
    """One row of a poses CSV (``gridvision recover``'s output, ``docs/schema.md``) as inspect
    draws it: R_stator_from_rotor ``(3, 3)`` (None where the row has no orientation), and per
    sensor the readout window and grid element (k, j) the row names."""

    frame: int
    status: str
    reason: str
    R_stator_from_rotor: np.ndarray | None
    windows: dict = field(default_factory=dict)
    elements: dict = field(default_factory=dict)


def read_poses(path: str | Path, rig: Rig) -> dict:
    """Read a poses CSV -> {frame: :class:`PoseRow`}.

    Needs the columns ``frame``, ``status`` and ``qw, qx, qy, qz`` (scalar first); uses
    ``reason``, ``window_<sensor>`` and ``element_<sensor>`` when present.  Errors name the file
    and the row: a missing column, a frame that is not a whole number or repeats, a quaternion
    partly given or not a unit quaternion, a window or element that does not parse.
    """
    from ..core.config import check_quaternions, read_text_file

    path = Path(path)
    text = read_text_file(path, "poses file")
    reader = csv.DictReader(text.splitlines())
    cols = reader.fieldnames or []
    missing = [c for c in ("frame", "status", "qw", "qx", "qy", "qz") if c not in cols]
    if missing:
        raise ValueError(f"{path}: missing column {missing[0]!r} (a poses CSV of gridvision recover, docs/schema.md)")
    out = {}
    for i, r in enumerate(reader):
        line = i + 2
        if None in r or any(v is None for v in r.values()):
            raise ValueError(f"{path}: row {line}: the number of fields differs from the header's {len(cols)}")
        try:
            f = int(r["frame"])
        except ValueError:
            raise ValueError(f"{path}: row {line}: frame {r['frame']!r} is not a whole number") from None
        if f in out:
            raise ValueError(f"{path}: row {line}: frame {f} appears twice")
        qs = [r[k].strip() for k in ("qw", "qx", "qy", "qz")]
        R = None
        if any(qs):
            try:
                q = np.array([float(x) for x in qs])
            except ValueError:
                raise ValueError(
                    f"{path}: row {line}: quaternion ({', '.join(qs)}) needs four numbers qw, qx, qy, qz or none"
                ) from None
            check_quaternions(q[None], lambda _, where=f"{path}: row {line}": where)
            R = matrix_from_quat_wxyz(q)
        windows, elements = {}, {}
        for c in rig.cameras:
            w = (r.get(f"window_{c.name}") or "").strip()
            if w:
                try:
                    windows[c.name] = Window.parse(w).check_fits(c.width_px, c.height_px)
                except ValueError as exc:
                    raise ValueError(f"{path}: row {line}: window_{c.name}: {exc}") from None
            e = (r.get(f"element_{c.name}") or "").strip()
            if e:
                try:
                    k, j = (int(x) for x in e.split(":"))
                except ValueError:
                    raise ValueError(f"{path}: row {line}: element_{c.name} {e!r}: expected k:j") from None
                elements[c.name] = (k, j)
        out[f] = PoseRow(f, r["status"], r.get("reason", "") or "", R, windows, elements)
    if not out:
        raise ValueError(f"{path}: no rows")
    return out


# --------------------------------------------------------------------------- frame selection


def parse_frame_range(text: str | None) -> tuple[int | None, int | None]:
    """``A:B`` -> (A, B): frame numbers A to B, inclusive; either may be left out (``:B``,
    ``A:``); None or ``""`` -> (None, None)."""
    if not text:
        return None, None
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        lo, hi = (int(p) if p.strip() else None for p in parts)
    except ValueError:
        raise ValueError(
            f"--frames {text!r}: expected A:B (frame numbers A to B, inclusive; either may be left out)"
        ) from None
    if lo is not None and hi is not None and hi < lo:
        raise ValueError(f"--frames {text!r}: the last frame {hi} is before the first {lo}")
    return lo, hi


def select_frames(frames: np.ndarray, frame_range: str | None = None, every: int = 1) -> np.ndarray:
    """The frame numbers to draw: those of ``frames`` (sorted) within ``frame_range`` (``A:B``,
    :func:`parse_frame_range`), then every ``every``-th of them, from the first.  An empty
    selection is a ValueError naming the frames there are."""
    if every < 1:
        raise ValueError(f"--every {every}: expected a whole number >= 1")
    f = np.asarray(frames, np.int64)
    lo, hi = parse_frame_range(frame_range)
    keep = np.ones(len(f), bool)
    if lo is not None:
        keep &= f >= lo
    if hi is not None:
        keep &= f <= hi
    sel = f[keep][::every]
    if len(sel) == 0:
        have = f"frames {f.min()} .. {f.max()}" if len(f) else "no frames"
        what = f"--frames {frame_range}" + (f" --every {every}" if every > 1 else "") if frame_range else "the folder"
        raise ValueError(f"{what}: selects no frame (there are {have})")
    return sel


# --------------------------------------------------------------------------- the sequence


@dataclass(frozen=True)
class FrameRecord:
    """What was drawn for one frame: its status and reason (of the estimate, or of the poses
    CSV's row), what the drawn pose is (``pose_source``: ``recovered``, ``poses.csv``, or
    ``predicted`` when only the prediction could be drawn, ``none``), each sensor's
    :class:`SensorOverlay` (without its grid polylines, to keep the records small) and PNG path
    (relative to the output folder), and the poses drawn."""

    frame: int
    t_s: float
    status: str
    reason: str
    pose_source: str
    sensors: dict
    paths: dict
    R_stator_from_rotor: np.ndarray | None = None  # the pose drawn (green), (3, 3)
    R_predicted: np.ndarray | None = None  # the prediction drawn (magenta), (3, 3)


@dataclass(frozen=True)
class InspectSummary:
    """A :func:`write_inspection` run: the folder, frames drawn, frames stepped through the
    tracker (0 with a poses CSV), counts per status of the frames drawn, the video written (None
    when OpenCV could write none) with a note on how, and the seconds it took."""

    out_dir: Path
    frames: int
    stepped: int
    counts: dict
    video: Path | None
    note: str
    seconds: float


class _Video:
    """An MP4 (``mp4v``) writer opened on the first frame; MJPG AVI when MP4 does not open."""

    def __init__(self, folder: Path, fps: float):
        self.folder, self.fps = folder, float(fps)
        self.writer, self.path, self.size, self.note = None, None, None, ""
        self.failed = False

    def add(self, bgr: np.ndarray) -> None:
        import cv2

        if self.failed:
            return
        if self.writer is None:
            h, w = bgr.shape[:2]
            self.size = (w + (w & 1), h + (h & 1))  # even sizes: some players need them
            for name, fourcc in (("inspect.mp4", "mp4v"), ("inspect.avi", "MJPG")):
                wr = cv2.VideoWriter(str(self.folder / name), cv2.VideoWriter_fourcc(*fourcc), self.fps, self.size)
                if wr.isOpened():
                    self.writer, self.path = wr, self.folder / name
                    break
                wr.release()
                (self.folder / name).unlink(missing_ok=True)
                self.note += f"OpenCV could not open a {fourcc} writer for {name}; "
            if self.writer is None:
                self.failed = True
                self.note += "no video written (the PNGs and the contact sheet are complete)"
                return
            if self.path.name != "inspect.mp4":
                self.note += f"wrote {self.path.name} (MJPG) instead"
        w, h = self.size
        if bgr.shape[:2] != (h, w):
            pad = np.zeros((h, w, 3), np.uint8)
            pad[: bgr.shape[0], : bgr.shape[1]] = bgr[:h, :w]
            bgr = pad
        self.writer.write(bgr)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None


def _side_by_side(panels: list[np.ndarray], gap_px: int = 0) -> np.ndarray:
    h = max(p.shape[0] for p in panels)
    out = []
    for i, p in enumerate(panels):
        if p.shape[0] < h:
            p = np.concatenate([p, np.zeros((h - p.shape[0], p.shape[1], 3), np.uint8)])
        if i and gap_px:
            out.append(np.zeros((h, gap_px, 3), np.uint8))
        out.append(p)
    return np.concatenate(out, axis=1)


def _thumbnail(panels: list[np.ndarray], overlays: list[SensorOverlay], rig: Rig, frame: int, status: str):
    """The image areas of a frame's panels at 1x side by side, under a label strip."""
    import cv2

    tiles = []
    for p, ov, cam in zip(panels, overlays, rig.cameras):
        area = p[ov.top_px : ov.top_px + cam.height_px * ov.scale]
        tiles.append(cv2.resize(area, (cam.width_px, cam.height_px), interpolation=cv2.INTER_AREA))
    body = _side_by_side(tiles, gap_px=2)
    strip = np.zeros((18, body.shape[1], 3), np.uint8)
    strip[:] = _BANNER_BGR
    label = f"{frame:06d} {status or '-'}"
    (tw, _), _ = cv2.getTextSize(label, _FONT, 0.4, 1)
    cv2.rectangle(strip, (0, 0), (tw + 8, 17), _status_colour(status), -1)
    cv2.putText(strip, label, (4, 13), _FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([strip, body])


def _contact_sheet(thumbs: list[np.ndarray], max_width_px: int = 2048) -> np.ndarray:
    th, tw = thumbs[0].shape[:2]
    gap = 4
    cols = max(1, min(len(thumbs), int(np.ceil(np.sqrt(len(thumbs)))), max_width_px // (tw + gap)))
    rows = int(np.ceil(len(thumbs) / cols))
    sheet = np.full((rows * (th + gap) + gap, cols * (tw + gap) + gap, 3), 16, np.uint8)
    for i, t in enumerate(thumbs):
        r, c = divmod(i, cols)
        y, x = gap + r * (th + gap), gap + c * (tw + gap)
        sheet[y : y + t.shape[0], x : x + t.shape[1]] = t[:th, :tw]
    return sheet


def _imwrite(path: Path, bgr: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3]):
        raise OSError(f"{path}: could not write image")


def _draw_panels(
    rig: Rig,
    fr,
    windows: dict,
    elements: dict,
    R_pose,
    R_pred,
    dt: float,
    config: RecoverConfig,
    status: str,
    reason: str,
    source: str,
    scale: int,
    tmp: Path,
) -> tuple[list, dict, dict]:
    """Every sensor's panel of one frame (:func:`draw_sensor`, the points measured at the drawn
    pose, else at the prediction), each written to ``tmp/<sensor>/<frame>.png``: (panels,
    sensor -> overlay without its grid polylines, sensor -> relative path)."""
    th = config.thresholds
    R_meas = R_pose if R_pose is not None else R_pred
    panels, overlays, paths = [], {}, {}
    for cam in rig.cameras:
        img = fr.images.get(cam.name)
        w = windows.get(cam.name)
        # the element of the drawn pose (not that of a fit the judge rejected), else
        # the prediction's
        el = elements.get(cam.name) if R_pose is not None else None
        if el is None and R_meas is not None:
            el = element_of_centre(rig, cam, R_meas)
        lp = nodes = None
        if img is not None and R_meas is not None:
            a = img[1]
            inside = w is not None and a.row0 <= w.row0 and a.col0 <= w.col0 and w.row1 <= a.row1 and w.col1 <= a.col1
            if not inside:
                w = choose_window(rig, cam, R_meas, config.window, a)
            r_m = search_radius_px(rig, cam, dt, th.search_margin_px, th.search_cap_cells)[0]
            lp, nodes = measure_at(rig, cam, img[0], a, w, R_meas, r_m, config)
        panel, ov = draw_sensor(
            cam,
            rig,
            None if img is None else img[0],
            None if img is None else img[1],
            R_pose=R_pose,
            R_predicted=R_pred,
            points=lp,
            nodes=nodes,
            window=w,
            element=el,
            status=status,
            reason=reason,
            frame=fr.index,
            t_s=fr.t_s,
            pose_source=source,
            scale=scale,
        )
        rel = Path(cam.name) / f"{fr.index:06d}.png"
        _imwrite(tmp / rel, panel)
        panels.append(panel)
        overlays[cam.name] = dataclasses.replace(ov, grid_pose=(), grid_predicted=())
        paths[cam.name] = rel
    return panels, overlays, paths


def _nothing_drawn(records: list) -> str:
    """Why no frame could be drawn, for the error of :func:`write_inspection`."""
    if not records:
        return "no frame could be drawn: no frame was selected"
    first = f" (first: {records[0].reason})" if records[0].reason else ""
    return f"no frame could be drawn: none of the {len(records)} frames selected had a readable image{first}"


def write_inspection(
    rig: Rig,
    frames: Iterable,
    out_dir: str | Path,
    *,
    draw=None,
    tracker: Tracker | None = None,
    each: bool = False,
    poses: dict | None = None,
    force: bool = False,
    scale: int = 4,
    video_fps: float = 10.0,
    progress: bool = False,
    total: int | None = None,
    poses_name: str = "poses.csv",
) -> tuple[InspectSummary, list[FrameRecord]]:
    """Draw a sequence's frames (:func:`draw_sensor`) and write them to ``out_dir``.

    Parameters
    ----------
    rig : Rig
    frames : iterable of :class:`gridvision.io.Frame`
        In frame order.
    out_dir : path
        Built under a temporary name and renamed into place when complete
        (:func:`gridvision.io.staged_directory`): an existing non-empty folder only with ``force``.
    draw : collection of int, optional
        Frame numbers to draw (default all); iteration stops after the last.
    tracker : Tracker, optional
        Recovery mode: every frame up to the last drawn is stepped through it (tracking needs
        the history); drawn are its prediction, its estimate and the points measured at the
        estimate (at the prediction when there is none).  ``each``: a fresh tracker per frame
        (every frame acquired on its own).
    poses : dict, optional
        Poses mode (:func:`read_poses`): the frame's row is drawn instead (its pose, status,
        reason, windows, elements) with the points measured at its pose.  Exactly one of
        ``tracker`` and ``poses``.
    scale, video_fps
        Upscaling (nearest) and the video's frame rate (Hz).
    progress, total
        A tqdm bar on stderr over the frames stepped (``total`` of them).

    Raises ValueError (nothing written) when no frame had an image to draw.
    """
    from tqdm import tqdm

    _check_inspection(tracker, poses, video_fps)
    t0 = time.perf_counter()
    config = tracker.config if tracker is not None else RecoverConfig()
    want = None if draw is None else {int(f) for f in draw}
    last = max(want) if want else None
    records: list[FrameRecord] = []
    thumbs: list[tuple] = []  # (position among the frames drawn, thumbnail)
    stride, stepped, drawn_with_image = 1, 0, 0
    with gio.staged_directory(out_dir, force=force) as tmp:
        for c in rig.cameras:
            (tmp / c.name).mkdir()
        video = _Video(tmp, video_fps)
        bar = tqdm(total=total, unit="frame", file=sys.stderr, disable=None if progress else True)
        t_prev = None
        try:
            for fr in frames:
                if last is not None and fr.index > last:
                    break
                wanted = want is None or fr.index in want
                R_pred = None
                if tracker is not None:
                    if each:
                        tracker = Tracker(rig, config)
                    R_pred, drawn = _recovered_frame(tracker, fr)
                    stepped += 1
                else:
                    if not wanted:
                        continue
                    drawn = _poses_frame(poses, fr, poses_name)
                status, reason, R_pose, windows, elements, source = drawn
                bar.update(1)
                dt = config.frame_dt_s or (fr.t_s - t_prev if t_prev is not None and fr.t_s > t_prev else 1 / 30.0)
                t_prev = fr.t_s
                if not wanted:
                    continue
                panels, overlays, paths = _draw_panels(
                    rig, fr, windows, elements, R_pose, R_pred, dt, config, status, reason, source, scale, tmp
                )
                drawn_with_image += bool(fr.images)
                video.add(_side_by_side(panels, gap_px=4))
                if len(records) % stride == 0:
                    thumbs.append((len(records), _thumbnail(panels, list(overlays.values()), rig, fr.index, status)))
                    thumbs, stride = _thinned(thumbs, stride)
                records.append(FrameRecord(fr.index, fr.t_s, status, reason, source, overlays, paths, R_pose, R_pred))
        finally:
            bar.close()
            video.close()
            if hasattr(frames, "close"):
                frames.close()  # a generator's open readers (videos) are closed now
        if drawn_with_image == 0:
            raise ValueError(_nothing_drawn(records))
        _imwrite(tmp / "contact_sheet.png", _contact_sheet([t for _, t in _sheet_thumbs(thumbs)]))
        video_name = None if video.path is None else video.path.name
    return _inspect_summary(Path(out_dir), records, stepped, video_name, video.note, t0), records


def _check_inspection(tracker, poses, video_fps: float) -> None:
    """Refuse (ValueError) anything but exactly one of tracker and poses, or a video rate that is not > 0."""
    if (tracker is None) == (poses is None):
        raise ValueError("write_inspection: give exactly one of tracker (recover) and poses (a poses CSV)")
    if not (np.isfinite(video_fps) and video_fps > 0):
        raise ValueError(f"video frame rate {video_fps:g}: expected a number > 0")


def _recovered_frame(tracker: Tracker, fr) -> tuple:
    """Step ``tracker`` through frame ``fr``: (prediction, (status, reason, R_pose, windows, elements, source))."""
    from ..encoder.sequence import drive

    R_pred = tracker.predict(fr.t_s)
    est = next(drive([fr], {"inspect": tracker})).estimates["inspect"]
    status, reason, R_pose = est.status, est.reason, est.R_stator_from_rotor
    windows, elements = est.windows, est.elements
    source = "recovered" if R_pose is not None else ("predicted" if R_pred is not None else "none")
    return R_pred, (status, reason, R_pose, windows, elements, source)


def _poses_frame(poses: dict, fr, poses_name: str) -> tuple:
    """Frame ``fr``'s row of a poses CSV: (status, reason, R_pose, windows, elements, source), its problems added."""
    row = poses.get(fr.index)
    if row is None:
        status, reason, R_pose, windows, elements = (
            "",
            f"frame {fr.index} is not in {poses_name}",
            None,
            {},
            {},
        )
    else:
        status, reason, R_pose = row.status, row.reason, row.R_stator_from_rotor
        windows, elements = row.windows, row.elements
    new = [p for p in fr.problems if p not in reason]
    if new:
        reason = "; ".join([*new, reason]).strip("; ")
    source = poses_name if R_pose is not None else "none"
    return status, reason, R_pose, windows, elements, source


def _thinned(thumbs: list, stride: int) -> tuple[list, int]:
    """(thumbs, stride), thinned to every (2 stride)-th frame drawn once over twice the contact sheet's size."""
    if len(thumbs) > 2 * CONTACT_SHEET_MAX:
        # memory stays bounded: thin to every (2 stride)-th frame drawn, evenly
        stride *= 2
        thumbs = [t for t in thumbs if t[0] % stride == 0]
    return thumbs, stride


def _sheet_thumbs(thumbs: list) -> list:
    """At most :data:`CONTACT_SHEET_MAX` of the (position, thumbnail) pairs, evenly spread."""
    if len(thumbs) > CONTACT_SHEET_MAX:
        pick = np.unique(np.linspace(0, len(thumbs) - 1, CONTACT_SHEET_MAX).round().astype(int))
        thumbs = [thumbs[i] for i in pick]
    return thumbs


def _inspect_summary(out: Path, records: list, stepped: int, video_name, note: str, t0: float) -> InspectSummary:
    """The :class:`InspectSummary` of a finished inspection (statuses counted, time since ``t0``)."""
    counts = dict(collections.Counter(r.status or "-" for r in records))
    return InspectSummary(
        out,
        len(records),
        stepped,
        counts,
        None if video_name is None else out / video_name,
        note,
        time.perf_counter() - t0,
    )
