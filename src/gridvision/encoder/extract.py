"""Windowed feature extraction: alpha/beta centre-line points and grid nodes.

Two modes share the output types:

* **Tracking** (:func:`measure_lines`): with a predicted pose, every grid edge (the piece of a
  line between two nodes) expected inside the readout window is sampled at a few sites; across
  the line at each site the window is sampled along the image normal (bilinear, compiled)
  within a search half-length (the patent's bounded search radius r_m plus the line's width),
  and the ink centroid gives the subpixel centre-line point.  Each point keeps its identity
  (family, line index) from the prediction.  Nodes are the intersections of the locally fitted
  alpha- and beta-lines (:func:`nodes_from_lines`).
* **Acquisition** (:func:`detect_nodes`): without a pose, ridge filtering (Hessian of a
  Gaussian, :func:`ridge_strength`) and a skeleton (scikit-image) find the lines and their
  junctions over the full frame, with pixel-level positions for the identification search in
  :mod:`gridvision.encoder.identify`.

All positions are full-frame pixel coordinates (integer at pixel centres), whatever window the
image holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core import kernels as _k
from ..core.conventions import direction_from_rotor_alpha_beta
from ..rig.camera import Camera
from ..rig.spec import GridSpec
from ..rig.window import Window

__all__ = [
    "LinePoints",
    "Nodes",
    "measure_lines",
    "nodes_from_lines",
    "count_nodes",
    "kernel_camera",
    "detect_nodes",
    "ridge_strength",
    "normalise_image",
    "SITE_FRACTIONS",
]

ALPHA, BETA = 0, 1
#: where along each grid edge (as a fraction of the cell) lines are sampled: away from the
#: crossings at 0 and 1, where the other family's ink would bias the centroid
SITE_FRACTIONS = np.array([0.22, 0.36, 0.5, 0.64, 0.78])


@dataclass(frozen=True)
class LinePoints:
    """Measured centre-line points of one sensor.

    uv_px : (n, 2) full-frame pixel positions; family : (n,) 0 = alpha-line, 1 = beta-line;
    index : (n,) line index k (alpha) or j (beta); edge : (n,) the other index (the cell along
    the line, j for alpha sites, k for beta sites); frac : (n,) site position along the edge in
    cells; normal_px : (n, 2) unit image normal used; offset_px : (n,) measured minus predicted
    position along the normal; contrast : (n,) ink depth as a fraction of the local background;
    area_px : (n,) ink area across the line (depth fraction x px), which grows with the line's
    darkness and width and so reads grey and width codes; d_stator : (n, 3) unit stator
    direction of the sphere point each measured pixel sees; mm_per_px : (n,) surface distance of
    one pixel along the normal there.
    """

    uv_px: np.ndarray
    family: np.ndarray
    index: np.ndarray
    edge: np.ndarray
    frac: np.ndarray
    normal_px: np.ndarray
    offset_px: np.ndarray
    contrast: np.ndarray
    area_px: np.ndarray
    d_stator: np.ndarray
    mm_per_px: np.ndarray

    def __len__(self) -> int:
        return len(self.family)

    def subset(self, keep: np.ndarray) -> LinePoints:
        """The points selected by ``keep`` (a boolean mask or indices) in every field."""
        return LinePoints(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))


@dataclass(frozen=True)
class Nodes:
    """Grid nodes of one sensor: uv_px (n, 2), k (n,), j (n,), sigma_px (n,) 1-sigma position
    uncertainty from the scatter of the line points that define them."""

    uv_px: np.ndarray
    k: np.ndarray
    j: np.ndarray
    sigma_px: np.ndarray

    def __len__(self) -> int:
        return len(self.k)


def normalise_image(img: np.ndarray, bit_depth: int) -> np.ndarray:
    """Frame as float32 fractions of full scale (8-bit and 10/12/16-bit raw DN alike)."""
    return img.astype(np.float32) * np.float32(1.0 / (2**bit_depth - 1))


# --------------------------------------------------------------------------- prediction


_CAMERA_CACHE: dict = {}


def kernel_camera(camera: Camera) -> np.ndarray:
    """The camera as the compiled kernels take it, ``(23,)`` float64: pinhole C_stator_mm (3),
    R_stator_from_cam row-major (9), fx, fy, cx, cy (px), lens code (0 none, 1 pinhole, 2
    fisheye), distortion coefficients (5), r2_limit (:attr:`Camera.r2_limit`).  Computed once per
    camera (a small per-process cache)."""
    hit = _CAMERA_CACHE.get(id(camera))
    if hit is not None and hit[0] is camera:
        return hit[1]
    code, dist = camera.kernel_lens
    v = np.concatenate(
        [
            camera.center_stator_mm,
            np.asarray(camera.R_stator_from_cam, float).ravel(),
            [camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, float(code)],
            dist,
            [camera.r2_limit],
        ]
    ).astype(float)
    if len(_CAMERA_CACHE) > 256:
        _CAMERA_CACHE.clear()
    _CAMERA_CACHE[id(camera)] = (camera, v)
    return v


_GRID_CACHE: dict = {}


def _grid_constants(grid: GridSpec) -> tuple[float, float, int, int]:
    """(d_alpha rad, d_beta rad, n_alpha_lines, n_beta_lines) of a grid (cached per grid)."""
    hit = _GRID_CACHE.get(id(grid))
    if hit is not None and hit[0] is grid:
        return hit[1]
    out = (math.radians(grid.d_alpha_deg), math.radians(grid.d_beta_deg), grid.n_alpha_lines, grid.n_beta_lines)
    if len(_GRID_CACHE) > 256:
        _GRID_CACHE.clear()
    _GRID_CACHE[id(grid)] = (grid, out)
    return out


def _index_ranges(camera: Camera, R: np.ndarray, grid: GridSpec, window: Window):
    """Line index ranges that can appear in the window at pose R -- the grid angles of a 5 x 5
    lattice of the window's rays, widened by one line each side -- as a key ``(k_lo, k_hi,
    j_lo, n_j)``: alpha-lines k_lo..k_hi, beta-lines j_lo, j_lo + 1, ... (n_j of them, modulo
    n_beta); None when nothing is in view."""
    da, db, n_a, n_b = _grid_constants(grid)
    k_lo, k_hi, j_lo, j_hi, pole = _k.window_index_ranges(
        window.row0, window.row1, window.col0, window.col1, kernel_camera(camera), camera.radius_mm, R, da, db, n_a, n_b
    )
    if k_hi < k_lo:
        return None
    if pole or j_hi - j_lo + 1 >= n_b:
        return k_lo, k_hi, 0, n_b
    return k_lo, k_hi, j_lo % n_b, j_hi - j_lo + 1


_SITE_CACHE: dict = {}


def _site_geometry(grid: GridSpec, ranges):
    """Rotor-frame sites of the edges of the alpha- and beta-lines of ``ranges``
    (:func:`_index_ranges`; pose-independent, cached): family, index, edge, frac, and the unit
    directions of every site followed by those of a point 1e-4 rad further along each site's
    line, (2n, 3)."""
    key = (grid.d_alpha_deg, grid.d_beta_deg, ranges)
    hit = _SITE_CACHE.get(key)
    if hit is not None:
        return hit
    k_lo, k_hi, j_lo, n_j = ranges
    ks = np.arange(k_lo, k_hi + 1)
    js = np.arange(j_lo, j_lo + n_j) % grid.n_beta_lines
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    f = SITE_FRACTIONS
    # alpha-line k sampled between beta j and j + 1
    K, J, F = np.meshgrid(ks, js, f, indexing="ij")
    a_al, b_al = K * da, (J + F) * db
    # beta-line j sampled between alpha k and k + 1 (k + 1 may be the pole: skip those)
    K2, J2, F2 = np.meshgrid(ks[ks < grid.n_alpha_lines + 1], js, f, indexing="ij")
    a_be, b_be = (K2 + F2) * da, J2 * db
    alpha = np.concatenate([a_al.ravel(), a_be.ravel()])
    beta = np.concatenate([b_al.ravel(), b_be.ravel()])
    family = np.concatenate([np.full(a_al.size, ALPHA), np.full(a_be.size, BETA)]).astype(np.int64)
    index = np.concatenate([K.ravel(), J2.ravel()]).astype(np.int64)
    edge = np.concatenate([J.ravel(), K2.ravel()]).astype(np.int64)
    frac = np.concatenate([F.ravel(), F2.ravel()])
    step = 1e-4
    d1 = direction_from_rotor_alpha_beta(alpha, beta)
    d2 = direction_from_rotor_alpha_beta(
        alpha + np.where(family == BETA, step, 0.0), beta + np.where(family == ALPHA, step, 0.0)
    )
    if len(_SITE_CACHE) > 512:
        _SITE_CACHE.clear()
    out = (family, index, edge, frac, np.ascontiguousarray(np.concatenate([d1, d2])))
    _SITE_CACHE[key] = out
    return out


def _empty_lines() -> LinePoints:
    e2, e3, z = np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0)
    zi = z.astype(int)
    return LinePoints(e2, zi, zi, zi, z, e2, z, z, z, e3, z)


def measure_lines(
    img_window: np.ndarray,
    window: Window,
    camera: Camera,
    R_stator_from_rotor: np.ndarray,
    grid: GridSpec,
    radius_mm: float,
    search_px: float,
    line_px: float,
    min_contrast: float = 0.15,
    faint_fraction: float = 0.35,
    *,
    image_window: Window | None = None,
    bit_depth: int | None = None,
) -> LinePoints:
    """Measure centre-line points near their predicted places (tracking mode).

    Sites: every grid edge expected in the window at :data:`SITE_FRACTIONS`, predicted at
    ``R_stator_from_rotor``; each is sampled across its line along the image normal (0.25 px
    steps, bilinear) within ``search_px`` (the patent's r_m) plus the line's half width and a
    margin, and the ink centroid (ink = local background, the profile's brightest fifth, minus
    the profile; weights above 20 % of the peak, in a window of the line's width re-centred
    twice) gives the centre-line point.  Sites whose profile leaves the window, is saturated
    (a specular highlight, background >= 98.5 % of full scale), flat, or whose centroid runs to
    the end of the profile are dropped, and so are sites far fainter than the median (dust,
    shadow: below ``faint_fraction`` of it).

    ``img_window``: the window's pixels as fractions of full scale (:func:`normalise_image`);
    or, with ``bit_depth``, as read (raw DN, not copied).  ``image_window``: the part of the
    sensor that ``img_window`` covers when it is more than ``window`` (a whole frame: the
    window is read from it in place).
    """
    R = _k.as_matrix(R_stator_from_rotor)
    ranges = _index_ranges(camera, R, grid, window)
    if ranges is None:
        return _empty_lines()
    if image_window is not None and image_window != window:
        o = image_window
        img_window = img_window[
            window.row0 - o.row0 : window.row1 - o.row0 + 1, window.col0 - o.col0 : window.col1 - o.col0 + 1
        ]
    if img_window.size == 0:
        return _empty_lines()
    if bit_depth is None:
        scale = np.float32(1.0)
        if img_window.dtype != np.float32:
            img_window = img_window.astype(np.float32)
    else:
        scale = np.float32(1.0 / (2**bit_depth - 1))
    family, index, edge, frac, d12 = _site_geometry(grid, ranges)
    half = search_px + 0.5 * line_px + 2.5
    geom = np.array(
        [window.row0, window.col0, window.row1, window.col1, radius_mm, half, line_px, min_contrast, faint_fraction],
        float,
    )
    return LinePoints(
        *_k.measure_sites(
            _k.fractions(img_window, scale), geom, kernel_camera(camera), d12, R, family, index, edge, frac
        )
    )


def _node_groups(lp: LinePoints, n_beta_lines: int):
    """Each site lies on an edge between two nodes: its (node, family) keys, along-line
    parameter t (node at 0, t in (-1, 1)) and offsets, for both end nodes; ``both_sides`` per
    unique key says whether sites lie on both sides of the node."""
    is_a = lp.family == ALPHA
    k = np.concatenate([np.where(is_a, lp.index, lp.edge), np.where(is_a, lp.index, lp.edge + 1)])
    j = np.concatenate([np.where(is_a, lp.edge, lp.index), np.where(is_a, lp.edge + 1, lp.index)]) % n_beta_lines
    t = np.concatenate([lp.frac, lp.frac - 1.0])
    fam = np.concatenate([lp.family, lp.family])
    off = np.concatenate([lp.offset_px, lp.offset_px])
    key = (k * n_beta_lines + j) * 2 + fam
    uniq, inv = np.unique(key, return_inverse=True)
    n = len(uniq)
    both_sides = (np.bincount(inv, t > 0, n) > 0) & (np.bincount(inv, t < 0, n) > 0)
    return uniq, inv, t, off, both_sides


def count_nodes(lp: LinePoints, n_beta_lines: int, min_sites: int = 3) -> int:
    """Nodes whose alpha- and beta-line were both measured on both sides of them (at least
    ``min_sites`` sites each): the nodes :func:`nodes_from_lines` locates, without locating
    them (dense counts over the node keys, compiled)."""
    if len(lp) == 0:
        return 0
    return int(
        _k.count_nodes(
            np.asarray(lp.family, np.int64),
            np.asarray(lp.index, np.int64),
            np.asarray(lp.edge, np.int64),
            np.asarray(lp.frac, float),
            int(n_beta_lines),
            int(min_sites),
        )
    )


def nodes_from_lines(
    lp: LinePoints,
    camera: Camera,
    R_stator_from_rotor: np.ndarray,
    grid: GridSpec,
    radius_mm: float,
    min_sites: int = 3,
) -> Nodes:
    """Nodes as intersections of the locally fitted lines (vectorised).

    Each site lies on an edge next to two nodes; for every (node, family) the site offsets
    from the prediction are fitted linearly in the along-line parameter and evaluated at the
    node, and the two normal offsets give the node's displacement from its prediction under
    ``R_stator_from_rotor`` (the pose the sites were predicted from).  Only nodes with sites
    on both sides along both lines are returned, so positions are interpolated.
    """
    n_b = grid.n_beta_lines
    if len(lp) == 0:
        e = np.zeros((0, 2))
        return Nodes(e, np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    uniq, inv, t, off, both = _node_groups(lp, n_b)
    S1 = np.bincount(inv, minlength=len(uniq))
    St = np.bincount(inv, t, len(uniq))
    Stt = np.bincount(inv, t * t, len(uniq))
    So = np.bincount(inv, off, len(uniq))
    Sto = np.bincount(inv, t * off, len(uniq))
    det = S1 * Stt - St**2
    ok = (S1 >= min_sites) & (det > 1e-9) & both  # interpolated, never extrapolated
    icpt = np.where(ok, (Stt * So - St * Sto) / np.where(ok, det, 1.0), np.nan)
    slope = np.where(ok, (S1 * Sto - St * So) / np.where(ok, det, 1.0), 0.0)
    # scatter about the fit, for the node uncertainty
    res = off - (icpt[inv] + slope[inv] * t)
    var = np.bincount(inv, np.nan_to_num(res) ** 2, len(uniq)) / np.maximum(S1 - 2, 1)
    node_key = uniq // 2
    fam_u = uniq % 2
    nodes, ia, ib = np.intersect1d(node_key[fam_u == ALPHA], node_key[fam_u == BETA], return_indices=True)
    ia = np.flatnonzero(fam_u == ALPHA)[ia]
    ib = np.flatnonzero(fam_u == BETA)[ib]
    good = np.isfinite(icpt[ia]) & np.isfinite(icpt[ib])
    nodes, ia, ib = nodes[good], ia[good], ib[good]
    k = nodes // n_b
    j = nodes % n_b
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    R = np.asarray(R_stator_from_rotor, float)
    step = 1e-4
    pts = (
        np.stack(
            [
                direction_from_rotor_alpha_beta(k * da, j * db),
                direction_from_rotor_alpha_beta(k * da, j * db + step),
                direction_from_rotor_alpha_beta(k * da + step, j * db),
            ]
        )
        @ R.T
        * radius_mm
    )
    uv0, _ = camera.project(pts[0])
    ta = camera.project(pts[1])[0] - uv0
    tb = camera.project(pts[2])[0] - uv0
    na = np.stack([-ta[:, 1], ta[:, 0]], 1) / np.linalg.norm(ta, axis=1, keepdims=True)
    nb = np.stack([-tb[:, 1], tb[:, 0]], 1) / np.linalg.norm(tb, axis=1, keepdims=True)
    A = np.stack([na, nb], axis=1)  # (n, 2, 2)
    rhs = np.stack([icpt[ia], icpt[ib]], axis=1)
    disp = np.linalg.solve(A, rhs[..., None])[..., 0]
    sig = np.sqrt(
        (var[ia] / np.maximum(S1[ia], 1) + var[ib] / np.maximum(S1[ib], 1)) / np.maximum(np.abs(np.linalg.det(A)), 1e-3)
    )
    return Nodes(uv0 + disp, k.astype(int), j.astype(int), sig)


# --------------------------------------------------------------------------- acquisition


def ridge_strength(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Minus the smaller eigenvalue of the image's Hessian at scale ``sigma_px`` (px), per pixel,
    of a float image (float32 or float64; same dtype out): large on a bright ridge (here: a
    line's ink).  The Hessian is finite differences of the image smoothed by a Gaussian (zero
    outside), for float images exactly what
    ``skimage.feature.hessian_matrix(image, sigma, order="rc", use_gaussian_derivatives=False)``
    and ``hessian_matrix_eigvals`` compute (``tests/encoder/test_extract.py`` holds them equal);
    written out here because importing ``skimage.feature`` imports ``scipy.stats``, 0.6 s of
    every command's start."""
    from scipy import ndimage

    g = ndimage.gaussian_filter(image, sigma_px, mode="constant", cval=0.0, truncate=4.0)
    g_r, g_c = np.gradient(g)
    h_rr, h_rc, h_cc = np.gradient(g_r, axis=0), np.gradient(g_r, axis=1), np.gradient(g_c, axis=1)
    return -((h_rr + h_cc) / 2 - np.sqrt(h_rc**2 + ((h_rr - h_cc) / 2) ** 2))


def detect_nodes(img_window: np.ndarray, window: Window, line_px: float, min_separation_px: float = 6.0) -> np.ndarray:
    """Grid-line junctions without any pose (acquisition), ``(n, 2)`` full-frame uv, about 1 px.

    Ink is the image below its local background (a morphological closing removes the thin
    dark lines); a Hessian ridge filter (:func:`ridge_strength`) at the line's scale marks
    line pixels; the skeleton's branch points, merged within
    ``min_separation_px``, are the junctions.
    """
    import cv2
    from skimage.morphology import skeletonize

    k = int(2 * np.ceil(line_px) + 3) | 1
    bg = cv2.morphologyEx(img_window, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    ink = np.clip(bg - img_window, 0, None) / np.maximum(bg, 1e-3)
    sigma = max(0.8, line_px / (2 * np.sqrt(3)))
    ridge = ridge_strength(ink, sigma)
    thr = 0.25 * np.percentile(ridge, 99.5)
    mask = ridge > thr
    skel = skeletonize(mask)
    nb = cv2.filter2D(skel.astype(np.uint8), -1, np.ones((3, 3), np.float32), borderType=cv2.BORDER_CONSTANT)
    junction = skel & (nb >= 4)  # itself plus three or more neighbours
    ys, xs = np.nonzero(junction)
    if len(xs) == 0:
        return np.zeros((0, 2))
    pts = np.stack([xs, ys], 1).astype(float)
    # merge clusters of junction pixels (a crossing gives two branch points a few px apart)
    from scipy.cluster.hierarchy import fcluster, linkage

    if len(pts) > 1:
        lab = fcluster(linkage(pts, "single"), min_separation_px, "distance")
        pts = np.array([pts[lab == c].mean(axis=0) for c in np.unique(lab)])
    pts[:, 0] += window.col0
    pts[:, 1] += window.row0
    return pts
