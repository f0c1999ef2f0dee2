"""The grid pattern: line positions, line coding, and surface reflectance in rotor coordinates.

Line k of the alpha family is the circle alpha = k * d_alpha (k = 1 .. n_alpha_lines); line j of
the beta family is the meridian beta = j * d_beta (j = 0 .. n_beta_lines - 1).  Nodes are their
crossings.  Reflectance is evaluated with an analytic prefilter: each sample averages the ink
profile over its own footprint (a box of half-width ``footprint_mm``), so a handful of samples
per pixel give smooth, unbiased line profiles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import erf

from .spec import GridSpec

__all__ = [
    "LineTable",
    "line_table",
    "de_bruijn",
    "ink_coverage",
    "reflectance",
    "defects",
    "node_angles",
    "equirectangular",
]


def de_bruijn(k: int, n: int) -> np.ndarray:
    """Cyclic de Bruijn sequence B(k, n): every length-n word over k symbols appears once.

    Standard FKM (Lyndon word) construction; length k**n, values 0..k-1.
    """
    a = [0] * k * n
    seq: list[int] = []

    def db(t: int, p: int):
        if t > n:
            if n % p == 0:
                seq.extend(a[1 : p + 1])
        else:
            a[t] = a[t - p]
            db(t + 1, p)
            for j in range(a[t - p] + 1, k):
                a[t] = j
                db(t + 1, t)

    db(1, 1)
    return np.array(seq, dtype=np.int64)


@dataclass(frozen=True)
class LineTable:
    """Per-line ink properties; index alpha lines by k (0 .. n_alpha_lines + 1, the ends are the
    poles) and beta lines by j (0 .. n_beta_lines - 1)."""

    alpha_reflectance: np.ndarray
    alpha_half_width_mm: np.ndarray
    alpha_code: np.ndarray
    beta_reflectance: np.ndarray
    beta_half_width_mm: np.ndarray
    beta_code: np.ndarray

    @property
    def uniform(self) -> bool:
        """Whether every line is printed alike (a plain grid: no codes)."""
        return bool(
            np.ptp(self.alpha_reflectance) == 0
            and np.ptp(self.beta_reflectance) == 0
            and np.ptp(self.alpha_half_width_mm) == 0
            and np.ptp(self.beta_half_width_mm) == 0
        )


def _codes(grid: GridSpec, n_lines: int, offset: int) -> np.ndarray:
    c = grid.coding
    if c.kind == "none":
        return np.zeros(n_lines, dtype=np.int64)
    if c.kind == "coarse_fine":
        return ((np.arange(n_lines) + offset) % c.every == 0).astype(np.int64)
    seq = de_bruijn(c.levels, c.window)
    # the alpha family reads the sequence from an offset so the two families differ
    return seq[(np.arange(n_lines) + offset) % len(seq)]


def line_table(grid: GridSpec) -> LineTable:
    """Ink reflectance and half-width of every line, from the grid's coding (patent claims 2-4:
    grey shade, width; coarse/fine alternation)."""
    c = grid.coding
    n_a = grid.n_alpha_lines + 2
    n_b = grid.n_beta_lines
    half = grid.line_width_mm / 2.0
    out = {}
    for fam, n, off in (("alpha", n_a, 7), ("beta", n_b, 0)):
        code = _codes(grid, n, off)
        refl = np.full(n, grid.line_reflectance)
        hw = np.full(n, half)
        if c.kind == "grey":
            shades = np.linspace(grid.line_reflectance, c.min_reflectance, c.levels)
            refl = shades[code]
        elif c.kind == "width":
            hw = half * np.linspace(1.0, c.bold_factor, c.levels)[code]
        elif c.kind == "coarse_fine":
            hw = np.where(code == 1, half * c.bold_factor, half)
        out[f"{fam}_reflectance"] = refl
        out[f"{fam}_half_width_mm"] = hw
        out[f"{fam}_code"] = code
    return LineTable(**out)


def ink_coverage(dist_mm: np.ndarray, half_width_mm, footprint_mm, profile: str = "box"):
    """Mean ink of a line over a sample footprint, in [0, 1].

    ``dist_mm``: distance of the sample centre from the line centre; the sample averages the
    profile over [d - s, d + s] with s = ``footprint_mm``.  Box: the overlap of two intervals,
    min(clip((h + s - |d|) / 2s, 0, 1), h / s).  Gaussian (sigma = 2h / 2.355, peak 1): the
    mean of the Gaussian over the interval, via erf.
    """
    d = np.abs(dist_mm)
    s = footprint_mm
    h = half_width_mm
    if profile == "box":
        cov = np.clip((h + s - d) / (2.0 * s), 0.0, 1.0)
        return np.minimum(cov, h / s)
    sigma = 2.0 * h / 2.3548
    k = 1.0 / (np.sqrt(2.0) * sigma)
    return (erf((d + s) * k) - erf((d - s) * k)) * (np.sqrt(np.pi / 2.0) * sigma / (2.0 * s))


def reflectance(
    alpha_rad: np.ndarray,
    beta_rad: np.ndarray,
    footprint_mm: np.ndarray,
    grid: GridSpec,
    radius_mm: float,
    table: LineTable | None = None,
    p_rotor_mm: np.ndarray | None = None,
    nearest_defect: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Surface reflectance at rotor grid angles, prefiltered over ``footprint_mm``.

    Distances: to the nearest alpha-line R * |alpha - alpha_k| (exact, along the meridian); to
    the nearest beta-line R * sin(alpha) * |beta - beta_j| (the great-circle distance
    R asin(sin a sin db) to first order; the neglected term is below 1e-6 of a line width).
    Texture and defects need ``p_rotor_mm`` (their positions are rotor-fixed points).
    ``nearest_defect``: ``(hit, blot)`` shaped like the output: the point lies within
    ``defect_radius_mm`` of a defect of :func:`defects`, and its nearest is an ink blot, when
    the caller found them faster than a search from ``p_rotor_mm``
    (:class:`gridvision.render.exact.ExactRenderer`).
    All inputs broadcast; output float32 like the inputs.
    """
    table = line_table(grid) if table is None else table
    da = np.deg2rad(grid.d_alpha_deg)
    db = np.deg2rad(grid.d_beta_deg)
    ka = np.rint(alpha_rad / da)
    kb = np.rint(beta_rad / db)
    dist_a = (alpha_rad - ka * da) * radius_mm
    dist_b = (beta_rad - kb * db) * (radius_mm * np.sin(alpha_rad))
    bg = grid.background_reflectance
    if p_rotor_mm is not None and grid.texture_amplitude > 0:
        bg = bg + grid.texture_amplitude * surface_texture(p_rotor_mm, grid)
    if table.uniform:
        h = table.alpha_half_width_mm[0]
        ink = np.maximum(
            ink_coverage(dist_a, h, footprint_mm, grid.line_profile),
            ink_coverage(dist_b, h, footprint_mm, grid.line_profile),
        )
        rho = bg - ink * (bg - grid.line_reflectance)
    else:
        ia = np.clip(ka.astype(np.int64), 0, len(table.alpha_reflectance) - 1)
        ib = np.mod(kb.astype(np.int64), len(table.beta_reflectance))
        ca = ink_coverage(dist_a, table.alpha_half_width_mm[ia], footprint_mm, grid.line_profile)
        cb = ink_coverage(dist_b, table.beta_half_width_mm[ib], footprint_mm, grid.line_profile)
        rho = np.minimum(bg - ca * (bg - table.alpha_reflectance[ia]), bg - cb * (bg - table.beta_reflectance[ib]))
    if grid.defect_count > 0 and (p_rotor_mm is not None or nearest_defect is not None):
        if nearest_defect is None:
            nearest_defect = _nearest_defects(p_rotor_mm, grid, radius_mm)
        rho = _apply_defects(rho, nearest_defect, grid, bg)
    return np.asarray(rho, dtype=np.result_type(alpha_rad, np.float32))


def surface_texture(p_rotor_mm: np.ndarray, grid: GridSpec, n_waves: int = 12) -> np.ndarray:
    """The grid's background texture (``texture_scale_mm``, ``seed``): :func:`random_field`."""
    return random_field(p_rotor_mm, grid.texture_scale_mm, grid.seed, n_waves)


def random_field(p_rotor_mm: np.ndarray, scale_mm: float, seed: int, n_waves: int = 12) -> np.ndarray:
    """Smooth rotor-fixed random field, zero mean, unit RMS: a sum of random plane waves of
    wavelengths 0.5 .. 1.5 ``scale_mm`` in random 3-D directions (a "natural" surface)."""
    rng = np.random.default_rng([seed, 101])
    k_dir = rng.normal(size=(n_waves, 3))
    k_dir /= np.linalg.norm(k_dir, axis=1, keepdims=True)
    k = k_dir * (2 * np.pi / scale_mm) * rng.uniform(0.5, 1.5, size=(n_waves, 1))
    phase = rng.uniform(0, 2 * np.pi, size=n_waves)
    arg = np.asarray(p_rotor_mm, np.float64) @ k.T + phase
    return (np.cos(arg).sum(axis=-1) * np.sqrt(2.0 / n_waves)).astype(np.float32)


def defects(grid: GridSpec, radius_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The grid's print defects (``defect_count`` of them, placed by ``seed``): their centres
    ``(n, 3)`` rotor mm on the sphere of ``radius_mm``, and which are ink blots ``(n,)`` (the
    others are missing ink, back to background)."""
    rng = np.random.default_rng([grid.seed, 202])
    c = rng.normal(size=(grid.defect_count, 3))
    c *= radius_mm / np.linalg.norm(c, axis=1, keepdims=True)
    blot = rng.random(grid.defect_count) < 0.5
    return c, blot


def _nearest_defects(p_rotor_mm, grid: GridSpec, radius_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(hit, blot) of each point: within ``defect_radius_mm`` of a defect, and its nearest one an
    ink blot (a k-d tree over the defects)."""
    from scipy.spatial import cKDTree

    c, blot = defects(grid, radius_mm)
    p = np.asarray(p_rotor_mm, np.float64)
    dist, idx = cKDTree(c).query(p.reshape(-1, 3), distance_upper_bound=grid.defect_radius_mm)
    hit = np.isfinite(dist)
    return hit.reshape(p.shape[:-1]), blot[np.where(hit, idx, 0)].reshape(p.shape[:-1])


def _apply_defects(rho, nearest_defect, grid: GridSpec, bg):
    """Print defects: round spots, half missing ink (back to background), half ink blots."""
    hit, blot = nearest_defect
    value = np.where(blot, grid.line_reflectance, np.broadcast_to(bg, np.shape(rho)))
    return np.where(hit, value, rho)


def node_angles(grid: GridSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All grid nodes: (alpha_rad, beta_rad, k_alpha, j_beta), each ``(n_nodes,)``."""
    ka = np.arange(1, grid.n_alpha_lines + 1)
    jb = np.arange(grid.n_beta_lines)
    K, J = np.meshgrid(ka, jb, indexing="ij")
    K, J = K.ravel(), J.ravel()
    return np.deg2rad(K * grid.d_alpha_deg), np.deg2rad(J * grid.d_beta_deg), K, J


def equirectangular(
    grid: GridSpec,
    radius_mm: float,
    deg_per_px: float,
    beta_range_deg: tuple[float, float] = (0.0, 360.0),
    rows: tuple[int, int] | None = None,
) -> np.ndarray:
    """Reflectance image over (alpha rows 0..180 deg top to bottom, beta columns).

    Texel centres sit at (i + 0.5) * deg_per_px; each texel is prefiltered over its own size
    along the surface (so the image prints and textures without aliasing).  float32 ``(H, W)``,
    linear reflectance; ``rows = (i0, i1)`` computes only rows i0 .. i1 - 1 of the same image
    (``(i1 - i0, W)``), so a large texture can be built in bands.
    """
    h = int(round(180.0 / deg_per_px))
    w = int(round((beta_range_deg[1] - beta_range_deg[0]) / deg_per_px))
    i0, i1 = (0, h) if rows is None else (max(0, int(rows[0])), min(h, int(rows[1])))
    a = np.deg2rad((np.arange(i0, i1, dtype=np.float64) + 0.5) * 180.0 / h)[:, None]
    b0, b1 = beta_range_deg
    b = np.deg2rad(b0 + (np.arange(w) + 0.5) * (b1 - b0) / w)[None, :]
    foot = 0.5 * np.deg2rad(180.0 / h) * radius_mm
    A, B = np.broadcast_arrays(a, b)
    p = None
    if grid.texture_amplitude > 0 or grid.defect_count > 0:
        from ..core.conventions import direction_from_rotor_alpha_beta

        p = direction_from_rotor_alpha_beta(A, B) * radius_mm
    return reflectance(A, B, np.float64(foot), grid, radius_mm, p_rotor_mm=p).astype(np.float32)
