"""What an ``ambiguous`` frame promises: its pose is right modulo the symmetry set its row names.

The ``symmetry`` column of the poses CSV (issue 19) names the set, elements joined by ``,``:

* ``spin:S`` -- rotations about the shaft (the rotor's +u) by any multiple of S deg: a plain grid
  acquired without a start looks the same from each (``S = d_beta``; coarse/fine codes: the
  bold period);
* ``alpha:K`` -- the grid shifted by up to K alpha cells (d_alpha each) along the meridian
  through the view: a rotation about the rotor axis ``u x q`` (q the first sensor's optical
  centre in the rotor frame) by ``j d_alpha``, |j| <= K: another alpha index fitted nearly as
  well, or the rated motion allowed a one-cell jump in each of K tracked frames running;
* ``side`` -- the patent's side choice (which side of the imaged beta-line b1-b3 the centre is
  on): the element one beta cell over, i.e. ``spin:d_beta`` taken one step either way.

The set is the product of its elements; an ``ok`` frame's set is empty (``""``).
:func:`error_modulo_deg` is the error an ``ambiguous`` row promises to keep within its
``protection_deg``: the smallest angle from the truth to any member of the set.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.conventions import exp_so3

__all__ = ["symmetry_label", "parse_label", "members", "error_modulo_deg"]


def symmetry_label(reason: str, spin_ambiguity_deg: float, grid, alpha_cells: int = 1) -> str:
    """The set an ``ambiguous`` frame's pose is right modulo, from why it is ambiguous.

    ``reason``: the frame's reason; ``spin_ambiguity_deg``: its spin ambiguity (deg, > 0);
    ``alpha_cells``: how many alpha cells the identity may have slipped (tracked frames: one per
    ambiguous frame running).  Only a plain-grid acquisition whose alpha index the fit settled is
    spin-only; every other unsettled identity may also be off in alpha."""
    spin = spin_ambiguity_deg if spin_ambiguity_deg > 0 else grid.d_beta_deg
    if reason.startswith("plain grid acquired without a start"):
        return f"spin:{spin:g}"
    return f"alpha:{max(int(alpha_cells), 1)},spin:{spin:g}"


def parse_label(label: str) -> dict:
    """``{"spin": S deg or None, "alpha": K, "side": bool}`` of a ``symmetry`` value (ValueError
    naming the value when it is not one)."""
    out = {"spin": None, "alpha": 0, "side": False}
    if not label:
        return out
    for part in label.split(","):
        key, _, val = part.strip().partition(":")
        try:
            if key == "spin":
                out["spin"] = float(val)
                if not out["spin"] > 0:
                    raise ValueError
            elif key == "alpha":
                out["alpha"] = int(val)
                if out["alpha"] < 0:
                    raise ValueError
            elif key == "side" and not val:
                out["side"] = True
            else:
                raise ValueError
        except ValueError:
            raise ValueError(f"symmetry {label!r}: {part!r} is not spin:S, alpha:K or side") from None
    return out


def members(R: np.ndarray, label: str, grid, q_stator: np.ndarray) -> np.ndarray:
    """Every pose (m, 3, 3) of the set ``label`` around ``R`` (R_stator_from_rotor); ``q_stator``:
    the first sensor's optical-centre direction (stator frame, unit)."""
    p = parse_label(label)
    spins = [0.0]
    if p["spin"]:
        n = max(int(round(360.0 / p["spin"])), 1)
        spins = [m * p["spin"] for m in range(n)]
    elif p["side"]:
        spins = [0.0, grid.d_beta_deg, -grid.d_beta_deg]
    da = math.radians(grid.d_alpha_deg)
    out = []
    for s in spins:
        Rs = R @ exp_so3(np.array([math.radians(s), 0.0, 0.0]))
        out.append(Rs)
        if p["alpha"]:
            q = Rs.T @ np.asarray(q_stator, float)
            axis = np.cross([1.0, 0.0, 0.0], q)
            nrm = np.linalg.norm(axis)
            if nrm < 1e-9:
                continue
            axis /= nrm
            for j in range(1, p["alpha"] + 1):
                for sg in (1.0, -1.0):
                    out.append(Rs @ exp_so3(sg * j * da * axis))
    return np.array(out)


def error_modulo_deg(R_est: np.ndarray, R_true: np.ndarray, label: str, grid, q_stator: np.ndarray) -> float:
    """Smallest rotation angle (deg) from ``R_true`` to any member of the set around ``R_est``."""
    M = members(R_est, label, grid, q_stator)
    tr = np.einsum("mij,ij->m", M, R_true)
    return float(np.degrees(np.arccos(np.clip((tr.max() - 1.0) / 2.0, -1.0, 1.0))))
