"""The patent's method on its own (US 5,319,577 sec. 3): grid-element tracking and the closed
forms for shaft and spin, with no least-squares step.

Per sensor on the XY-plane (Q1) and, if present, on the XZ-plane (Q2):

1. **the element** holding the optical centre is the one the last estimate predicts (FIG. 2C);
   its nodes were searched within circles of radius r_m around their predicted places
   (FIG. 2D: :func:`gridvision.encoder.extract.measure_lines` samples each line within r_m of its
   prediction, :func:`gridvision.encoder.extract.nodes_from_lines` intersects them);
2. **b1, b3**: two adjacent nodes of a beta-line beside the centre; from their angular distances
   xi to the optical centre the centre's rotor angles (alpha_Q, beta_Q) follow
   (:func:`gridvision.encoder.solvers.patent_alpha_beta_of_centre`, eq. 16-19).  Which side of the
   beta_b1-line the centre lies on (the patent's regions I-III of FIG. 2E) is read off the
   image: the side of the imaged line b1-b3 that the image centre is on, against the side the
   next beta-line lies on;
3. **the new element** follows from alpha_Q against alpha_b1, alpha_b3 and from beta_Q against
   the beta-lines (FIG. 2D, 2F): the centre stays in its element or enters a neighbour;
4. **the shaft**: two sensors, from alpha_Q1 and alpha_Q2 (eq. 20-24, root by the feasible
   range); one sensor, from the H-axis crossings of two alpha-lines (eq. 3, 13, 14; cos Theta's
   sign from the last estimate, which one sensor cannot see);
5. **the spin** from Q1 (eq. 5, 8-11, re-derived: :func:`gridvision.encoder.solvers.patent_spin`); with
   Q2 present its own spin (the patent's eq. 25-27 compute the same angle through f5; here the
   same re-derived formula is applied to Q2) is an independent second value: a disagreement is
   evidence against the estimate, not something to average.

:func:`solve` returns the pose with a protection level from the closed forms' own sensitivity:
a numerical Jacobian of the pose with respect to every image coordinate it used, times the
nodes' measured scatter (k sigma) plus a bias of ``bias_px`` in each (summed worst case).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.conventions import log_so3, rotor_alpha_beta_from_direction
from . import extract, solvers

__all__ = ["PatentSolution", "solve", "usable_sensors"]


@dataclass(frozen=True)
class PatentSolution:
    """The patent's estimate of one frame.

    R_stator_from_rotor : (3, 3) or None
    reason : str
        Why there is none.
    protection_rad : float
        Bound on its error from the inputs' scatter and bias (see module docstring).
    spin_disagreement_rad : float
        |spin from Q1 - spin from Q2| (NaN with one sensor).
    elements : dict
        sensor -> (k, j) element of the optical centre from alpha_Q, beta_Q (FIG. 2D).
    """

    R_stator_from_rotor: np.ndarray | None
    reason: str = ""
    protection_rad: float = float("inf")
    spin_disagreement_rad: float = float("nan")
    elements: dict | None = None


def usable_sensors(cameras: dict) -> dict:
    """plane -> sensor name of the sensors the closed forms need: Q1 on the XY-plane, Q2 on
    the XZ-plane, unrolled (the patent's placement)."""
    out = {}
    for name, cam in cameras.items():
        s = cam.spec
        if s.plane in ("XY", "XZ") and s.roll_deg == 0 and s.plane not in out:
            out[s.plane] = name
    return out


def _pick_b1_b3(rig, cam, nd, R_pred):
    """b1, b3 of the beta-line beside the centre, in the element R_pred predicts, and the side
    of that line the centre is on (read from the image).  Returns (i1, i3, k1, jj, side) or None."""
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    a, b = rotor_alpha_beta_from_direction(cam.q_stator @ R_pred)
    k, j = int(np.floor(a / da)), int(np.floor(b / db))
    c = np.array([cam.cx_px, cam.cy_px])
    best, got = -np.inf, None
    for jj in (j, j + 1):
        for k1 in (k, k - 1, k + 1):
            jm = jj % g.n_beta_lines
            i1 = np.flatnonzero((nd.k == k1) & (nd.j == jm))
            i3 = np.flatnonzero((nd.k == k1 + 1) & (nd.j == jm))
            if not (len(i1) and len(i3)):
                continue
            b1, b3 = nd.uv_px[i1[0]], nd.uv_px[i3[0]]
            t = b3 - b1
            # the direction of increasing beta in the image at this line: towards the next
            # beta-line's node if it was found, else the predicted one
            nxt = np.flatnonzero((nd.k == k1) & (nd.j == (jm + 1) % g.n_beta_lines))
            prv = np.flatnonzero((nd.k == k1) & (nd.j == (jm - 1) % g.n_beta_lines))
            if len(nxt):
                ref = nd.uv_px[nxt[0]] - b1
            elif len(prv):
                ref = b1 - nd.uv_px[prv[0]]
            else:
                p0 = R_pred @ _dir(k1 * da, jm * db) * rig.radius_mm
                p1 = R_pred @ _dir(k1 * da, (jm + 0.25) * db) * rig.radius_mm
                ref = cam.project(p1)[0] - cam.project(p0)[0]
            s_c = t[0] * (c - b1)[1] - t[1] * (c - b1)[0]
            s_ref = t[0] * ref[1] - t[1] * ref[0]
            plus = (s_c * s_ref) > 0  # centre on the +beta side of the line
            # prefer the line farther from the centre (dbeta comes from an arccos, poor when Q
            # is close to the line) and alpha pairs bracketing Q
            dist = abs(s_c) / max(np.hypot(*t), 1e-9)
            quality = dist - (0.0 if k1 == k else 1e3)
            if quality > best:
                best, got = quality, (int(i1[0]), int(i3[0]), k1, jm, -1.0 if plus else 1.0)
            break
    return got


def _dir(alpha, beta):
    return np.array([np.cos(alpha), np.sin(alpha) * np.cos(beta), np.sin(alpha) * np.sin(beta)])


def _alpha_crossings(cam, lp, k):
    """H-axis (row cy) crossings u (px) of two adjacent alpha-lines around alpha index k, each
    from a quadratic fit u(v) of that line's measured centre-line points; or None."""

    def usable(kk):
        sel = (lp.family == extract.ALPHA) & (lp.index == kk)
        return sel.sum() >= 4 and np.ptp(lp.uv_px[sel, 1]) >= 3.0

    pair = next(((k0, k0 + 1) for k0 in (k, k - 1, k + 1) if usable(k0) and usable(k0 + 1)), None)
    if pair is None:
        return None
    us = []
    for kk in pair:
        sel = (lp.family == extract.ALPHA) & (lp.index == kk)
        uv = lp.uv_px[sel]
        coef = np.polyfit(uv[:, 1] - cam.cy_px, uv[:, 0], 2 if len(uv) >= 6 else 1)
        us.append(float(np.polyval(coef, 0.0)))
    return pair, np.array(us)


def _pose(rig, cameras, picks, uv, single, u_cross):
    """The closed forms on numbers: ``uv[name]`` (2, 2) image positions of b1, b3 per sensor,
    ``u_cross`` (2,) the alpha-lines' H-axis crossings (single sensor).  Returns (R, spins) or
    (None, why)."""
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    centre = {}
    for plane, (name, k1, jj, side) in picks.items():
        cam = cameras[name]
        p, _ = cam.intersect_sphere(uv[name])
        if not np.all(np.isfinite(p)):
            return None, f"{name}: a node's ray misses the sphere"
        d = p / rig.radius_mm
        xi = np.arccos(np.clip(d @ cam.q_stator, -1, 1))
        aQ, bQ = solvers.patent_alpha_beta_of_centre(k1 * da, (k1 + 1) * da, xi[0], xi[1], jj * db, side)
        centre[plane] = (name, aQ, bQ)
    if "XZ" in centre:
        # eq. 20-24 in their general form (solvers.shaft_roots): the optical centres Q1, Q2 are
        # where each sensor's axis meets the sphere, which a mounting error moves off its plane;
        # the feasible root (shaft within max inclination of +X), else the one nearer +X
        roots = solvers.shaft_roots(
            cameras[centre["XY"][0]].q_stator, cameras[centre["XZ"][0]].q_stator, centre["XY"][1], centre["XZ"][1]
        )
        feas = [r for r in roots if r[0] >= np.cos(np.deg2rad(rig.max_inclination_deg)) - 1e-9]
        u = max(feas or list(roots), key=lambda r: r[0])
    else:
        name, pair, theta_sign = single
        cam = cameras[name]
        cross = []
        for kk, uu in zip(pair, u_cross):
            p, _ = cam.intersect_sphere(np.array([uu, cam.cy_px]))
            if not np.all(np.isfinite(p)):
                return None, "single sensor: an alpha-line's H-axis crossing misses the sphere"
            cross.append((p / rig.radius_mm, kk * da))
        # eq. 3, 13, 14 in their general form: the crossings lie on the XY-plane for the patent's
        # placement, a little off it for a mis-mounted sensor; the root on theta_sign's side of it
        roots = solvers.shaft_roots(cross[0][0], cross[1][0], cross[0][1], cross[1][1])
        u = max(roots, key=lambda r: theta_sign * r[2])
    spins = {plane: solvers.patent_spin(u, cameras[name].q_stator, bQ) for plane, (name, _, bQ) in centre.items()}
    return (solvers.patent_rotation(u, spins["XY"]), spins), (centre, u)


def solve(
    rig, cameras: dict, nodes: dict, lines: dict, R_pred: np.ndarray, bias_px: float, k_sigma: float
) -> PatentSolution:
    """The patent's estimate from the nodes (and, one sensor, the alpha-line points) measured
    around the prediction ``R_pred`` (the patent's own last estimate); see the module docstring.

    ``nodes``: sensor -> :class:`gridvision.encoder.extract.Nodes`; ``lines``: sensor -> (camera,
    LinePoints).  The protection level is ``k_sigma`` times the largest 1-sigma axis of the
    pose from the nodes' scatter, plus the worst-case effect of ``bias_px`` in every input.
    """
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    planes = usable_sensors({n: c for n, c in cameras.items() if n in nodes})
    if "XY" not in planes:
        return PatentSolution(None, "the patent's closed forms need a sensor on the XY-plane (Q1) with roll 0")
    picks, uv, sig = {}, {}, {}
    for plane, name in planes.items():
        got = _pick_b1_b3(rig, cameras[name], nodes[name], R_pred)
        if got is None:
            return PatentSolution(None, f"{name}: no two adjacent nodes of a beta-line found beside the optical centre")
        i1, i3, k1, jj, side = got
        picks[plane] = (name, k1, jj, side)
        uv[name] = nodes[name].uv_px[[i1, i3]].astype(float)
        sig[name] = np.repeat(nodes[name].sigma_px[[i1, i3]], 2)
    single, u_cross, sig_cross = None, None, None
    if "XZ" not in planes:
        name = planes["XY"]
        cam = cameras[name]
        a, _ = rotor_alpha_beta_from_direction(cam.q_stator @ R_pred)
        got = _alpha_crossings(cam, lines[name][1], int(np.floor(a / da)))
        if got is None:
            return PatentSolution(None, "single sensor: two alpha-lines do not both cross the H axis")
        pair, u_cross = got
        # cos Theta's sign: the last estimate's (one sensor on the XY-plane cannot see it)
        single = (name, pair, 1.0 if R_pred[2, 0] >= 0 else -1.0)
        sig_cross = np.full(2, float(np.median(nodes[name].sigma_px)) if len(nodes[name]) else 0.1)
    out, info = _pose(rig, cameras, picks, uv, single, u_cross)
    if out is None:
        return PatentSolution(None, info)
    R, spins = out
    centre, _ = info
    elements = {
        name: (int(np.floor(aQ / da)), int(np.floor(bQ / db)) % g.n_beta_lines) for name, aQ, bQ in centre.values()
    }
    # sensitivity: d(pose)/d(each image coordinate), numerically
    h = 0.05
    cols, sigmas = [], []
    for name in uv:
        for idx in range(4):
            uv2 = {n: v.copy() for n, v in uv.items()}
            uv2[name].reshape(-1)[idx] += h
            o2, _ = _pose(rig, cameras, picks, uv2, single, u_cross)
            if o2 is None:
                return PatentSolution(None, "the closed forms are singular at this pose")
            cols.append(log_so3(o2[0] @ R.T) / h)
            sigmas.append(sig[name][idx])
    if u_cross is not None:
        for idx in range(2):
            u2 = u_cross.copy()
            u2[idx] += h
            o2, _ = _pose(rig, cameras, picks, uv, single, u2)
            if o2 is None:
                return PatentSolution(None, "the closed forms are singular at this pose")
            cols.append(log_so3(o2[0] @ R.T) / h)
            sigmas.append(sig_cross[idx])
    J = np.array(cols).T  # (3, m) rad / px
    s = np.maximum(np.nan_to_num(np.array(sigmas), nan=1.0, posinf=1.0), 0.01)
    cov = (J * s**2) @ J.T
    pl = k_sigma * float(np.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0))) + bias_px * float(
        np.linalg.norm(J, axis=0).sum()
    )
    dis = float("nan")
    if "XZ" in spins:
        dis = abs(float(np.angle(np.exp(1j * (spins["XY"] - spins["XZ"])))))
    return PatentSolution(R, "", pl if np.isfinite(pl) else float("inf"), dis, elements)
