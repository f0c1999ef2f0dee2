"""Identification of grid lines and nodes: absolute acquisition, line codes, the patent solver.

* :func:`acquire` -- a pose from one frame set without any start: junctions are detected over
  the full frames, the one nearest a sensor's centre is hypothesised to be node (k0, 0) for
  every k0 and its nearest neighbour one of its four grid neighbours; each hypothesis is a
  rotation (TRIAD), scored by how well all junctions of all sensors fall on grid nodes, refined
  (Wahba), and kept if the shaft is feasible.  A plain grid is the same after a rotation by
  d_beta about the shaft, so its spin is reported modulo d_beta (status ``ambiguous``); coded
  lines (grey or width de Bruijn codes) are read and resolve it; alternative alpha indices that
  explain the junctions nearly as well are reported as ambiguous too.
* :func:`patent_solve` -- the patent's closed forms (:mod:`gridvision.solvers`) on the nodes
  around each optical centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import extract, pattern, solvers
from .conventions import direction_from_rotor_alpha_beta, matrix_from_rotvec, rotor_alpha_beta_from_direction

__all__ = ["Acquisition", "acquire", "code_shift", "patent_solve", "spin_symmetry_deg"]


@dataclass(frozen=True)
class Acquisition:
    R_stator_from_rotor: np.ndarray | None
    spin_ambiguity_deg: float
    reason: str
    score_mm: float = float("nan")
    runner_up_mm: float = float("nan")
    alternatives: tuple = ()      # rival poses (other alpha indices) worth refining


def spin_symmetry_deg(grid) -> float:
    """Smallest rotation about the shaft that maps the printed grid onto itself (deg)."""
    c = grid.coding
    if c.kind == "none":
        return grid.d_beta_deg
    if c.kind == "coarse_fine":
        return grid.d_beta_deg * c.every
    return 360.0   # de Bruijn codes: every window of lines is unique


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
    p = np.einsum("hji,nj->hni", R, d_stator)        # rotor directions R^T d
    a, b = rotor_alpha_beta_from_direction(p)
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    k = np.clip(np.rint(a / da), 1, grid.n_alpha_lines)
    j = np.rint(b / db)
    dist = radius_mm * np.hypot(a - k * da, np.sin(a) * np.angle(np.exp(1j * (b - j * db))))
    return dist, k.astype(int), (j.astype(int) % grid.n_beta_lines)


def acquire(rig, cameras: dict, frames: dict, config) -> Acquisition:
    """Absolute pose from one frame set (see module docstring)."""
    from .tracking import cell_px, line_width_px

    g = rig.grid
    R1 = rig.radius_mm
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
        per_sensor[name] = (uv[ok], p[ok] / R1)
        dirs.append(p[ok] / R1)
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
    near = [i for i in near if dist_px[i] < 2.0 * cell_px(rig, cam)]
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
    Rs = np.concatenate([_triad(np.broadcast_to(d[i0], r0.shape), np.broadcast_to(d[i], r0.shape), r0, r1)
                         for i in near])
    tau = 0.3 * min(da, db) * R1
    dist, _, _ = _node_distance_mm(Rs, D, g, R1)
    score = np.mean(np.minimum(dist, tau) ** 2, axis=1)
    feasible = Rs[:, 0, 0] >= np.cos(np.deg2rad(rig.max_inclination_deg + 10.0))
    order = [i for i in np.argsort(score) if feasible[i]][:8]
    if not order:
        return Acquisition(None, 0.0, "acquisition: no hypothesis puts the shaft in its feasible range")
    refined = []
    for i in order:
        R = Rs[i]
        for _ in range(3):
            dist, k, j = _node_distance_mm(R[None], D, g, R1)
            m = dist[0] < tau
            if m.sum() < 3:
                break
            R = solvers.wahba(D[m], direction_from_rotor_alpha_beta(k[0][m] * da, j[0][m] * db))
        dist, _, _ = _node_distance_mm(R[None], D, g, R1)
        s = float(np.sqrt(np.mean(np.minimum(dist[0], tau) ** 2)))
        if R[0, 0] >= np.cos(np.deg2rad(rig.max_inclination_deg + 10.0)):
            refined.append((s, R))
    if not refined:
        return Acquisition(None, 0.0, "acquisition: refined hypotheses left the feasible range")
    refined.sort(key=lambda x: x[0])
    best_s, best_R = refined[0]
    sym = spin_symmetry_deg(g)
    # hypotheses that are the same pose up to the grid's spin symmetry do not compete
    rivals = [(s, R) for s, R in refined[1:] if not _same_up_to_spin(R, best_R, sym)]
    runner = rivals[0][0] if rivals else float("inf")
    close = tuple(R for s, R in rivals[:2] if s < 2.0 * best_s + 0.05 * tau)
    reason = ""
    ambiguity = sym if sym < 360.0 else 0.0
    if g.coding.kind in ("grey", "width", "coarse_fine"):
        shift, margin = code_shift(rig, cameras, frames, best_R)
        if shift is not None:
            best_R = best_R @ matrix_from_rotvec([shift * db, 0.0, 0.0])
        if g.coding.kind != "coarse_fine" and shift is not None and margin > 0.1:
            ambiguity = 0.0
        elif g.coding.kind != "coarse_fine":
            ambiguity = g.d_beta_deg
            reason = "line codes could not be read reliably"
    if runner < 1.5 * best_s + 0.02 * tau:
        ambiguity = max(ambiguity, g.d_beta_deg)
        reason = (f"another alpha index explains the junctions nearly as well "
                  f"({runner:.3f} vs {best_s:.3f} mm)")
    if ambiguity > 0 and not reason:
        reason = f"plain grid acquired without a start: spin known modulo {ambiguity:g} deg"
    return Acquisition(best_R, ambiguity, reason, best_s, runner, close)


def _same_up_to_spin(Ra, Rb, sym_deg) -> bool:
    if Ra[:, 0] @ Rb[:, 0] < np.cos(np.deg2rad(0.5)):
        return False
    if sym_deg >= 360.0:
        return bool(np.linalg.norm(Ra - Rb) < 0.05)
    rel = Ra.T @ Rb
    ang = np.rad2deg(np.arctan2(rel[2, 1], rel[1, 1]))
    return bool(abs((ang + sym_deg / 2) % sym_deg - sym_deg / 2) < 0.5)


def code_shift(rig, cameras, frames, R) -> tuple[int | None, float]:
    """Read beta-line codes at pose R: the shift m (R @ Rot_u(m d_beta)) whose predicted codes
    best match the measured ink areas, and its correlation margin over the next best."""
    from .tracking import line_width_px

    g = rig.grid
    table = pattern.line_table(g)
    n_b = g.n_beta_lines
    meas_j, meas_v = [], []
    for name, cam in cameras.items():
        if name not in frames:
            continue
        img, avail = frames[name]
        f = extract.normalise_image(img, cam.spec.bit_depth)
        lp = extract.measure_lines(f, avail, cam, R, g, rig.radius_mm, 2.0, line_width_px(rig, cam))
        b = lp.family == extract.BETA
        if b.sum() == 0:
            continue
        js = np.unique(lp.index[b])
        for j in js:
            sel = b & (lp.index == j)
            meas_j.append(j)
            meas_v.append(np.median(lp.area_px[sel]))
    if len(meas_j) < 3:
        return None, 0.0
    mj = np.array(meas_j)
    mv = np.array(meas_v)
    mv = (mv - mv.mean()) / (mv.std() + 1e-9)
    expected = (g.background_reflectance - table.beta_reflectance) * table.beta_half_width_mm
    scores = []
    for m in range(n_b):
        e = expected[(mj - m) % n_b]
        e = (e - e.mean()) / (e.std() + 1e-9)
        scores.append(float(np.mean(mv * e)))
    scores = np.array(scores)
    order = np.argsort(scores)[::-1]
    return int(order[0]), float(scores[order[0]] - scores[order[1]])


def patent_solve(rig, cameras: dict, nodes: dict, R_track: np.ndarray, lines: dict | None = None):
    """The patent's closed forms on the identified nodes around each optical centre.

    Needs Q1 on the XY-plane and (for two sensors) Q2 on the XZ-plane, unrolled.  The element
    around each centre comes from tracking (``R_track``), as in the patent (FIG. 2F).  Returns
    (R_stator_from_rotor or None, reason).
    """
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    q_by_plane = {}
    for name, cam in cameras.items():
        s = cam.spec
        if s.plane in ("XY", "XZ") and s.roll_deg == 0 and name in nodes and s.plane not in q_by_plane:
            q_by_plane[s.plane] = name
    if "XY" not in q_by_plane:
        return None, "needs a sensor on the XY-plane (Q1) with roll 0"
    centre = {}
    for plane, name in q_by_plane.items():
        cam = cameras[name]
        nd = nodes[name]
        a, b = rotor_alpha_beta_from_direction(cam.q_stator @ R_track)
        k, j = int(np.floor(a / da)), int(np.floor(b / db))
        # b1, b3: adjacent nodes of one beta-line next to Q.  The element comes from tracking;
        # of the lines beside Q prefer the one farther from Q (dbeta comes from an arccos,
        # ill-conditioned when Q is close to the line), and alpha pairs bracketing Q.
        got = None
        best = -np.inf
        for jj in (j, j + 1):
            for k1 in (k, k - 1, k + 1):
                i1 = np.flatnonzero((nd.k == k1) & (nd.j == jj % g.n_beta_lines))
                i3 = np.flatnonzero((nd.k == k1 + 1) & (nd.j == jj % g.n_beta_lines))
                if len(i1) and len(i3):
                    rel = float(np.angle(np.exp(1j * (b - jj * db))))
                    quality = abs(rel) - (0.0 if k1 == k else 10.0)
                    if quality > best:
                        best = quality
                        got = (i1[0], i3[0], jj % g.n_beta_lines, -np.sign(rel) or 1.0, k1)
                    break
        if got is None:
            return None, f"{name}: no two adjacent nodes of a beta-line found beside the optical centre"
        i1, i3, jj, side, k1 = got
        p, _ = cam.intersect_sphere(nd.uv_px[[i1, i3]])
        d = p / rig.radius_mm
        xi = np.arccos(np.clip(d @ cam.q_stator, -1, 1))
        aQ, bQ = solvers.patent_alpha_beta_of_centre(k1 * da, (k1 + 1) * da, xi[0], xi[1], jj * db, side)
        centre[plane] = (name, aQ, bQ)
    A_Q1 = np.deg2rad(cameras[centre["XY"][0]].spec.angle_deg)
    if "XZ" in centre:
        A_Q2 = np.deg2rad(cameras[centre["XZ"][0]].spec.angle_deg)
        u, _ = solvers.patent_shaft_dual(centre["XY"][1], centre["XZ"][1], A_Q1, A_Q2,
                                         np.deg2rad(rig.max_inclination_deg))
    else:
        name = centre["XY"][0]
        lp = lines[name][1] if lines and name in lines else None
        u = _single_sensor_shaft(rig, cameras[name], lp, R_track) if lp is not None else None
        if u is None:
            return None, "single sensor: two alpha-lines do not both cross the H axis"
    spins = [solvers.patent_spin(u, cameras[name].q_stator, bQ) for name, _, bQ in centre.values()]
    spin = float(np.angle(np.mean(np.exp(1j * np.array(spins)))))
    return solvers.patent_rotation(u, spin), ""


def _single_sensor_shaft(rig, cam, lp, R_track):
    """Shaft from the H-axis crossings of the two alpha-lines around Q1 (eq. 13-14).

    Row cy images the XY-plane; each alpha-line's crossing with it comes from a quadratic
    fit u(v) of that line's measured centre-line points near the row."""
    g = rig.grid
    da = np.deg2rad(g.d_alpha_deg)
    a, _ = rotor_alpha_beta_from_direction(cam.q_stator @ R_track)
    k = int(np.floor(a / da))

    def usable(kk):
        sel = (lp.family == extract.ALPHA) & (lp.index == kk)
        return sel.sum() >= 4 and np.ptp(lp.uv_px[sel, 1]) >= 3.0

    # the two adjacent alpha-lines around Q (tracking gives the element); when Q sits on a
    # line either neighbouring pair will do
    pair = next(((k0, k0 + 1) for k0 in (k, k - 1, k + 1) if usable(k0) and usable(k0 + 1)), None)
    if pair is None:
        return None
    cross = []
    for kk in pair:
        sel = (lp.family == extract.ALPHA) & (lp.index == kk)
        uv = lp.uv_px[sel]
        dv = uv[:, 1] - cam.cy_px
        coef = np.polyfit(dv, uv[:, 0], 2 if len(uv) >= 6 else 1)
        u = np.polyval(coef, 0.0)
        p, _ = cam.intersect_sphere(np.array([u, cam.cy_px]))
        if not np.all(np.isfinite(p)):
            return None
        cross.append((np.arctan2(p[1], p[0]), kk * da))
    theta_sign = 1.0 if R_track[2, 0] >= 0 else -1.0
    return solvers.patent_shaft_single(cross[0][0], cross[1][0], cross[0][1], cross[1][1], theta_sign)
