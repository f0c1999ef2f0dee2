"""Windowed feature extraction: alpha/beta centre-line points and grid nodes.

Two modes share the output types:

* **Tracking** (:func:`measure_lines`): with a predicted pose, every grid edge (the piece of a
  line between two nodes) expected inside the readout window is sampled at a few sites; across
  the line at each site the window is sampled along the image normal (``cv2.remap``, bilinear)
  within a search half-length (the patent's bounded search radius r_m plus the line's width),
  and the ink centroid gives the subpixel centre-line point.  Each point keeps its identity
  (family, line index) from the prediction.  Nodes are the intersections of the locally fitted
  alpha- and beta-lines (:func:`nodes_from_lines`).
* **Acquisition** (:func:`detect_nodes`): without a pose, ridge filtering (Hessian of a
  Gaussian, scikit-image) and a skeleton find the lines and their junctions over the full frame,
  with pixel-level positions for the identification search in :mod:`gridvision.identify`.

All positions are full-frame pixel coordinates (integer at pixel centres), whatever window the
image holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Camera
from .conventions import direction_from_rotor_alpha_beta
from .rig import GridSpec
from .window import Window

__all__ = ["LinePoints", "Nodes", "measure_lines", "nodes_from_lines", "count_nodes",
           "detect_nodes", "normalise_image", "SITE_FRACTIONS"]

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


_PROBE_CACHE: dict = {}


def _window_probe_dirs(camera: Camera, window: Window) -> np.ndarray:
    """Unit stator directions of a 5 x 5 lattice of the window's rays (pose-independent, so
    computed once per camera and window and kept in a small per-process cache)."""
    key = (id(camera), window)
    hit = _PROBE_CACHE.get(key)
    if hit is not None and hit[0] is camera:
        return hit[1]
    rows = np.linspace(window.row0, window.row1, 5)
    cols = np.linspace(window.col0, window.col1, 5)
    uu, vv = np.meshgrid(cols, rows)
    p, rng = camera.intersect_sphere(np.stack([uu.ravel(), vv.ravel()], -1))
    d = p[np.isfinite(rng)] / camera.radius_mm
    if len(_PROBE_CACHE) > 256:
        _PROBE_CACHE.clear()
    _PROBE_CACHE[key] = (camera, d)
    return d


def _index_ranges(camera: Camera, R: np.ndarray, grid: GridSpec, window: Window):
    """Line index ranges (alpha-lines k, beta-lines j) that can appear in the window at pose R:
    the grid angles of a lattice of the window's rays, widened by one line each side."""
    from ._kernels import index_ranges

    d = _window_probe_dirs(camera, window)
    if len(d) == 0:
        return np.arange(0), np.arange(0)
    k_lo, k_hi, j_lo, j_hi, pole = index_ranges(d, np.ascontiguousarray(R, float),
                                                np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg),
                                                grid.n_alpha_lines, grid.n_beta_lines)
    n_b = grid.n_beta_lines
    k = np.arange(k_lo, k_hi + 1)
    if pole or j_hi - j_lo + 1 >= n_b:
        return k, np.arange(n_b)
    return k, np.arange(j_lo, j_hi + 1) % n_b


_SITE_CACHE: dict = {}


def _site_geometry(grid: GridSpec, ks: np.ndarray, js: np.ndarray):
    """Rotor-frame sites of the edges of alpha-lines ks and beta-lines js (pose-independent,
    cached): family, index, edge, frac, and the unit directions of every site followed by those
    of a point 1e-4 rad further along each site's line, (2n, 3)."""
    key = (grid.d_alpha_deg, grid.d_beta_deg, grid.n_alpha_lines, ks.tobytes(), js.tobytes())
    hit = _SITE_CACHE.get(key)
    if hit is not None:
        return hit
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
    family = np.concatenate([np.full(a_al.size, ALPHA), np.full(a_be.size, BETA)])
    index = np.concatenate([K.ravel(), J2.ravel()])
    edge = np.concatenate([J.ravel(), K2.ravel()])
    frac = np.concatenate([F.ravel(), F2.ravel()])
    step = 1e-4
    d1 = direction_from_rotor_alpha_beta(alpha, beta)
    d2 = direction_from_rotor_alpha_beta(alpha + np.where(family == BETA, step, 0.0),
                                         beta + np.where(family == ALPHA, step, 0.0))
    if len(_SITE_CACHE) > 512:
        _SITE_CACHE.clear()
    out = (family, index, edge, frac, np.concatenate([d1, d2]))
    _SITE_CACHE[key] = out
    return out


def _empty_lines() -> LinePoints:
    e2, e3, z = np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0)
    zi = z.astype(int)
    return LinePoints(e2, zi, zi, zi, z, e2, z, z, z, e3, z)


def measure_lines(img_window: np.ndarray, window: Window, camera: Camera,
                  R_stator_from_rotor: np.ndarray, grid: GridSpec, radius_mm: float,
                  search_px: float, line_px: float, min_contrast: float = 0.15,
                  faint_fraction: float = 0.35) -> LinePoints:
    """Measure centre-line points near their predicted places (tracking mode).

    Sites: every grid edge expected in the window at :data:`SITE_FRACTIONS`, predicted at
    ``R_stator_from_rotor``; each is sampled across its line along the image normal (0.25 px
    steps, bilinear) within ``search_px`` (the patent's r_m) plus the line's half width and a
    margin, and the ink centroid (ink = local background, the profile's brightest fifth, minus
    the profile; weights above 20 % of the peak, in a window of the line's width re-centred
    twice) gives the centre-line point.  Sites whose profile leaves the window, is saturated
    (a specular highlight, background >= 98.5 % of full scale), flat, or whose centroid runs to
    the end of the profile are dropped, and so are sites far fainter than the median (dust,
    shadow: below ``faint_fraction`` of it).  ``img_window``: the window's pixels as fractions of
    full scale.
    """
    from ._kernels import measure_sites

    R = np.asarray(R_stator_from_rotor, float)
    ks, js = _index_ranges(camera, R, grid, window)
    if len(ks) == 0 or len(js) == 0:
        return _empty_lines()
    family, index, edge, frac, d12 = _site_geometry(grid, ks, js)
    p12 = d12 @ (R.T * radius_mm)
    n = len(family)
    half = search_px + 0.5 * line_px + 2.5
    img = np.ascontiguousarray(img_window, dtype=np.float32)
    uv, nrm, off, con, area, d_st, mmpp, ok = measure_sites(
        img, float(window.row0), float(window.col0), float(window.row1), float(window.col1),
        p12[:n], p12[n:], camera.center_stator_mm, camera.R_stator_from_cam,
        camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, *camera.kernel_lens, camera.r2_limit,
        float(radius_mm), float(half),
        float(line_px), float(min_contrast))
    if ok.any():
        ok &= con > faint_fraction * np.median(con[ok])
    return LinePoints(uv[ok], family[ok], index[ok], edge[ok], frac[ok], nrm[ok], off[ok], con[ok],
                      area[ok], d_st[ok], mmpp[ok])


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
    them (dense bincounts over the node keys)."""
    if len(lp) == 0:
        return 0
    is_a = lp.family == ALPHA
    k = np.concatenate([np.where(is_a, lp.index, lp.edge), np.where(is_a, lp.index, lp.edge + 1)])
    j = np.concatenate([np.where(is_a, lp.edge, lp.index), np.where(is_a, lp.edge + 1, lp.index)]) % n_beta_lines
    t = np.concatenate([lp.frac, lp.frac - 1.0])
    fam = np.concatenate([lp.family, lp.family])
    key = (k * n_beta_lines + j) * 2 + fam
    size = int(key.max()) + 2
    n = np.bincount(key, minlength=size)
    pos = np.bincount(key, t > 0, size) > 0
    neg = np.bincount(key, t < 0, size) > 0
    good = (n >= min_sites) & pos & neg
    good = good[: size // 2 * 2].reshape(-1, 2)
    return int((good[:, ALPHA] & good[:, BETA]).sum())


def nodes_from_lines(lp: LinePoints, camera: Camera, R_stator_from_rotor: np.ndarray,
                     grid: GridSpec, radius_mm: float, min_sites: int = 3) -> Nodes:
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
    ok = (S1 >= min_sites) & (det > 1e-9) & both   # interpolated, never extrapolated
    icpt = np.where(ok, (Stt * So - St * Sto) / np.where(ok, det, 1.0), np.nan)
    slope = np.where(ok, (S1 * Sto - St * So) / np.where(ok, det, 1.0), 0.0)
    # scatter about the fit, for the node uncertainty
    res = off - (icpt[inv] + slope[inv] * t)
    var = np.bincount(inv, np.nan_to_num(res) ** 2, len(uniq)) / np.maximum(S1 - 2, 1)
    node_key = uniq // 2
    fam_u = uniq % 2
    nodes, ia, ib = np.intersect1d(node_key[fam_u == ALPHA], node_key[fam_u == BETA],
                                   return_indices=True)
    ia = np.flatnonzero(fam_u == ALPHA)[ia]
    ib = np.flatnonzero(fam_u == BETA)[ib]
    good = np.isfinite(icpt[ia]) & np.isfinite(icpt[ib])
    nodes, ia, ib = nodes[good], ia[good], ib[good]
    k = nodes // n_b
    j = nodes % n_b
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    R = np.asarray(R_stator_from_rotor, float)
    step = 1e-4
    pts = np.stack([direction_from_rotor_alpha_beta(k * da, j * db),
                    direction_from_rotor_alpha_beta(k * da, j * db + step),
                    direction_from_rotor_alpha_beta(k * da + step, j * db)]) @ R.T * radius_mm
    uv0, _ = camera.project(pts[0])
    ta = camera.project(pts[1])[0] - uv0
    tb = camera.project(pts[2])[0] - uv0
    na = np.stack([-ta[:, 1], ta[:, 0]], 1) / np.linalg.norm(ta, axis=1, keepdims=True)
    nb = np.stack([-tb[:, 1], tb[:, 0]], 1) / np.linalg.norm(tb, axis=1, keepdims=True)
    A = np.stack([na, nb], axis=1)                       # (n, 2, 2)
    rhs = np.stack([icpt[ia], icpt[ib]], axis=1)
    disp = np.linalg.solve(A, rhs[..., None])[..., 0]
    sig = np.sqrt((var[ia] / np.maximum(S1[ia], 1) + var[ib] / np.maximum(S1[ib], 1))
                  / np.maximum(np.abs(np.linalg.det(A)), 1e-3))
    return Nodes(uv0 + disp, k.astype(int), j.astype(int), sig)


# --------------------------------------------------------------------------- acquisition


def detect_nodes(img_window: np.ndarray, window: Window, line_px: float,
                 min_separation_px: float = 6.0) -> np.ndarray:
    """Grid-line junctions without any pose (acquisition), ``(n, 2)`` full-frame uv, about 1 px.

    Ink is the image below its local background (a morphological closing removes the thin
    dark lines); a Hessian ridge filter (``skimage.feature.hessian_matrix``) at the line's
    scale marks line pixels; the skeleton's branch points, merged within
    ``min_separation_px``, are the junctions.
    """
    import cv2
    from skimage.feature import hessian_matrix, hessian_matrix_eigvals
    from skimage.morphology import skeletonize

    k = int(2 * np.ceil(line_px) + 3) | 1
    bg = cv2.morphologyEx(img_window, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    ink = np.clip(bg - img_window, 0, None) / np.maximum(bg, 1e-3)
    sigma = max(0.8, line_px / (2 * np.sqrt(3)))
    H = hessian_matrix(ink, sigma=sigma, order="rc", use_gaussian_derivatives=False)
    lam = hessian_matrix_eigvals(H)[1]   # most negative: bright ridge of ink
    ridge = -lam
    thr = 0.25 * np.percentile(ridge, 99.5)
    mask = ridge > thr
    skel = skeletonize(mask)
    nb = cv2.filter2D(skel.astype(np.uint8), -1, np.ones((3, 3), np.float32), borderType=cv2.BORDER_CONSTANT)
    junction = skel & (nb >= 4)   # itself plus three or more neighbours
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
