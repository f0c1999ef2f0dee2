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

from .conventions import direction_from_rotor_alpha_beta, rotor_alpha_beta_from_direction
from .rig import Camera, GridSpec, Window

__all__ = ["LinePoints", "Nodes", "predict_sites", "measure_lines", "nodes_from_lines", "count_nodes",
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
    darkness and width and so reads grey and width codes.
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

    def __len__(self) -> int:
        return len(self.family)

    def subset(self, keep: np.ndarray) -> LinePoints:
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
    """Line index ranges (k0..k1, list of j) that can appear in the window at pose R."""
    d = _window_probe_dirs(camera, window)
    if len(d) == 0:
        return np.arange(0), np.arange(0)
    d_rotor = d @ R  # rows: R^T p
    alpha, beta = rotor_alpha_beta_from_direction(d_rotor)
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    k = np.arange(max(1, int(np.floor(alpha.min() / da)) - 1),
                  min(grid.n_alpha_lines, int(np.ceil(alpha.max() / da)) + 1) + 1)
    n_b = grid.n_beta_lines
    if alpha.min() < 2 * da or alpha.max() > np.pi - 2 * da:   # a pole is in view
        j = np.arange(n_b)
    else:
        b0 = beta[len(beta) // 2]
        rel = np.angle(np.exp(1j * (beta - b0)))
        j = np.arange(int(np.floor((b0 + rel.min()) / db)) - 1,
                      int(np.ceil((b0 + rel.max()) / db)) + 2) % n_b
        j = np.unique(j)
    return k, j


_SITE_CACHE: dict = {}


def _site_geometry(grid: GridSpec, ks: np.ndarray, js: np.ndarray):
    """Rotor-frame sites of the edges of alpha-lines ks and beta-lines js (pose-independent,
    cached): family, index, edge, frac and unit directions of each site and of a point 1e-4 rad
    further along its line."""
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
    out = (family, index, edge, frac, d1, d2)
    _SITE_CACHE[key] = out
    return out


def predict_sites(camera: Camera, R_stator_from_rotor: np.ndarray, grid: GridSpec,
                  radius_mm: float, window: Window, margin_px: float):
    """Sites to sample: every visible grid edge at :data:`SITE_FRACTIONS`.

    Returns (uv_px (n, 2), normal_px (n, 2), family (n,), index (n,), edge (n,), frac (n,)),
    keeping sites whose whole profile (``margin_px`` either side) lies inside the window.
    """
    R = np.asarray(R_stator_from_rotor, float)
    ks, js = _index_ranges(camera, R, grid, window)
    if len(ks) == 0 or len(js) == 0:
        e = np.zeros((0, 2))
        return e, e, np.zeros(0, int), np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    family, index, edge, frac, d1, d2 = _site_geometry(grid, ks, js)
    # rotor -> stator for both the sites and points a step along their lines, in one product
    p12 = np.concatenate([d1, d2]) @ (R.T * radius_mm)
    p, p2 = p12[: len(d1)], p12[len(d1):]
    uv, z = camera.project(p)
    uv2, _ = camera.project(p2)
    facing = np.einsum("ij,ij->i", p, camera.center_stator_mm - p) > 0
    t = uv2 - uv
    t /= np.linalg.norm(t, axis=1, keepdims=True) + 1e-300
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1)
    m = margin_px + 1.0
    inside = (facing & (z > 0) & (uv[:, 0] - m * np.abs(normal[:, 0]) >= window.col0)
              & (uv[:, 0] + m * np.abs(normal[:, 0]) <= window.col1)
              & (uv[:, 1] - m * np.abs(normal[:, 1]) >= window.row0)
              & (uv[:, 1] + m * np.abs(normal[:, 1]) <= window.row1))
    return uv[inside], normal[inside], family[inside], index[inside], edge[inside], frac[inside]


# --------------------------------------------------------------------------- measurement


def _profile_centroids(img: np.ndarray, origin: tuple[int, int], uv: np.ndarray,
                       normal: np.ndarray, half_len_px: float, line_px: float):
    """Ink centroid along each site's normal -> (offset_px, contrast, area_px, ok), each (n,)."""
    import cv2

    step = 0.25
    s = np.arange(-half_len_px, half_len_px + 1e-9, step, dtype=np.float32)
    x = (uv[:, 0:1] - origin[1] + s[None, :] * normal[:, 0:1]).astype(np.float32)
    y = (uv[:, 1:2] - origin[0] + s[None, :] * normal[:, 1:2]).astype(np.float32)
    prof = cv2.remap(img, x, y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    n, m = prof.shape
    q = max(1, m // 5)
    part = np.partition(prof, m - q, axis=1)
    bg = part[:, m - q:].mean(axis=1)                     # local background: brightest fifth
    ink = bg[:, None] - prof
    sm = ink.copy()
    sm[:, 1:-1] = 0.25 * ink[:, :-2] + 0.5 * ink[:, 1:-1] + 0.25 * ink[:, 2:]
    peak_i = np.argmax(sm, axis=1)
    peak = sm[np.arange(n), peak_i]
    hw = 0.5 * line_px + 2.0
    centre = s[peak_i]
    for _ in range(2):   # centroid in a window re-centred on the estimate
        w = np.clip(ink - 0.2 * peak[:, None], 0.0, None)
        w *= np.abs(s[None, :] - centre[:, None]) <= hw
        tot = w.sum(axis=1)
        centre = np.where(tot > 0, (w * s[None, :]).sum(axis=1) / np.maximum(tot, 1e-12), centre)
    contrast = peak / np.maximum(bg, 1e-6)
    area = (np.clip(ink, 0.0, None) * (np.abs(s[None, :] - centre[:, None]) <= hw)).sum(axis=1) \
        * step / np.maximum(bg, 1e-6)
    ok = (tot > 0) & (np.abs(centre) < half_len_px - hw * 0.5) & (bg < 0.985)
    return centre, contrast, area, ok


def measure_lines(img_window: np.ndarray, window: Window, camera: Camera,
                  R_stator_from_rotor: np.ndarray, grid: GridSpec, radius_mm: float,
                  search_px: float, line_px: float, min_contrast: float = 0.15) -> LinePoints:
    """Measure centre-line points near their predicted places (tracking mode).

    ``img_window``: the window's pixels as fractions of full scale (``normalise_image``);
    ``search_px``: how far a line may be from its prediction (the patent's r_m);
    ``line_px``: the line's width in pixels.  Sites whose profile is flat, saturated (a
    specular highlight) or whose centroid runs to the end of the profile are dropped.
    """
    half = search_px + 0.5 * line_px + 2.5
    uv, nrm, fam, idx, edge, frac = predict_sites(camera, R_stator_from_rotor, grid, radius_mm,
                                                  window, half)
    if len(uv) == 0:
        e = np.zeros((0, 2))
        z = np.zeros(0)
        return LinePoints(e, z.astype(int), z.astype(int), z.astype(int), z, e, z, z, z)
    off, con, area, ok = _profile_centroids(img_window, (window.row0, window.col0), uv, nrm, half,
                                      line_px)
    if ok.any():
        ok &= con > max(min_contrast, 0.35 * np.median(con[ok]))
    keep = ok
    meas = uv + off[:, None] * nrm
    return LinePoints(meas[keep], fam[keep], idx[keep], edge[keep], frac[keep], nrm[keep],
                      off[keep], con[keep], area[keep])


def _node_groups(lp: LinePoints, n_beta_lines: int):
    """Each site lies on an edge between two nodes: its (node, family) keys, along-line
    parameter t (node at 0, t in (-1, 1)) and offsets, for both end nodes."""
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
    ``min_sites`` sites each): the nodes :func:`nodes_from_lines` locates, without locating."""
    if len(lp) == 0:
        return 0
    uniq, inv, _, _, both = _node_groups(lp, n_beta_lines)
    good = uniq[both & (np.bincount(inv, minlength=len(uniq)) >= min_sites)]
    return len(np.intersect1d(good[good % 2 == ALPHA] // 2, good[good % 2 == BETA] // 2))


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
