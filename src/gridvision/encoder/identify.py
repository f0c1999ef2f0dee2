"""Identification of grid lines and nodes: absolute acquisition, line codes, the patent solver.

* :func:`acquire` -- a pose from one frame set without any start: junctions are detected over
  the full frames, the one nearest a sensor's centre is hypothesised to be node (k0, 0) for
  every k0 and its nearest neighbour one of its four grid neighbours; each hypothesis is a
  rotation (TRIAD), scored by how well all junctions of all sensors fall on grid nodes, refined
  (Wahba), and kept if the shaft is feasible.  A plain grid is the same after a rotation by
  d_beta about the shaft, so its spin is reported modulo d_beta (status ``ambiguous``); coded
  lines (grey or width de Bruijn codes) are read and resolve it; alternative alpha indices that
  explain the junctions nearly as well are reported as ambiguous too.
* :func:`code_evidence` -- line identities from the ink of each line (grey and width codes).

The patent's own method (element tracking and closed forms) is :mod:`gridvision.encoder.patent`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.conventions import direction_from_rotor_alpha_beta, matrix_from_rotvec, rotor_alpha_beta_from_direction
from ..rig import pattern
from ..rig.optics import cell_px, line_width_px
from . import extract, solvers
from .judge import Thresholds, code_verdict

__all__ = ["Acquisition", "acquire", "CodeEvidence", "code_evidence", "read_codes", "spin_symmetry_deg"]


@dataclass(frozen=True)
class Acquisition:
    """A pose from one frame set with no start (:func:`acquire`).

    ``R_stator_from_rotor`` (3, 3) or None with ``reason``; ``spin_ambiguity_deg`` > 0 when the
    spin is known only modulo it; ``score_mm`` / ``runner_up_mm`` the RMS surface distance of the
    junctions from grid nodes for the best and the best rival hypothesis; ``alternatives`` rival
    poses (other alpha indices) worth refining; ``codes`` the line codes read at the pose.
    """

    R_stator_from_rotor: np.ndarray | None
    spin_ambiguity_deg: float
    reason: str
    score_mm: float = float("nan")
    runner_up_mm: float = float("nan")
    alternatives: tuple = ()  # rival poses (other alpha indices) worth refining
    codes: CodeEvidence | None = None  # line codes read at the pose (coded grids)


def spin_symmetry_deg(grid) -> float:
    """Smallest rotation about the shaft that maps the printed grid onto itself (deg)."""
    c = grid.coding
    if c.kind == "none":
        return grid.d_beta_deg
    if c.kind == "coarse_fine":
        return grid.d_beta_deg * c.every
    return 360.0  # de Bruijn codes: every window of lines is unique


def _triad(a1, a2, b1, b2):
    """Batched rotations taking directions b (rotor) to a (stator): (H, 3) each -> (H, 3, 3)."""

    def frame(x, y):
        t1 = x / np.linalg.norm(x, axis=-1, keepdims=True)
        t2 = np.cross(x, y)
        t2 /= np.linalg.norm(t2, axis=-1, keepdims=True)
        return np.stack([t1, t2, np.cross(t1, t2)], axis=-1)

    return frame(a1, a2) @ np.swapaxes(frame(b1, b2), -1, -2)


def _node_distance_mm(R, d_stator, grid, radius_mm):
    """For rotations (H, 3, 3) and directions (n, 3): surface distance (H, n) mm of each
    direction from its nearest grid node, and that node's (k, j)."""
    p = np.einsum("hji,nj->hni", R, d_stator)  # rotor directions R^T d
    a, b = rotor_alpha_beta_from_direction(p)
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    k = np.clip(np.rint(a / da), 1, grid.n_alpha_lines)
    j = np.rint(b / db)
    dist = radius_mm * np.hypot(a - k * da, np.sin(a) * np.angle(np.exp(1j * (b - j * db))))
    return dist, k.astype(int), (j.astype(int) % grid.n_beta_lines)


def acquire(rig, cameras: dict, frames: dict, thresholds: Thresholds | None = None) -> Acquisition:
    """Absolute pose from one frame set (see module docstring)."""
    thresholds = thresholds or Thresholds()
    g = rig.grid
    radius_mm = rig.radius_mm
    dirs, per_sensor = [], {}
    for name, cam in cameras.items():
        if name not in frames:
            continue
        img, avail = frames[name]
        f = extract.normalise_image(img, cam.spec.bit_depth)
        uv = extract.detect_nodes(f, avail, line_width_px(rig, cam))
        if len(uv) == 0:
            continue
        p, rng = cam.intersect_sphere(uv)
        ok = np.isfinite(rng)
        per_sensor[name] = (uv[ok], p[ok] / radius_mm)
        dirs.append(p[ok] / radius_mm)
    if not dirs or max(len(v[0]) for v in per_sensor.values()) < 3:
        return Acquisition(None, 0.0, "acquisition: fewer than 3 grid junctions found")
    D = np.concatenate(dirs)
    ref = max(per_sensor, key=lambda n: len(per_sensor[n][0]))
    uv, d = per_sensor[ref]
    cam = cameras[ref]
    c = np.array([cam.cx_px, cam.cy_px])
    i0 = int(np.argmin(np.linalg.norm(uv - c, axis=1)))
    dist_px = np.linalg.norm(uv - uv[i0], axis=1)
    dist_px[i0] = np.inf
    near = np.argsort(dist_px)[:2]
    near = [i for i in near if dist_px[i] < thresholds.acquire_neighbour_cells * cell_px(rig, cam)]
    if not near:
        return Acquisition(None, 0.0, "acquisition: no neighbouring junction near the centre")
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    hyps_a, hyps_b = [], []
    for k0 in range(1, g.n_alpha_lines + 1):
        for dk, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            if 1 <= k0 + dk <= g.n_alpha_lines:
                hyps_a.append((k0, 0))
                hyps_b.append((k0 + dk, dj))
    ka, ja = np.array(hyps_a).T
    kb, jb = np.array(hyps_b).T
    r0 = direction_from_rotor_alpha_beta(ka * da, ja * db)
    r1 = direction_from_rotor_alpha_beta(kb * da, jb * db)
    Rs = np.concatenate(
        [_triad(np.broadcast_to(d[i0], r0.shape), np.broadcast_to(d[i], r0.shape), r0, r1) for i in near]
    )
    tau = thresholds.acquire_node_cells * min(da, db) * radius_mm
    dist, _, _ = _node_distance_mm(Rs, D, g, radius_mm)
    score = np.mean(np.minimum(dist, tau) ** 2, axis=1)
    cone = np.cos(np.deg2rad(rig.max_inclination_deg + thresholds.acquire_cone_margin_deg))
    feasible = Rs[:, 0, 0] >= cone
    order = [i for i in np.argsort(score) if feasible[i]][:8]
    if not order:
        return Acquisition(None, 0.0, "acquisition: no hypothesis puts the shaft in its feasible range")
    refined = []
    for i in order:
        R = Rs[i]
        for _ in range(3):
            dist, k, j = _node_distance_mm(R[None], D, g, radius_mm)
            m = dist[0] < tau
            if m.sum() < 3:
                break
            R = solvers.wahba(D[m], direction_from_rotor_alpha_beta(k[0][m] * da, j[0][m] * db))
        dist, _, _ = _node_distance_mm(R[None], D, g, radius_mm)
        s = float(np.sqrt(np.mean(np.minimum(dist[0], tau) ** 2)))
        if R[0, 0] >= cone:
            refined.append((s, R))
    if not refined:
        return Acquisition(None, 0.0, "acquisition: refined hypotheses left the feasible range")
    refined.sort(key=lambda x: x[0])
    best_s, best_R = refined[0]
    sym = spin_symmetry_deg(g)
    # hypotheses that are the same pose up to the grid's spin symmetry do not compete
    rivals = [(s, R) for s, R in refined[1:] if not _same_up_to_spin(R, best_R, sym)]
    runner = rivals[0][0] if rivals else float("inf")
    close = tuple(
        R
        for s, R in rivals[:2]
        if s < thresholds.acquire_refine_factor * best_s + thresholds.acquire_refine_slack * tau
    )
    reason = ""
    ambiguity = sym if sym < 360.0 else 0.0
    codes = None
    if g.coding.kind != "none":
        # read the codes at the best pose; move to the identity they read best, then judge
        # whether they tell it apart from every other one (judge.code_verdict)
        codes = read_codes(rig, cameras, frames, best_R)
        shift = codes.best_beta_shift()
        if shift:
            best_R = best_R @ matrix_from_rotvec([shift * db, 0.0, 0.0])
            codes = read_codes(rig, cameras, frames, best_R)
        verdict = codes.verdict(thresholds)
        if verdict == "confirm":
            ambiguity = sym if sym < 360.0 else 0.0
        else:
            ambiguity = max(g.d_beta_deg, sym if sym < 360.0 else 0.0)
            reason = f"line codes read but not conclusive ({codes.n_lines} lines)"
    if runner < thresholds.acquire_score_factor * best_s + thresholds.acquire_score_slack * tau:
        ambiguity = max(ambiguity, g.d_beta_deg)
        reason = f"another alpha index explains the junctions nearly as well ({runner:.3f} vs {best_s:.3f} mm)"
    if ambiguity > 0 and not reason:
        reason = f"plain grid acquired without a start: spin known modulo {ambiguity:g} deg"
    return Acquisition(best_R, ambiguity, reason, best_s, runner, close, codes)


def _same_up_to_spin(Ra, Rb, sym_deg) -> bool:
    if Ra[:, 0] @ Rb[:, 0] < np.cos(np.deg2rad(0.5)):
        return False
    if sym_deg >= 360.0:
        return bool(np.linalg.norm(Ra - Rb) < 0.05)
    rel = Ra.T @ Rb
    ang = np.rad2deg(np.arctan2(rel[2, 1], rel[1, 1]))
    return bool(abs((ang + sym_deg / 2) % sym_deg - sym_deg / 2) < 0.5)


@dataclass(frozen=True)
class CodeEvidence:
    """How well each identity of the lines in view explains their measured ink (line codes).

    chi2_beta : (n_beta,) float
        Chi-square of the identity shifted by m beta-lines (line j read as j - m, i.e. the pose
        ``R @ Rot_u(m d_beta)``), m = 0 the current identity.
    chi2_alpha : dict int -> float
        Chi-square of the alpha identity shifted by dk lines (k read as k + dk).
    n_lines : int
        Lines measured (both families).
    symmetric : (n_beta,) bool
        Shifts that map the print onto itself (never distinguishable by codes).
    """

    chi2_beta: np.ndarray
    chi2_alpha: dict
    n_lines: int
    symmetric: np.ndarray

    def __add__(self, other: CodeEvidence) -> CodeEvidence:
        """Evidence of two frames of one tracked run (same identity): chi-squares add."""
        keys = set(self.chi2_alpha) & set(other.chi2_alpha)
        return CodeEvidence(
            self.chi2_beta + other.chi2_beta,
            {k: self.chi2_alpha[k] + other.chi2_alpha[k] for k in keys},
            self.n_lines + other.n_lines,
            self.symmetric,
        )

    def best_other(self) -> float:
        """Smallest chi-square of an identity other than the current one that codes can tell
        apart from it."""
        b = self.chi2_beta[1:][~self.symmetric[1:]]
        a = [v for k, v in self.chi2_alpha.items() if k != 0]
        return float(min(np.min(b) if len(b) else np.inf, min(a) if a else np.inf))

    def verdict(self, thresholds: Thresholds) -> str:
        """``confirm``, ``contradict`` or ``inconclusive`` for the current identity
        (:func:`gridvision.encoder.judge.code_verdict`)."""
        return code_verdict(float(self.chi2_beta[0]), self.best_other(), self.n_lines, thresholds)

    def best_beta_shift(self) -> int:
        """The beta shift m (lines) whose identity the codes read best."""
        return int(np.argmin(self.chi2_beta))


#: relative model error of a line's measured ink area (print and illumination), so that a
#: perfectly measured line does not weigh infinitely
_CODE_REL_ERROR = 0.02


def code_evidence(line_points, grid, max_alpha_shift: int = 3) -> CodeEvidence | None:
    """Chi-square of line identities from the measured ink area of each line (patent claims
    2-4: lines told apart by grey shade or width).

    The ink area across a line, ``area_px * mm_per_px``, is ``(bg - refl) / bg * width_mm``
    whatever the blur (blur spreads ink, it does not remove it); per line the median over its
    sites is compared with the printed value of each candidate identity, with one gain (0.6 to
    1.4, for print and illumination) fitted per candidate.  ``line_points``: LinePoints of any
    sensors, identified at the current pose.  None for a plain grid.
    """
    if grid.coding.kind == "none":
        return None
    table = pattern.line_table(grid)
    bg = grid.background_reflectance
    exp_a = (bg - table.alpha_reflectance) / bg * 2.0 * table.alpha_half_width_mm
    exp_b = (bg - table.beta_reflectance) / bg * 2.0 * table.beta_half_width_mm
    vals, sig, fam, idx = [], [], [], []
    for lp in line_points:
        if len(lp) == 0:
            continue
        ink = lp.area_px * lp.mm_per_px
        key = lp.family * 100000 + lp.index
        for kk in np.unique(key):
            sel = key == kk
            x = ink[sel]
            if len(x) < 3:
                continue
            med = float(np.median(x))
            mad = 1.4826 * float(np.median(np.abs(x - med)))
            vals.append(med)
            sig.append(np.hypot(mad / np.sqrt(len(x)), _CODE_REL_ERROR * med))
            fam.append(int(kk // 100000))
            idx.append(int(kk % 100000))
    n = len(vals)
    n_b = grid.n_beta_lines
    sym_m = int(round(_spin_symmetry_lines(grid)))
    symmetric = (np.arange(n_b) % sym_m) == 0 if sym_m < n_b else np.arange(n_b) == 0
    if n == 0:
        return CodeEvidence(np.zeros(n_b), {0: 0.0}, 0, symmetric)
    v, s = np.array(vals), np.maximum(np.array(sig), 1e-9)
    fam, idx = np.array(fam), np.array(idx)
    is_b = fam == extract.BETA

    def chi2(E):  # E: (h, n) expected per hypothesis
        w = 1.0 / s**2
        gain = np.clip((E * v * w).sum(1) / np.maximum((E * E * w).sum(1), 1e-12), 0.6, 1.4)
        return (((v - gain[:, None] * E) / s) ** 2).sum(1)

    base_a = np.where(is_b, 0.0, exp_a[np.clip(idx, 0, len(exp_a) - 1)])
    m = np.arange(n_b)
    E_beta = np.where(is_b[None, :], exp_b[(idx[None, :] - m[:, None]) % n_b], base_a[None, :])
    chi_b = chi2(E_beta)
    base_b = np.where(is_b, exp_b[idx % n_b], 0.0)
    chi_a = {}
    for dk in range(-max_alpha_shift, max_alpha_shift + 1):
        ka = idx + dk
        if np.any(~is_b & ((ka < 1) | (ka > grid.n_alpha_lines))):
            continue
        E = np.where(is_b, base_b, exp_a[np.clip(ka, 0, len(exp_a) - 1)])
        chi_a[dk] = float(chi2(E[None, :])[0])
    return CodeEvidence(chi_b, chi_a, n, symmetric)


def _spin_symmetry_lines(grid) -> float:
    return spin_symmetry_deg(grid) / grid.d_beta_deg


def read_codes(rig, cameras, frames, R) -> CodeEvidence | None:
    """Measure every line in the full frames at pose R (search radius 2 px) and read their
    codes (:func:`code_evidence`)."""
    lps = []
    for name, cam in cameras.items():
        if name not in frames:
            continue
        img, avail = frames[name]
        lps.append(
            extract.measure_lines(
                img, avail, cam, R, rig.grid, rig.radius_mm, 2.0, line_width_px(rig, cam), bit_depth=cam.spec.bit_depth
            )
        )
    return code_evidence(lps, rig.grid)
