"""The patent's variable-reluctance (VR) spherical motor: pole layout, air-gap permeance, the
co-energy torque model and the minimum-energy inverse (US 5,319,577, "MOTOR CONTROL SYSTEM",
FIG. 6; "C. Motor Control Algorithm", FIG. 10, eq. 28-37; Appendix).  ``docs/motor.md`` derives
every formula used here and lists the errata of the printed text.

Frames and units (``gridvision.core.conventions``): stator frame XYZ with +X out of the stator
opening; rotor frame uvw with the shaft along +u; ``R_stator_from_rotor`` maps rotor to stator
coordinates.  SI inside: torque N*m (on the rotor, stator frame), magneto-motive force (mmf,
"current" U) in ampere-turns (A-turns), permeance in henry (H), inertia kg*m^2; the TOML edge
uses mm, degrees and micro-henry.

Magnetic circuit (the patent's model, current sources, unexcited iron rotor poles): stator pole j
carries mmf U_j; the gap between stator pole j and rotor pole i is a permeance P(phi_ij) that
depends only on the angle phi_ij between their centres C_sj and C_ri; all stator poles meet at
the stator shell (magnetic potential V, rotor centre 0).  Flux balance (no flux is lost):
``sum_ij P_ij (U_j - V) = 0`` gives ``V = a^T U`` with ``a_j = sum_i P_ij / sum_ij P_ij``.
Co-energy ``W = 1/2 sum_ij P_ij (U_j - V)^2``; torque on the rotor ``T = +dW/dtheta`` at
constant currents, theta a small rotation of the rotor about a stator-frame axis
(``R -> exp([theta]x) R``).  Since ``d phi_ij / d theta = e_ij = C_sj x C_ri / (R^2 sin phi_ij)``
and V is stationary in W (the flux balance is ``dW/dV = 0``), this is the patent's
``T = 1/2 sum_i sum_j (U_j - V)^2 dP/dphi(phi_ij) e_ij``, i.e. ``T_I = 1/2 U^T A_I U`` with
``A_I = sum_j w_jI (c_j - a)(c_j - a)^T`` and ``w_jI = sum_i dP/dphi(phi_ij) (e_ij . X_I)``
(:func:`torque_matrices`).  dP/dphi < 0, so each pair pulls its rotor pole towards its stator pole.

Inverse (:func:`allocate`): ``method="patent"`` is FIG. 10 as re-derived in ``docs/motor.md``
(principal control vectors of the Appendix, eq. 28, the decoupling eq. 30-31, the quartic
eq. 35 in its range eq. 36, the least-energy choice eq. 36-37, the U_max clamp of blocks
296-298); ``method="reference"`` minimises ``1/2 U^T U`` under the three torque constraints and
``|U_j| <= U_max`` with scipy's SLSQP from several starts, to judge it; the Lagrangian dual
(:func:`energy_lower_bound`) certifies the reference where it reaches the bound.

What the printed method achieves (``benchmarks/motor_allocation.py``, README "Spherical motor"):
U is confined to the span of the three principal vectors, and that span holds no exact solution
for 43-51 % of random requests on the presets (``ok`` false, zero currents; mostly "no root of
the quartic ... in the range of eq. 36"); where it finds one, its energy is 1.1x the reference's
(median; up to ~6x).  The reference finds currents for 99-100 % at ~60 ms each.  The patent
steps run compiled (:mod:`gridvision.motor.kernels`): ~28,000 requests per second on one core
in a batch, ~15,000 one :func:`allocate` call at a time.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

from ..core.config import ConfigError, from_mapping, load_toml, param, to_mapping
from . import kernels as mk

__all__ = [
    "MOTOR_PRESETS",
    "METHODS",
    "CLAMPS",
    "POLYHEDRA",
    "MU0_H_PER_M",
    "StatorPolesSpec",
    "RotorPolesSpec",
    "PermeanceSpec",
    "MotorSpec",
    "load_motor",
    "motor_preset",
    "motor_from_mapping",
    "motor_to_toml",
    "motor_to_json_dict",
    "permeance_table_angles_rad",
    "polyhedron_vertices",
    "permeance_H",
    "rotor_poles_stator",
    "pole_angles_rad",
    "flux_balance_weights",
    "coenergy_J",
    "torque_Nm",
    "torque_matrices",
    "shaft_inclination_rad",
    "in_cone",
    "principal_control_vector",
    "energy_lower_bound",
    "Allocation",
    "AllocationBatch",
    "allocate",
    "allocate_many",
    "PATENT_REASONS",
]

#: built-in motors, ``gridvision/presets/motor-NAME.toml``; the first is the default
MOTOR_PRESETS = ("dodeca-cube", "dodeca-octa")
#: inverse-torque methods of :func:`allocate`
METHODS = ("patent", "reference")
#: what the patent's U_max step does to a current above the limit: ``clip`` (FIG. 10 blocks
#: 296-298, each current on its own, so the torque changes direction too) or ``scale`` (all
#: currents by one factor, so the torque keeps its direction and shrinks by the factor squared)
CLAMPS = ("clip", "scale")
#: regular polyhedra for pole layouts (the patent's advice, col. "spherical motor 10")
POLYHEDRA = ("tetrahedron", "octahedron", "cube", "icosahedron", "dodecahedron")
#: vacuum permeability (the classical 4 pi 1e-7; the 2019 SI value differs by 5e-10 relative)
MU0_H_PER_M = 4e-7 * math.pi

_GOLDEN = (1.0 + math.sqrt(5.0)) / 2.0


# --------------------------------------------------------------------------- layouts


def polyhedron_vertices(name: str) -> np.ndarray:
    """Unit vertex directions ``(n, 3)`` of a regular polyhedron in its standard coordinates
    (``docs/motor.md`` lists them): tetrahedron (+-1, +-1, +-1) with an even number of minus
    signs; octahedron +-e_k; cube (+-1, +-1, +-1); icosahedron the cyclic permutations of
    (0, +-1, +-g); dodecahedron (+-1, +-1, +-1) and the cyclic permutations of (0, +-1/g, +-g),
    g the golden ratio."""
    g = _GOLDEN
    signs = [(a, b) for a in (-1.0, 1.0) for b in (-1.0, 1.0)]
    cube = [(a, b, c) for a in (-1.0, 1.0) for b in (-1.0, 1.0) for c in (-1.0, 1.0)]
    if name == "tetrahedron":
        v = [p for p in cube if p[0] * p[1] * p[2] > 0]
    elif name == "octahedron":
        v = [tuple(s * e) for e in np.eye(3) for s in (1.0, -1.0)]
    elif name == "cube":
        v = cube
    elif name == "icosahedron":
        v = [t for a, b in signs for t in ((0.0, a, b * g), (a, b * g, 0.0), (b * g, 0.0, a))]
    elif name == "dodecahedron":
        v = cube + [t for a, b in signs for t in ((0.0, a / g, b * g), (a / g, b * g, 0.0), (b * g, 0.0, a / g))]
    else:
        raise ValueError(f"unknown polyhedron {name!r} (polyhedra: {', '.join(POLYHEDRA)})")
    v = np.array(v, float)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _face_centres(v: np.ndarray) -> np.ndarray:
    """Unit outward normals of the faces of the convex polyhedron with vertices ``v``, sorted."""
    from scipy.spatial import ConvexHull

    normals = ConvexHull(v).equations[:, :3]
    normals = np.unique(np.round(normals / np.linalg.norm(normals, axis=1, keepdims=True), 9), axis=0)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _rotation_taking(d: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """The smallest rotation matrix taking unit ``d`` onto unit ``axis`` (Rodrigues)."""
    c = float(d @ axis)
    k = np.cross(d, axis)
    s = float(np.linalg.norm(k))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # half turn about any axis perpendicular to d
        p = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [0.0, 1.0, 0.0])
        p /= np.linalg.norm(p)
        return 2.0 * np.outer(p, p) - np.eye(3)
    k = k / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def _spin_about_x(spin_rad: float) -> np.ndarray:
    c, s = math.cos(spin_rad), math.sin(spin_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _placed_layout(polyhedron: str, axis_on: str, spin_deg: float) -> np.ndarray:
    """A polyhedron's vertices turned so that its first vertex (``axis_on="vertex"``) or its
    first face centre (``"face"``, sorted order) lies on +X, then spun by ``spin_deg`` about +X.
    The same placement serves the stator (axis +X) and the rotor (axis +u: rotor frame)."""
    v = polyhedron_vertices(polyhedron)
    d = v[0] if axis_on == "vertex" else _face_centres(v)[0]
    R = _spin_about_x(math.radians(spin_deg)) @ _rotation_taking(d, np.array([1.0, 0.0, 0.0]))
    return v @ R.T


def _angle_from_x(v: np.ndarray) -> np.ndarray:
    return np.arctan2(np.linalg.norm(v[:, 1:], axis=1), v[:, 0])


# --------------------------------------------------------------------------- specs

_LAYOUT_DOC = (
    "regular polyhedron whose vertices carry the poles (the patent's advice), or explicit to list them in `poles`"
)
_AXIS_ON_DOC = (
    "what of the polyhedron lies on the axis ({axis}) before the poles near it are left out: "
    "a vertex or a face centre (placement: docs/motor.md); "
)


@dataclass(frozen=True)
class StatorPolesSpec:
    """Stator poles (TOML ``[motor.stator]``), in the stator frame; +X is the opening.

    Poles of a polyhedron layout whose face would reach into the stator opening (closer to +X
    than the opening half-angle plus the pole half-angle) are left out: the shaft passes there.
    """

    polyhedron: str = param("dodecahedron", choices=POLYHEDRA + ("explicit",), doc=_LAYOUT_DOC)
    axis_on: str = param(
        "face",
        choices=("vertex", "face"),
        doc=_AXIS_ON_DOC.format(axis="+X") + "a dodecahedron face on +X leaves 15 of 20 "
        "vertices (the 5 of that face are in the opening)",
    )
    spin_deg: float = param(0.0, unit="deg", range=(-360.0, 360.0), doc="turn of the layout about +X after placing it")
    pole_half_angle_deg: float = param(
        18.0,
        unit="deg",
        range=(0.5, 60.0),
        doc="angular radius of a stator pole face seen from the centre; "
        "18 deg keeps the dodecahedron's faces apart (41.8 deg "
        "between neighbours)",
    )
    poles: tuple[tuple[float, float, float], ...] = param(
        (),
        doc='explicit: pole centre directions [x, y, z] (normalised; stator frame); only with polyhedron = "explicit"',
    )


@dataclass(frozen=True)
class RotorPolesSpec:
    """Rotor poles (TOML ``[motor.rotor]``), in the rotor frame; +u is the shaft.

    Iron cores without coils (the patent's choice, so no wiring moves).  Poles of a polyhedron
    layout whose face would reach the shaft's foot are left out.
    """

    polyhedron: str = param("cube", choices=POLYHEDRA + ("explicit",), doc=_LAYOUT_DOC)
    axis_on: str = param(
        "face",
        choices=("vertex", "face"),
        doc=_AXIS_ON_DOC.format(axis="+u") + "a cube face on +u keeps all 8 vertices, 54.7 deg from the shaft",
    )
    spin_deg: float = param(0.0, unit="deg", range=(-360.0, 360.0), doc="turn of the layout about +u after placing it")
    pole_half_angle_deg: float = param(
        25.0,
        unit="deg",
        range=(0.5, 60.0),
        doc="angular radius of a rotor pole face; larger than the "
        "stator's so that a rotor pole inside a stator pole "
        "(centres closer than the difference) feels no torque "
        "instead of a kink",
    )
    poles: tuple[tuple[float, float, float], ...] = param(
        (),
        doc='explicit: pole centre directions [u, v, w] (normalised; rotor frame); only with polyhedron = "explicit"',
    )


@dataclass(frozen=True)
class PermeanceSpec:
    """Air-gap permeance P(phi) of one stator-rotor pole pair (TOML ``[motor.permeance]``).

    ``overlap``: the parallel-flux air-gap permeance P = mu0 A / g (e.g. Hanselman, *Brushless
    Permanent Magnet Motor Design*, ch. 2; the overlap-area model of VR pole pairs), with A the
    overlap of the two circular pole faces (radii R rho_s and R rho_r, centres R phi apart along
    the sphere, treated as flat discs), plus a constant leakage.  ``dP/dphi = -mu0 R L(R phi) / g``,
    L the length of the common chord of the two discs.  It is C1 in phi; for equal face radii it
    has a kink at phi = 0 (dP/dphi jumps from 0 to -2 mu0 R r / g), where e_ij has no direction:
    the torque term of an exactly aligned pair is taken as 0.  ``table``: P at user angles,
    joined by a monotone cubic (PCHIP slopes, zero slope at both ends so that the even function
    P(|phi|) is smooth at 0), constant beyond the last angle.
    """

    model: str = param(
        "overlap",
        choices=("overlap", "table"),
        doc="overlap: mu0 A_overlap / g of two circular pole faces plus leakage; table: phi_deg / P_uH",
    )
    air_gap_mm: float = param(0.5, unit="mm", range=(0.01, 20.0), doc="radial air gap g (overlap model)")
    leakage_fraction: float = param(
        0.0,
        range=(0.0, 1.0),
        doc="overlap model: a constant permeance added to every pair (leakage "
        "that does not depend on phi), as a fraction of the aligned one; it "
        "makes no torque but sets how the stator-shell potential V weighs "
        "poles that face no rotor pole",
    )
    phi_deg: tuple[float, ...] = param(
        (), unit="deg", doc="table model: angles, from 0, increasing, up to 180; P is constant beyond the last"
    )
    P_uH: tuple[float, ...] = param((), unit="uH", doc="table model: permeance at each angle (>= 0)")


@dataclass(frozen=True)
class MotorSpec:
    """A VR spherical motor (TOML ``[motor]`` with ``[motor.stator]``, ``[motor.rotor]``,
    ``[motor.permeance]``).  Pole directions: :attr:`stator_poles` ``(n_s, 3)`` in the stator
    frame, :attr:`rotor_poles` ``(n_r, 3)`` in the rotor frame (unit vectors).

    Feasible cone: an orientation is inside when the shaft +u (stator frame: the first column
    of ``R_stator_from_rotor``) is within ``cone_half_angle_deg`` of +X (:func:`in_cone`).  The
    stator opening's half-angle is the cone's plus the shaft's own angular radius
    ``asin(shaft_radius_mm / radius_mm)``; stator pole faces stay outside it.
    """

    name: str = param("custom", doc="motor name, written into outputs")
    radius_mm: float = param(
        50.0,
        unit="mm",
        range=(5.0, 2000.0),
        doc="rotor radius R (pole faces on this sphere); the rig's grid sphere is its own radius",
    )
    current_limit_At: float = param(
        1500.0,
        unit="A-turns",
        range=(1.0, 1e7),
        doc="U_max, the largest mmf magnitude of one stator coil (FIG. 10 block 296); e.g. 300 turns at 5 A",
    )
    inertia_kg_m2: tuple[float, ...] = param(
        (4.1e-3, 5.1e-3, 5.1e-3),
        unit="kg m^2",
        doc="rotor inertia about its centre, rotor frame: 3 principal "
        "values (u, v, w) or 9 (a symmetric 3x3, row by row); the "
        "default is a solid steel ball of R = 50 mm (2/5 m R^2 = "
        "4.1e-3) with a 12 mm x 100 mm steel shaft on +u (+1e-3 "
        "about v and w)",
    )
    friction_Nm_s: float = param(
        1e-3,
        unit="N m s/rad",
        range=(0.0, 1e3),
        doc="viscous friction: torque -friction * angular velocity (bearing and air; an assumed figure)",
    )
    cone_half_angle_deg: float = param(
        30.0,
        unit="deg",
        range=(0.0, 89.0),
        doc="largest shaft inclination from +X (the work space through the opening); Table 2 motions reach 14 deg",
    )
    shaft_radius_mm: float = param(
        6.0,
        unit="mm",
        range=(0.0, 1000.0),
        doc="shaft radius: widens the stator opening beyond the cone and keeps rotor poles off the shaft's foot",
    )
    stator: StatorPolesSpec = dataclasses.field(default_factory=StatorPolesSpec)
    rotor: RotorPolesSpec = dataclasses.field(default_factory=RotorPolesSpec)
    permeance: PermeanceSpec = dataclasses.field(default_factory=PermeanceSpec)

    def __post_init__(self):
        if len(self.inertia_kg_m2) not in (3, 9):
            raise ValueError(
                f"inertia_kg_m2: expected 3 principal values or 9 (3x3 row by row), got {len(self.inertia_kg_m2)}"
            )
        J = self.inertia_rotor_kg_m2
        if not np.allclose(J, J.T, rtol=1e-9, atol=1e-15):
            raise ValueError("inertia_kg_m2: the 3x3 inertia is not symmetric")
        ev = np.linalg.eigvalsh(J)
        if ev[0] <= 0:
            raise ValueError(f"inertia_kg_m2: not positive definite (eigenvalues {', '.join(f'{x:g}' for x in ev)})")
        if ev[2] > ev[0] + ev[1] + 1e-12 * ev[2]:
            raise ValueError(
                f"inertia_kg_m2: principal moments {', '.join(f'{x:g}' for x in ev)} break the "
                f"triangle inequality (no rigid body has them)"
            )
        if self.shaft_radius_mm >= self.radius_mm:
            raise ValueError(
                f"shaft_radius_mm: {self.shaft_radius_mm:g} mm is not smaller than radius_mm {self.radius_mm:g} mm"
            )
        if self.opening_half_angle_rad >= math.pi / 2:
            raise ValueError(
                f"cone_half_angle_deg: {self.cone_half_angle_deg:g} deg plus the shaft's "
                f"{math.degrees(self.shaft_half_angle_rad):.1f} deg opens the stator past "
                f"its equator"
            )
        self._check_permeance()
        s, r = self.stator_poles, self.rotor_poles  # builds and checks both pole sets
        if len(s) < 2:
            raise ValueError(f"stator: {len(s)} pole(s) left outside the opening; the flux needs at least 2")
        if len(r) < 1:
            raise ValueError("rotor: no pole left off the shaft")

    # ----------------------------------------------------------------- derived geometry

    @property
    def current_limit(self) -> float:
        """U_max in A-turns (the contract's name for :attr:`current_limit_At`)."""
        return self.current_limit_At

    @property
    def radius_m(self) -> float:
        """Rotor radius R in metres."""
        return self.radius_mm * 1e-3

    @cached_property
    def inertia_rotor_kg_m2(self) -> np.ndarray:
        """The 3x3 inertia about the centre in the rotor frame (kg m^2); the stator-frame one is
        ``R @ J @ R.T``."""
        v = np.asarray(self.inertia_kg_m2, float)
        return np.diag(v) if v.size == 3 else v.reshape(3, 3)

    @property
    def cone_half_angle_rad(self) -> float:
        """Largest shaft inclination from +X (rad)."""
        return math.radians(self.cone_half_angle_deg)

    @property
    def shaft_half_angle_rad(self) -> float:
        """Angular radius of the shaft seen from the centre, ``asin(shaft_radius / R)`` (rad)."""
        return math.asin(self.shaft_radius_mm / self.radius_mm)

    @property
    def opening_half_angle_rad(self) -> float:
        """Half-angle of the stator opening about +X: cone plus shaft (rad)."""
        return self.cone_half_angle_rad + self.shaft_half_angle_rad

    @property
    def stator_pole_half_angle_rad(self) -> float:
        """rho_s, angular radius of a stator pole face (rad)."""
        return math.radians(self.stator.pole_half_angle_deg)

    @property
    def rotor_pole_half_angle_rad(self) -> float:
        """rho_r, angular radius of a rotor pole face (rad)."""
        return math.radians(self.rotor.pole_half_angle_deg)

    @cached_property
    def stator_poles(self) -> np.ndarray:
        """Stator pole centres C_sj / R, ``(n_s, 3)`` unit vectors in the stator frame."""
        return _pole_set(
            self.stator, "stator", self.stator_pole_half_angle_rad, self.opening_half_angle_rad, "the stator opening"
        )

    @cached_property
    def rotor_poles(self) -> np.ndarray:
        """Rotor pole centres C_ri / R, ``(n_r, 3)`` unit vectors in the rotor frame."""
        return _pole_set(self.rotor, "rotor", self.rotor_pole_half_angle_rad, self.shaft_half_angle_rad, "the shaft")

    @property
    def n_stator(self) -> int:
        """Number of stator poles (coils, currents) n_s."""
        return len(self.stator_poles)

    @property
    def n_rotor(self) -> int:
        """Number of rotor poles n_r."""
        return len(self.rotor_poles)

    def _check_permeance(self) -> None:
        p = self.permeance
        if p.model == "overlap":
            if p.phi_deg or p.P_uH:
                raise ValueError('permeance.phi_deg / P_uH: only with model = "table"')
            return
        phi, P = np.asarray(p.phi_deg, float), np.asarray(p.P_uH, float)
        if len(phi) < 3 or len(phi) != len(P):
            raise ValueError(
                f'permeance: model "table" needs phi_deg and P_uH of equal length >= 3 (got {len(phi)} and {len(P)})'
            )
        if phi[0] != 0.0:
            raise ValueError(f"permeance.phi_deg[0]: the table starts at 0 deg, got {phi[0]:g}")
        bad = np.flatnonzero(np.diff(phi) <= 0)
        if bad.size:
            raise ValueError(
                f"permeance.phi_deg[{bad[0] + 1}]: angles must increase ({phi[bad[0]]:g} then {phi[bad[0] + 1]:g})"
            )
        if phi[-1] > 180.0:
            raise ValueError(f"permeance.phi_deg[{len(phi) - 1}]: {phi[-1]:g} deg is past 180")
        neg = np.flatnonzero(P < 0)
        if neg.size:
            raise ValueError(f"permeance.P_uH[{neg[0]}]: permeance {P[neg[0]]:g} uH is negative")
        if not P.any():
            raise ValueError("permeance.P_uH: all zero (no flux, no torque)")

    @cached_property
    def _kernel_args(self) -> tuple:
        """(S, Rp, model, prm, tx, ty, tm, cos_cut, P_far) for :mod:`gridvision.motor.kernels`."""
        S = np.ascontiguousarray(self.stator_poles, dtype=float)
        Rp = np.ascontiguousarray(self.rotor_poles, dtype=float)
        if self.permeance.model == "table":
            tx, ty, tm = self._table
            return S, Rp, 1, np.zeros(5), tx, ty, tm, math.cos(tx[-1]), float(ty[-1])
        R = self.radius_m
        r1, r2 = R * self.stator_pole_half_angle_rad, R * self.rotor_pole_half_angle_rad
        g = self.permeance.air_gap_mm * 1e-3
        leak = self.permeance.leakage_fraction * MU0_H_PER_M * math.pi * min(r1, r2) ** 2 / g
        cut = min(math.pi, (r1 + r2) / R)
        z = np.zeros(1)
        return S, Rp, 0, np.array([R, g, r1, r2, leak]), z, z, z, math.cos(cut), leak

    @cached_property
    def _table(self):
        """(phi knots rad, P knots H, slopes H/rad) of the table model."""
        from scipy.interpolate import PchipInterpolator

        phi = np.deg2rad(np.asarray(self.permeance.phi_deg, float))
        P = np.asarray(self.permeance.P_uH, float) * 1e-6
        m = PchipInterpolator(phi, P).derivative()(phi)
        m[0] = m[-1] = 0.0
        return phi, P, m


def _pole_set(spec, which: str, rho: float, keep_out_rad: float, what: str) -> np.ndarray:
    """Pole directions of one side: a placed polyhedron minus the poles that reach ``keep_out``
    of +X, or the explicit list (refused where it reaches it); faces must not overlap."""
    if spec.polyhedron == "explicit":
        if not spec.poles:
            raise ValueError(f'{which}.poles: polyhedron = "explicit" needs a list of [x, y, z]')
        v = np.asarray(spec.poles, float)
        n = np.linalg.norm(v, axis=1)
        if np.any(n < 1e-9):
            i = int(np.argmax(n < 1e-9))
            raise ValueError(f"{which}.poles[{i}]: a zero vector has no direction")
        v = v / n[:, None]
        ang = _angle_from_x(v)
        bad = np.flatnonzero(ang - rho < keep_out_rad - 1e-12)
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{which}.poles[{i}]: its face ({math.degrees(rho):g} deg) comes within "
                f"{math.degrees(ang[i] - rho):.2f} deg of the axis, inside {what} "
                f"({math.degrees(keep_out_rad):.2f} deg)"
            )
    else:
        if spec.poles:
            raise ValueError(f'{which}.poles: an explicit list needs polyhedron = "explicit" (got {spec.polyhedron!r})')
        v = _placed_layout(spec.polyhedron, spec.axis_on, spec.spin_deg)
        v = v[_angle_from_x(v) - rho >= keep_out_rad - 1e-9]
    c = np.clip(v @ v.T, -1.0, 1.0)
    np.fill_diagonal(c, -1.0)
    i, j = np.unravel_index(int(np.argmax(c)), c.shape)
    if len(v) > 1 and math.acos(c[i, j]) < 2 * rho - 1e-9:
        raise ValueError(
            f"{which}: pole faces {i} and {j} overlap ({math.degrees(math.acos(c[i, j])):.2f} deg "
            f"apart, faces of {math.degrees(rho):g} deg half-angle need "
            f"{2 * math.degrees(rho):.2f}); make pole_half_angle_deg smaller"
        )
    v.setflags(write=False)
    return v


# --------------------------------------------------------------------------- loading


def motor_from_mapping(data: dict, source: str) -> MotorSpec:
    """Build a :class:`MotorSpec` from a parsed TOML document (``[motor]`` and its sub-tables);
    errors name ``source`` and the key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a TOML document")
    extra = sorted(set(data) - {"motor"})
    if extra:
        raise ConfigError(
            f"{source}: unknown table [{extra[0]}] (a motor file has [motor], [motor.stator], "
            f"[motor.rotor], [motor.permeance])"
        )
    if "motor" not in data:
        raise ConfigError(f"{source}: no [motor] table")

    def sub(cls):
        return lambda v, key: from_mapping(cls, v, source, key)

    nested = {"stator": sub(StatorPolesSpec), "rotor": sub(RotorPolesSpec), "permeance": sub(PermeanceSpec)}
    top = data["motor"]
    return from_mapping(MotorSpec, top, source, "motor", nested)


def motor_preset(name: str) -> MotorSpec:
    """A built-in motor (``gridvision/presets/motor-NAME.toml``; names in :data:`MOTOR_PRESETS`)."""
    if name not in MOTOR_PRESETS:
        raise ConfigError(f"unknown motor preset {name!r} (presets: {', '.join(MOTOR_PRESETS)})")
    import tomllib

    text = resources.files("gridvision").joinpath("presets", f"motor-{name}.toml").read_text()
    return motor_from_mapping(tomllib.loads(text), f"preset {name}")


def load_motor(path_or_preset: str | Path) -> MotorSpec:
    """A motor from a TOML file, or a preset by name (:data:`MOTOR_PRESETS`)."""
    name = str(path_or_preset)
    if name in MOTOR_PRESETS:
        return motor_preset(name)
    path = Path(name)
    return motor_from_mapping(load_toml(path), str(path))


def motor_to_toml(motor: MotorSpec) -> str:
    """TOML text that :func:`load_motor` reads back to an equal :class:`MotorSpec`."""
    from ..rig.spec import dump_toml

    m = to_mapping(motor)
    top = {k: v for k, v in m.items() if k not in ("stator", "rotor", "permeance")}
    for k in ("stator", "rotor", "permeance"):
        top[k] = {kk: vv for kk, vv in m[k].items() if vv != []}
    return dump_toml({"motor": top})


def permeance_table_angles_rad(motor: MotorSpec, step_deg: float = 0.05) -> np.ndarray:
    """Angles (rad, sorted) at which ``motor export`` tabulates P and dP/dphi: every ``step_deg``
    from 0 to 180 deg, the table model's own knots, and, for the overlap model, a geometric ladder
    (from 3 deg away, ratio 0.93, down to ~3e-10 rad) on both sides of the two tangencies of the
    pole faces (|rho_s - rho_r| and rho_s + rho_r), where dP/dphi has square-root ends: linear
    interpolation of the table then reproduces the slope to ~1e-4 of its peak everywhere."""
    phi = [np.deg2rad(np.arange(0.0, 180.0 + step_deg / 2, step_deg))]
    if motor.permeance.model == "table":
        phi.append(motor._table[0])
    else:
        rs, rr = motor.stator_pole_half_angle_rad, motor.rotor_pole_half_angle_rad
        ladder = math.radians(3.0) * 0.93 ** np.arange(0, 260)
        for pt in (abs(rs - rr), rs + rr):
            phi.append(np.array([pt]))
            phi.append(pt + ladder)
            phi.append(pt - ladder)
    phi = np.unique(np.concatenate(phi))
    return phi[(phi >= 0.0) & (phi <= math.pi)]


def motor_to_json_dict(motor: MotorSpec, table_step_deg: float = 0.05) -> dict:
    """The model as data (``gridvision motor export``): pole unit vectors with their frames, R,
    the permeance table phi / P / dP/dphi (:func:`permeance_table_angles_rad`), U_max, inertia,
    friction, the cone, and the formulas that turn them into a torque, so that anyone can
    recompute ``T = 1/2 sum_ij (U_j - V)^2 dP/dphi(phi_ij) e_ij`` with their own code."""
    phi = permeance_table_angles_rad(motor, table_step_deg)
    P, dP = permeance_H(motor, phi)
    return {
        "format": "gridvision-motor/1",
        "name": motor.name,
        "units": {
            "length": "m",
            "angle": "rad",
            "mmf": "A-turns",
            "permeance": "H",
            "torque": "N m",
            "inertia": "kg m^2",
            "friction": "N m s/rad",
        },
        "frames": {
            "stator": "XYZ, +X out of the stator opening; torques are stator-frame",
            "rotor": "uvw, +u along the shaft; R_stator_from_rotor maps rotor to stator coordinates",
            "orientation": "quaternion w, x, y, z of R_stator_from_rotor",
        },
        "radius_m": motor.radius_m,
        "stator_poles_stator_frame": motor.stator_poles.tolist(),
        "rotor_poles_rotor_frame": motor.rotor_poles.tolist(),
        "stator_pole_half_angle_rad": motor.stator_pole_half_angle_rad,
        "rotor_pole_half_angle_rad": motor.rotor_pole_half_angle_rad,
        "current_limit_At": motor.current_limit_At,
        "inertia_rotor_frame_kg_m2": motor.inertia_rotor_kg_m2.tolist(),
        "friction_Nm_s_per_rad": motor.friction_Nm_s,
        "cone_half_angle_rad": motor.cone_half_angle_rad,
        "shaft_radius_m": motor.shaft_radius_mm * 1e-3,
        "permeance": {
            "model": motor.permeance.model,
            "air_gap_m": motor.permeance.air_gap_mm * 1e-3,
            "leakage_fraction": motor.permeance.leakage_fraction,
            "phi_rad": phi.tolist(),
            "P_H": P.tolist(),
            "dP_dphi_H_per_rad": dP.tolist(),
        },
        "torque_model": {
            "pair_angle": "phi_ij = angle between stator pole j (stator frame) and R @ rotor pole i",
            "flux_balance": "V = sum_ij P_ij U_j / sum_ij P_ij (rotor poles unexcited)",
            "e_ij": "C_sj x C_ri / |C_sj x C_ri| (= C_sj x C_ri / (R^2 sin phi_ij)); 0 where sin phi_ij = 0",
            "torque": "T = 1/2 sum_i sum_j (U_j - V)^2 dP/dphi(phi_ij) e_ij, on the rotor, stator frame",
            "energy": "1/2 sum_j U_j^2 (A-turns^2: the patent's cost J)",
        },
    }


# --------------------------------------------------------------------------- permeance & torque


def permeance_H(motor: MotorSpec, phi_rad) -> tuple[np.ndarray, np.ndarray]:
    """Pole-pair permeance ``P(phi)`` (H) and its slope ``dP/dphi`` (H/rad) at angles ``phi_rad``
    (any shape, 0..pi) between a stator and a rotor pole centre (:class:`PermeanceSpec`)."""
    phi = np.asarray(phi_rad, float)
    p = motor.permeance
    if p.model == "table":
        x, y, m = motor._table
        t = np.clip(phi, 0.0, x[-1])
        k = np.clip(np.searchsorted(x, t, side="right") - 1, 0, len(x) - 2)
        h = x[k + 1] - x[k]
        s = (t - x[k]) / h
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        P = h00 * y[k] + h10 * h * m[k] + h01 * y[k + 1] + h11 * h * m[k + 1]
        dP = (
            (6 * s**2 - 6 * s) * y[k]
            + (3 * s**2 - 4 * s + 1) * h * m[k]
            + (-6 * s**2 + 6 * s) * y[k + 1]
            + (3 * s**2 - 2 * s) * h * m[k + 1]
        ) / h
        dP = np.where(phi > x[-1], 0.0, dP)
        return P, dP
    R = motor.radius_m
    g = p.air_gap_mm * 1e-3
    r1, r2 = R * motor.stator_pole_half_angle_rad, R * motor.rotor_pole_half_angle_rad
    d = R * phi
    lo, hi = abs(r1 - r2), r1 + r2
    lens = (d > lo) & (d < hi)
    dd = np.where(lens, d, 0.5 * (lo + hi))
    c1 = np.clip((dd**2 + r1**2 - r2**2) / (2 * dd * r1), -1.0, 1.0)
    c2 = np.clip((dd**2 + r2**2 - r1**2) / (2 * dd * r2), -1.0, 1.0)
    q = np.sqrt(np.maximum((-dd + r1 + r2) * (dd + r1 - r2) * (dd - r1 + r2) * (dd + r1 + r2), 0.0))
    area = np.where(
        lens,
        r1**2 * np.arccos(c1) + r2**2 * np.arccos(c2) - 0.5 * q,
        np.where(d <= lo, math.pi * min(r1, r2) ** 2, 0.0),
    )
    chord = np.where(lens, q / dd, 0.0)
    full = MU0_H_PER_M * math.pi * min(r1, r2) ** 2 / g
    return MU0_H_PER_M * area / g + p.leakage_fraction * full, -MU0_H_PER_M * R * chord / g


def rotor_poles_stator(motor: MotorSpec, R_stator_from_rotor) -> np.ndarray:
    """Rotor pole directions in the stator frame, ``(..., n_r, 3)`` for ``R`` of shape ``(..., 3, 3)``."""
    R = np.asarray(R_stator_from_rotor, float)
    return np.einsum("...ab,rb->...ra", R, motor.rotor_poles)


def _pairs(motor: MotorSpec, R_stator_from_rotor):
    """phi ``(..., n_s, n_r)``, e ``(..., n_s, n_r, 3)`` (unit, 0 where undefined), P, dP/dphi."""
    C_r = rotor_poles_stator(motor, R_stator_from_rotor)
    S = motor.stator_poles
    cos = np.einsum("sa,...ra->...sr", S, C_r)
    cross = np.cross(S[:, None, :], C_r[..., None, :, :])
    sin = np.linalg.norm(cross, axis=-1)
    phi = np.arctan2(sin, cos)
    e = cross / np.where(sin > 1e-12, sin, np.inf)[..., None]
    P, dP = permeance_H(motor, phi)
    return phi, e, P, dP


def pole_angles_rad(motor: MotorSpec, R_stator_from_rotor) -> np.ndarray:
    """phi_ij, the angle between stator pole j and rotor pole i, ``(..., n_s, n_r)`` (rad)."""
    return _pairs(motor, R_stator_from_rotor)[0]


def flux_balance_weights(motor: MotorSpec, R_stator_from_rotor) -> np.ndarray:
    """The patent's a_j = sum_i P_ij / sum_ij P_ij, ``(..., n_s)``, so that the stator-shell
    potential is V = a . U (flux balance, rotor poles unexcited); 0 where no pair has permeance."""
    P = _pairs(motor, R_stator_from_rotor)[2]
    Pj = P.sum(axis=-1)
    tot = Pj.sum(axis=-1, keepdims=True)
    return Pj / np.where(tot > 0, tot, np.inf)


def coenergy_J(motor: MotorSpec, R_stator_from_rotor, U_At) -> np.ndarray:
    """Magnetic co-energy W = 1/2 sum_ij P(phi_ij) (U_j - V)^2 (J) at stator mmfs ``U_At``
    ``(..., n_s)``, V from the flux balance; the torque is +dW/dtheta at constant U."""
    _, _, P, _ = _pairs(motor, R_stator_from_rotor)
    U = np.asarray(U_At, float)
    Pj = P.sum(axis=-1)
    tot = Pj.sum(axis=-1)
    V = (Pj * U).sum(axis=-1) / np.where(tot > 0, tot, np.inf)
    return 0.5 * (Pj * (U - V[..., None]) ** 2).sum(axis=-1)


def torque_Nm(motor: MotorSpec, R_stator_from_rotor, U_At) -> np.ndarray:
    """Torque on the rotor, stator frame (N m), ``(..., 3)``, from stator mmfs ``U_At`` ``(..., n_s)``
    by the patent's direct sum ``T = 1/2 sum_i sum_j (U_j - V)^2 dP/dphi(phi_ij) e_ij``."""
    _, e, P, dP = _pairs(motor, R_stator_from_rotor)
    U = np.asarray(U_At, float)
    Pj = P.sum(axis=-1)
    tot = Pj.sum(axis=-1)
    V = (Pj * U).sum(axis=-1) / np.where(tot > 0, tot, np.inf)
    y2 = (U - V[..., None]) ** 2
    return 0.5 * np.einsum("...s,...sr,...sra->...a", y2, dP, e)


def torque_matrices(motor: MotorSpec, R_stator_from_rotor) -> np.ndarray:
    """The patent's symmetric ``A_I`` (H/rad), ``(..., 3, n_s, n_s)``, with ``T_I = 1/2 U^T A_I U``:
    ``A_I = sum_j w_jI (c_j - a)(c_j - a)^T = diag(w_I) - w_I a^T - a w_I^T + (sum_j w_jI) a a^T``,
    ``w_jI = sum_i dP/dphi(phi_ij) e_ij,I``, a the flux-balance weights, c_j the j-th unit vector."""
    _, e, P, dP = _pairs(motor, R_stator_from_rotor)
    w = np.einsum("...sr,...sra->...as", dP, e)  # (..., 3, n_s)
    Pj = P.sum(axis=-1)
    tot = Pj.sum(axis=-1, keepdims=True)
    a = (Pj / np.where(tot > 0, tot, np.inf))[..., None, :]  # (..., 1, n_s)
    n = motor.n_stator
    A = w[..., :, :, None] * np.eye(n)
    A = A - w[..., :, :, None] * a[..., :, None, :] - a[..., :, :, None] * w[..., :, None, :]
    A = A + w.sum(axis=-1)[..., None, None] * a[..., :, :, None] * a[..., :, None, :]
    return A


def shaft_inclination_rad(R_stator_from_rotor) -> np.ndarray:
    """Angle of the shaft +u (stator frame: the first column of R) from +X (rad), ``(...)``."""
    R = np.asarray(R_stator_from_rotor, float)
    return np.arctan2(np.hypot(R[..., 1, 0], R[..., 2, 0]), R[..., 0, 0])


def in_cone(motor: MotorSpec, R_stator_from_rotor) -> np.ndarray:
    """Whether the orientation is in the feasible cone (shaft within ``cone_half_angle_deg`` of +X)."""
    return shaft_inclination_rad(R_stator_from_rotor) <= motor.cone_half_angle_rad + 1e-12


# --------------------------------------------------------------------------- the Appendix


def principal_control_vector(A, T) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Appendix theorem for one constraint ``T = 1/2 u^T A u``: the least-energy
    ``u* = (2T / lambda*)^(1/2) u_hat`` with ``lambda* = lambda_max(A)`` for T >= 0 and
    ``lambda_min(A)`` for T < 0, u_hat its unit eigenvector; ``J* = T / lambda*``.

    Broadcasts: ``A (..., n, n)``, ``T (...)``.  Returns ``(u_hat (..., n), lambda* (...),
    u* (..., n))``; u* is NaN where the sign of lambda* cannot give T (no solution: erratum, the
    printed proof assumes one exists), 0 where T = 0.
    """
    A = np.asarray(A, float)
    T = np.asarray(T, float)
    lam, vec = np.linalg.eigh(A)
    n = A.shape[-1]
    idx = np.where(T >= 0, n - 1, 0)
    lam_star = np.take_along_axis(lam, idx[..., None], axis=-1)[..., 0]
    u_hat = np.take_along_axis(vec, idx[..., None, None], axis=-1)[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = 2 * T / lam_star
    scale = np.where(T == 0, 0.0, np.where(ratio > 0, np.sqrt(np.abs(ratio)), np.nan))
    return u_hat, lam_star, scale[..., None] * u_hat


def _dual(A, T):
    """The Lagrangian dual of min 1/2 U^T U s.t. T_I = 1/2 U^T A_I U: on the plane c . T = 1,
    ``J >= 1 / lambda_max(A_c)`` (``A_c = sum_I c_I A_I``; Rayleigh, as in the Appendix), and
    ``lambda_max(A_c)`` is convex in c, so its minimum on the plane is found reliably (Nelder-Mead
    in the plane's 2-D coordinates).  Returns ``(bound, U_candidate)``: the bound (``inf`` when
    some c on the plane has lambda_max <= 0: no current makes T) and ``sqrt(2 / lambda) v``, v
    the top unit eigenvector at the minimum, which makes T exactly when the bound is attained
    (strong duality; then it is the global minimum)."""
    from scipy.optimize import minimize

    A = np.asarray(A, float)
    T = np.asarray(T, float)
    n = A.shape[-1]
    nT = float(np.linalg.norm(T))
    if nT == 0:
        return 0.0, np.zeros(n)
    sA = float(np.max(np.abs(A))) or 1.0
    An = A / sA
    t = T / nT
    # orthonormal basis (p, q) of the plane's directions, t-perpendicular
    p = np.cross(t, [1.0, 0.0, 0.0] if abs(t[0]) < 0.9 else [0.0, 1.0, 0.0])
    p /= np.linalg.norm(p)
    q = np.cross(t, p)
    infeasible = [False]

    def f(ab):
        c = t + ab[0] * p + ab[1] * q
        lam, vec = np.linalg.eigh(np.tensordot(c, An, axes=1))
        if lam[-1] <= 1e-14:
            infeasible[0] = True
        g = np.einsum("a,Iab,b->I", vec[:, -1], An, vec[:, -1])  # d lambda_max / d c
        return float(lam[-1]), np.array([g @ p, g @ q])

    # convex and smooth where lambda_max is simple: BFGS; Nelder-Mead where BFGS stops short
    best = minimize(f, np.zeros(2), jac=True, method="BFGS", options={"gtol": 1e-10, "maxiter": 200})
    if infeasible[0]:
        return math.inf, np.zeros(n)
    if not best.success and np.linalg.norm(best.jac) > 1e-7:
        nm = minimize(
            lambda ab: f(ab)[0], best.x, method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-15, "maxiter": 4000}
        )
        if nm.fun < best.fun:
            best = nm
        if infeasible[0]:
            return math.inf, np.zeros(n)
    c = t + best.x[0] * p + best.x[1] * q
    lam, vec = np.linalg.eigh(np.tensordot(c, An, axes=1))
    if lam[-1] <= 1e-14:
        return math.inf, np.zeros(n)
    # unit-torque problem: J = 1 / lambda; back to the real scale: U^2 scales with |T| / sA
    scale = math.sqrt(nT / sA)
    return nT / sA / lam[-1], math.sqrt(2.0 / lam[-1]) * vec[:, -1] * scale


def energy_lower_bound(A, T) -> float:
    """A lower bound (A-turns^2) on min 1/2 U^T U subject to ``T_I = 1/2 U^T A_I U`` (I = 1..3):
    the Appendix's Rayleigh argument applied to every combination c . T = 1/2 U^T A_c U gives
    ``J >= (c . T) / lambda_max(sum_I c_I A_I)``; its maximum over c (the Lagrangian dual, a
    convex problem) is this bound.  The box |U_j| <= U_max is ignored.  ``inf`` when no current
    makes T.  A solution that reaches it is globally optimal (``docs/motor.md``)."""
    return _dual(A, T)[0]


# --------------------------------------------------------------------------- allocation results


#: reason texts of the patent method's failures (index = code; 0 is success)
PATENT_REASONS = (
    "",
    "infeasible: A_I has no eigenvalue of the sign of T_I (Appendix: no current gives that component)",
    "the three principal control vectors are linearly dependent (eq. 28 spans less than 3 dimensions)",
    "no pair of the torque equations (29a-c) decouples: eq. 30 has complex eigenvalues for every pair",
    "no root of the quartic (eq. 35) lies in the range of eq. 36: no solution in the span of u1, u2, u3",
    "no root of the quartic survives the back-substitution into eq. 32c",
)


@dataclass(frozen=True)
class Allocation:
    """Stator currents for a requested torque (:func:`allocate`).

    ``currents`` (n_s,) mmf per stator coil (A-turns; zeros when not ``ok``); ``torque_Nm`` (3,)
    the torque they make (stator frame, by :func:`torque_Nm`); ``energy`` = 1/2 U^T U
    (A-turns^2, the patent's cost J); ``clamped``: the U_max step changed a current, so
    ``torque_Nm`` differs from ``requested_Nm``; ``ok``: the method found currents (clamped or
    not); ``reason``: why not, or what the clamp did ("" when neither)."""

    currents: np.ndarray
    torque_Nm: np.ndarray
    energy: float
    clamped: bool
    method: str
    ok: bool
    reason: str
    requested_Nm: np.ndarray

    @property
    def torque_error_Nm(self) -> float:
        """|torque made - torque requested| (N m)."""
        return float(np.linalg.norm(self.torque_Nm - self.requested_Nm))


@dataclass(frozen=True)
class AllocationBatch:
    """Many allocations as arrays (:func:`allocate_many`): ``currents (N, n_s)``,
    ``torque_Nm (N, 3)``, ``energy (N,)``, ``clamped (N,)``, ``ok (N,)``, ``code (N,)`` (the
    patent's failure code, :data:`PATENT_REASONS`; 0 for success and for the reference method),
    ``requested_Nm (N, 3)``, ``unclamped (N, n_s)`` the currents before the U_max step."""

    currents: np.ndarray
    torque_Nm: np.ndarray
    energy: np.ndarray
    clamped: np.ndarray
    ok: np.ndarray
    code: np.ndarray
    requested_Nm: np.ndarray
    unclamped: np.ndarray
    method: str

    def __len__(self) -> int:
        return len(self.energy)

    def item(self, k: int) -> Allocation:
        """The k-th request as an :class:`Allocation`."""
        ok, clamped = bool(self.ok[k]), bool(self.clamped[k])
        if not ok:
            reason = (
                PATENT_REASONS[self.code[k]]
                if self.method == "patent"
                else "no start reached the torque within |U| <= U_max"
            )
        elif clamped:
            reason = "clamped: |U_j| > U_max for poles " + ", ".join(
                str(j) for j in np.flatnonzero(self.unclamped[k] != self.currents[k])
            )
        else:
            reason = ""
        return Allocation(
            self.currents[k],
            self.torque_Nm[k],
            float(self.energy[k]),
            clamped,
            self.method,
            ok,
            reason,
            self.requested_Nm[k],
        )


# --------------------------------------------------------------------------- the patent's FIG. 10


def _polymul(p, q):
    """Product of batched polynomials, coefficients lowest first: ``(N, a)`` x ``(N, b)``."""
    out = np.zeros(p.shape[:-1] + (p.shape[-1] + q.shape[-1] - 1,))
    for i in range(p.shape[-1]):
        out[..., i : i + q.shape[-1]] += p[..., i : i + 1] * q
    return out


def _patent_unit(A, t):
    """FIG. 10 blocks 284-294 in numpy, vectorised over requests, on normalised inputs:
    ``A (N, 3, n, n)`` scaled so its largest |eigenvalue| is 1, ``t (N, 3)`` of unit norm.
    Returns ``(U (N, n), code (N,))``.  The readable transcription of the compiled
    :func:`gridvision.motor.kernels.patent_solve` that :func:`allocate` runs (LAPACK eigen-
    solvers, companion-matrix roots); the tests hold the two to the same codes and energies."""
    N, _, n, _ = A.shape
    u, B, K, code = _principal_forms(A, t)
    use, Gam = _decoupling_congruences(B, code)
    code[(use < 0) & (code == 0)] = 3
    # per request: D1 = diag(G^T Bp G), D2 = diag(G^T Bq G), Q = G^T Br G
    sel = np.flatnonzero(code == 0)
    U = np.zeros((N, n))
    if sel.size == 0:
        return U, code
    pq = np.array(_DECOUPLE_PAIRS)[use[sel]]  # (M, 3)
    Bs = B[sel]
    ar = np.arange(sel.size)
    G, D1, D2, Q, degenerate = _decoupled_blocks(Gam[sel], Bs, pq)
    ts = t[sel]
    Tp, Tq, Tr = ts[ar, pq[:, 0]], ts[ar, pq[:, 1]], ts[ar, pq[:, 2]]
    ijm, b = _signed_squares(D1, D2, Tp, Tq)
    z, ok_root, has_root = _quartic_candidates(Q, ijm, b, Tr)
    xbest, found = _least_energy_solution(G, Bs, K[sel], ts, ijm, b, z, ok_root)
    U[sel] = np.einsum("mka,mk->ma", u[sel], xbest)
    code[sel[~has_root]] = 4
    code[sel[has_root & ~found]] = 5
    code[sel[degenerate]] = 3
    U[code != 0] = 0.0
    return U, code


# eq. 30-31: the pairs (p, q, r) a congruence decouples, the patent's pair (1, 2) first
_DECOUPLE_PAIRS = ((0, 1, 2), (0, 2, 1), (1, 2, 0))


def _principal_forms(A, t):
    """Blocks 286 and eq. 28-29: unit principal control vectors u, the forms B and Gram K, and codes 1-2."""
    N, _, n, _ = A.shape
    code = np.zeros(N, np.int64)
    # block 286 / Appendix: principal control vectors (unit eigenvectors)
    lam, vec = np.linalg.eigh(A)
    idx = np.where(t >= 0, n - 1, 0)
    lam_star = np.take_along_axis(lam, idx[..., None], axis=-1)[..., 0]  # (N, 3)
    u = np.take_along_axis(vec, idx[..., None, None], axis=-1)[..., 0]  # (N, 3, n)
    tol = 1e-12
    code[np.any(((t > tol) & (lam_star <= tol)) | ((t < -tol) & (lam_star >= -tol)), axis=1)] = 1
    # eq. 28-29: B_I[k, l] = u_k^T A_I u_l; K the Gram matrix of u1..u3 (energy 1/2 x^T K x)
    Au = np.einsum("nIab,nlb->nIal", A, u)  # (N, 3, n, 3)
    B = np.einsum("nka,nIal->nIkl", u, Au)
    B = 0.5 * (B + np.swapaxes(B, -1, -2))
    K = np.einsum("nka,nla->nkl", u, u)
    code[(code == 0) & (np.linalg.det(K) < 1e-10)] = 2
    return u, B, K, code


def _decoupling_congruences(B, code):
    """Eq. 30-31: per request the first pair of :data:`_DECOUPLE_PAIRS` that a real congruence decouples (-1: none)."""
    # decouple a pair (p, q) by the congruence that diagonalises both; the patent's pair (1, 2)
    # first, then (1, 3), (2, 3)
    N = len(B)
    use = np.full(N, -1)
    Gam = np.zeros((N, 3, 3))
    for k, (p, q, _) in enumerate(_DECOUPLE_PAIRS):
        todo = (use < 0) & (code == 0)
        if not todo.any():
            break
        Bp, Bq = B[todo, p], B[todo, q]
        det = np.linalg.det(Bp)
        swap = np.abs(det) < 1e-9 * np.abs(np.linalg.det(Bq)).clip(1e-300)
        Bp_, Bq_ = np.where(swap[:, None, None], Bq, Bp), np.where(swap[:, None, None], Bp, Bq)
        with np.errstate(all="ignore"):
            M = np.linalg.solve(Bp_ + 1e-300 * np.eye(3), Bq_)
            w, V = np.linalg.eig(M)
        real = np.all(np.abs(w.imag) <= 1e-9 * (1 + np.abs(w.real)), axis=1) & np.all(np.isfinite(w), axis=1)
        V = V.real
        V = V / np.linalg.norm(V, axis=1, keepdims=True)
        real &= np.abs(np.linalg.det(V)) > 1e-8
        ids = np.flatnonzero(todo)[real]
        use[ids] = k
        Gam[ids] = V[real]
    return use, Gam


def _decoupled_blocks(G, Bs, pq):
    """The congruence's diagonals D1, D2 and coupled form Q, columns scaled to O(1); with the degenerate ones."""
    ar = np.arange(len(G))
    Bp, Bq, Br = Bs[ar, pq[:, 0]], Bs[ar, pq[:, 1]], Bs[ar, pq[:, 2]]
    D1 = np.einsum("mki,mkl,mli->mi", G, Bp, G)
    D2 = np.einsum("mki,mkl,mli->mi", G, Bq, G)
    Q = np.einsum("mki,mkl,mlj->mij", G, Br, G)
    # columns of Gamma scaled so that max(|D1_k|, |D2_k|) = 1 (the squares are then O(1))
    colscale = np.maximum(np.abs(D1), np.abs(D2))
    degenerate = np.any(colscale < 1e-12, axis=1)
    colscale = np.where(colscale < 1e-12, 1.0, colscale)
    G = G / np.sqrt(colscale)[:, None, :]
    D1, D2 = D1 / colscale, D2 / colscale
    Q = Q / np.sqrt(colscale)[:, :, None] / np.sqrt(colscale)[:, None, :]
    return G, D1, D2, Q, degenerate


def _signed_squares(D1, D2, Tp, Tq):
    """Eq. 33-34: the pivot m and the others (i, j), and b1..b4 with y_i^2 = b1 + b2 z, y_j^2 = b3 + b4 z."""
    # eq. 32a-b solved for two signed squares in terms of the third, z (eq. 33-34); the pivot
    # (the patent's gamma) is the index that leaves the best-conditioned 2x2 system
    ar = np.arange(len(D1))
    dets = np.stack(
        [
            D1[:, 1] * D2[:, 2] - D1[:, 2] * D2[:, 1],
            D1[:, 0] * D2[:, 2] - D1[:, 2] * D2[:, 0],
            D1[:, 0] * D2[:, 1] - D1[:, 1] * D2[:, 0],
        ],
        axis=1,
    )
    m = np.argmax(np.abs(dets), axis=1)
    others = np.array([[1, 2], [0, 2], [0, 1]])[m]
    i, j = others[:, 0], others[:, 1]
    det = dets[ar, m]
    d1i, d1j, d1m = D1[ar, i], D1[ar, j], D1[ar, m]
    d2i, d2j, d2m = D2[ar, i], D2[ar, j], D2[ar, m]
    with np.errstate(all="ignore"):
        b1 = 2 * (d2j * Tp - d1j * Tq) / det
        b2 = (d1j * d2m - d2j * d1m) / det
        b3 = 2 * (d1i * Tq - d2i * Tp) / det
        b4 = (d2i * d1m - d1i * d2m) / det
    return (i, j, m), (b1, b2, b3, b4)


def _quartic_candidates(Q, ijm, b, Tr):
    """Eq. 35-36: the quartic's roots z (M, 4) clipped to the feasible range, which are candidates, and any."""
    i, j, m = ijm
    b1, b2, b3, b4 = b
    ar = np.arange(len(Q))
    # eq. 36: z >= 0, b1 + b2 z >= 0, b3 + b4 z >= 0
    lo, hi = np.zeros(len(Q)), np.full(len(Q), np.inf)
    for c0, c1 in ((b1, b2), (b3, b4)):
        with np.errstate(all="ignore"):
            r = -c0 / c1
        lo = np.where(c1 > 0, np.maximum(lo, r), lo)
        hi = np.where(c1 < 0, np.minimum(hi, r), hi)
        lo = np.where((c1 == 0) & (c0 < 0), np.inf, lo)
    # eq. 35: the quartic in z from eq. 32c with alpha = y_i, beta = y_j, gamma = y_m
    qii, qjj, qmm = Q[ar, i, i], Q[ar, j, j], Q[ar, m, m]
    qij, qim, qjm = Q[ar, i, j], Q[ar, i, m], Q[ar, j, m]
    p_ = np.stack([b1, b2], 1)
    r_ = np.stack([b3, b4], 1)
    L = np.stack([2 * Tr - qii * b1 - qjj * b3, -qii * b2 - qjj * b4 - qmm], 1)
    E = np.stack([4 * qij * L[:, 0], 8 * qim * qjm + 4 * qij * L[:, 1]], 1)
    pr = _polymul(p_, r_)
    F = _polymul(L, L)
    F = F + 4 * qij[:, None] ** 2 * pr
    F[:, 1:] -= 4 * (qim[:, None] ** 2 * p_ + qjm[:, None] ** 2 * r_)
    quart = _polymul(F, F) - _polymul(pr, _polymul(E, E))  # (M, 5), lowest first
    roots = _quartic_roots(quart)  # (M, 4) complex
    # the double squaring leaves the roots in near-coincident clusters, known to ~1e-4 only:
    # every root near the real axis and near the range starts Newton below, which decides
    scale_z = 1.0 + np.abs(roots)
    ok_root = np.isfinite(roots.real) & (np.abs(roots.imag) <= 1e-2 * scale_z)
    z = roots.real
    span = np.where(np.isfinite(hi), hi - lo, 0.0)
    slack = 1e-2 * (np.abs(span) + np.abs(lo) + 1.0)[:, None]
    ok_root &= (z >= lo[:, None] - slack) & (z <= hi[:, None] + slack)
    z = np.clip(np.nan_to_num(z), lo[:, None], np.where(np.isfinite(hi), hi, np.inf)[:, None])
    has_root = ok_root.any(axis=1)
    return z, ok_root, has_root


def _least_energy_solution(G, Bs, K, ts, ijm, b, z, ok_root):
    """Block 292 and Newton: x (M, 3) of least energy over the 16 candidates, and whether one converged."""
    i, j, m = ijm
    b1, b2, b3, b4 = b
    M = len(G)
    ar = np.arange(M)
    # block 292: work back gamma -> alpha, beta (four sign choices; -y is the same solution)
    ai = np.sqrt(np.maximum(b1[:, None] + b2[:, None] * z, 0.0))  # (M, 4)
    aj = np.sqrt(np.maximum(b3[:, None] + b4[:, None] * z, 0.0))
    am = np.sqrt(np.maximum(z, 0.0))
    sgn = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], float)
    Y = np.zeros((M, 4, 4, 3))
    Y[ar, :, :, i] = ai[:, :, None] * sgn[None, None, :, 0]
    Y[ar, :, :, j] = aj[:, :, None] * sgn[None, None, :, 1]
    Y[ar, :, :, m] = am[:, :, None]
    good = np.broadcast_to(ok_root[:, :, None], (M, 4, 4)).copy()
    X = np.einsum("mab,mrsb->mrsa", G, Y)  # x = Gamma y
    # Newton on the unsquared torque equations 1/2 x^T B_I x = t_I (29a-c) from each candidate
    for _ in range(_NEWTON_STEPS):
        BX = np.einsum("mIab,mrsb->mrsIa", Bs, X)
        f = 0.5 * np.einsum("mrsa,mrsIa->mrsI", X, BX) - ts[:, None, None, :]
        X = X - _solve3(BX, f)
    BX = np.einsum("mIab,mrsb->mrsIa", Bs, X)
    f = 0.5 * np.einsum("mrsa,mrsIa->mrsI", X, BX) - ts[:, None, None, :]
    good &= np.linalg.norm(f, axis=-1) <= 1e-10
    energy = np.einsum("mrsa,mab,mrsb->mrs", X, K, X)
    energy = np.where(good, energy, np.inf).reshape(M, 16)
    best = np.argmin(energy, axis=1)
    found = np.isfinite(energy[ar, best])
    xbest = X.reshape(M, 16, 3)[ar, best]
    return xbest, found


_NEWTON_STEPS = 6


def _solve3(J, f):
    """Batched ``J^-1 f`` for 3x3 ``J``; 0 where J is singular or the step is not finite."""
    det = np.linalg.det(J)
    bad = ~(np.abs(det) > 1e-14 * np.max(np.abs(J), axis=(-1, -2)).clip(1e-300) ** 3)
    Js = np.where(bad[..., None, None], np.eye(3), J)
    dx = np.linalg.solve(Js, f[..., None])[..., 0]
    return np.where(bad[..., None] | ~np.isfinite(dx), 0.0, dx)


def _quartic_roots(c):
    """Roots of batched quartics ``c (M, 5)`` (lowest coefficient first), ``(M, 4)`` complex;
    a vanishing leading coefficient gives fewer roots, the rest NaN."""
    M = c.shape[0]
    out = np.full((M, 4), np.nan + 0j)
    if M == 0:
        return out
    # z = zs z' balances the coefficients (|c0| = |c4|) before the degree test
    with np.errstate(divide="ignore", invalid="ignore"):
        zs = np.where((c[:, 4] != 0) & (c[:, 0] != 0), (np.abs(c[:, 0]) / np.abs(c[:, 4])) ** 0.25, 1.0)
    c = c * zs[:, None] ** np.arange(5)
    s = np.max(np.abs(c), axis=1, keepdims=True)
    s = np.where(s > 0, s, 1.0)
    c = c / s
    full = np.abs(c[:, 4]) > 1e-14
    if full.any():
        cf = c[full] / c[full, 4:5]
        comp = np.zeros((cf.shape[0], 4, 4))
        comp[:, 0, :] = -cf[:, 3::-1]
        comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
        out[full] = np.linalg.eigvals(comp)
    for k in np.flatnonzero(~full):
        r = (
            np.roots(np.trim_zeros(np.where(np.abs(c[k]) > 1e-14, c[k], 0.0)[::-1], "f"))
            if np.any(c[k])
            else np.array([])
        )
        out[k, : len(r)] = r
    return out * zs[:, None]


def _clamp(U, U_max, clamp):
    if clamp == "clip":
        return np.clip(U, -U_max, U_max)
    peak = np.max(np.abs(U), axis=-1, keepdims=True)
    return U * np.minimum(1.0, U_max / np.where(peak > 0, peak, np.inf))


def _normalise(A, T):
    """(A / s_A, T / |T|, current scale sqrt(|T| / s_A)) per request: T_I = 1/2 U^T A_I U is
    homogeneous, so the unit problem's U times the scale solves the real one."""
    sA = np.max(np.abs(np.linalg.eigvalsh(A)), axis=(-1, -2))
    sA = np.where(sA > 0, sA, 1.0)
    nT = np.linalg.norm(T, axis=-1)
    t = T / np.where(nT > 0, nT, 1.0)[..., None]
    return A / sA[..., None, None, None], t, np.sqrt(nT / sA)


def allocate_many(
    motor: MotorSpec,
    R_stator_from_rotor,
    torque_Nm_req,
    method: str = "patent",
    clamp: str = "clip",
    starts: int = 8,
    rng: np.random.Generator | None = None,
) -> AllocationBatch:
    """Currents for ``N`` requests at once: ``R (N, 3, 3)``, ``torque_Nm_req (N, 3)`` (stator
    frame).  ``method="patent"`` is vectorised over the batch (the solves-per-second figure of
    the README); ``"reference"`` loops :func:`allocate`'s SLSQP.  See :func:`allocate`."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r} (methods: {', '.join(METHODS)})")
    if clamp not in CLAMPS:
        raise ValueError(f"unknown clamp {clamp!r} (clamps: {', '.join(CLAMPS)})")
    R = np.asarray(R_stator_from_rotor, float).reshape(-1, 3, 3)
    T = np.asarray(torque_Nm_req, float).reshape(-1, 3)
    if len(R) != len(T):
        raise ValueError(f"{len(R)} orientations but {len(T)} torques")
    if not np.all(np.isfinite(T)):
        raise ValueError("torque: not finite")
    U_max = motor.current_limit_At
    S, Rp, model, prm, tx, ty, tm, cos_cut, P_far = motor._kernel_args
    R = np.ascontiguousarray(R)
    T = np.ascontiguousarray(T)
    if method == "patent":
        Uraw = np.zeros((len(R), motor.n_stator))
        code = np.zeros(len(R), np.int64)
        mk.patent_batch(S, Rp, R, T, model, prm, tx, ty, tm, cos_cut, P_far, Uraw, code)
        ok = code == 0
    else:
        A = torque_matrices(motor, R)
        rng = rng or np.random.default_rng(0)
        Uraw = np.zeros((len(R), motor.n_stator))
        ok = np.zeros(len(R), bool)
        for k in range(len(R)):
            U = _reference_one(A[k], T[k], U_max, starts, rng)
            if U is not None:
                Uraw[k], ok[k] = U, True
        code = np.zeros(len(R), np.int64)
    U = _clamp(Uraw, U_max, clamp)
    clamped = ok & np.any(U != Uraw, axis=1)
    made = np.zeros((len(R), 3))
    mk.torque_batch(S, Rp, R, np.ascontiguousarray(U), model, prm, tx, ty, tm, cos_cut, P_far, made)
    return AllocationBatch(U, made, 0.5 * np.einsum("na,na->n", U, U), clamped, ok, code, T, Uraw, method)


def allocate(
    motor: MotorSpec,
    R_stator_from_rotor,
    torque_Nm_req,
    method: str = "patent",
    clamp: str = "clip",
    starts: int = 8,
    rng: np.random.Generator | None = None,
) -> Allocation:
    """Stator mmfs U (A-turns) that make the torque ``torque_Nm_req`` (3,) (on the rotor, stator
    frame) at orientation ``R_stator_from_rotor`` with least energy 1/2 U^T U.

    ``method="patent"``: FIG. 10 as re-derived in ``docs/motor.md``: the Appendix's principal
    control vectors u_I (unit eigenvectors of A_I for lambda_max, or lambda_min where T_I < 0),
    U = alpha' u1 + beta' u2 + gamma' u3 (eq. 28), the three torque equations (29a-c) in
    (alpha', beta', gamma') decoupled pairwise by the congruence of eq. 30-31, two squares
    eliminated (eq. 32-34), the quartic (eq. 35) solved in the range of eq. 36, the roots worked
    back (block 292) and polished by Newton, and the least-energy one taken (eq. 36-37).  Then the
    U_max step (blocks 296-298): ``clamp="clip"`` limits each |U_j| to U_max as printed (the
    torque changes); ``"scale"`` scales all currents by one factor (the torque keeps its
    direction).  ``method="reference"``: SLSQP on min 1/2 U^T U s.t. the three constraints and
    |U_j| <= U_max, from ``starts`` starts (the patent's solution, the principal vectors with
    every sign, random), the least-energy converged one; it never clamps.

    A request the method cannot serve gives ``ok=False``, zero currents and the reason.
    """
    b = allocate_many(
        motor,
        np.asarray(R_stator_from_rotor, float)[None],
        np.asarray(torque_Nm_req, float)[None],
        method=method,
        clamp=clamp,
        starts=starts,
        rng=rng,
    )
    return b.item(0)


# --------------------------------------------------------------------------- the reference


def _reference_one(A, T, U_max, starts, rng):
    """Least-energy U with 1/2 U^T A_I U = T_I and |U| <= U_max by SLSQP (scaled: x = U / U_max,
    constraints in units of |T|).  The first start is the dual's candidate (:func:`_dual`): when
    SLSQP from it reaches the dual bound the answer is certified global and the other starts are
    skipped.  The result is polished onto the constraints by minimum-norm Newton steps on the
    components off the box.  None when no start converges."""
    from scipy.optimize import minimize

    n = A.shape[-1]
    nT = float(np.linalg.norm(T))
    if nT == 0:
        return np.zeros(n)
    An = A * (U_max**2 / nT)
    t = T / nT

    def fun(x):
        return 0.5 * np.einsum("a,Iab,b->I", x, An, x) - t

    def jac(x):
        return np.einsum("Iab,b->Ia", An, x)

    cons = {"type": "eq", "fun": fun, "jac": jac}
    bound, Ud = _dual(A, T)
    if not math.isfinite(bound):
        return None
    bound_x = bound / U_max**2

    def starts_iter():
        yield np.clip(Ud / U_max, -1, 1)
        Ap, tp, sc = _normalise(A[None], T[None])
        Up, code = _patent_unit(Ap, tp)
        if code[0] == 0:
            yield np.clip(Up[0] * sc[0] / U_max, -1, 1)
        u_hat, lam, _ = principal_control_vector(An, t)
        mag = np.sqrt(np.abs(2 * t / np.where(lam != 0, lam, np.inf)))
        for sg in ([1, 1, 1], [1, 1, -1], [1, -1, 1], [-1, 1, 1]):
            yield np.clip(np.einsum("I,I,Ia->a", sg, mag, u_hat), -1, 1)
        while True:
            x = rng.normal(size=n)
            x -= x.mean()
            v = (0.5 * np.einsum("a,Iab,b->I", x, An, x)) @ t
            yield np.clip(x * math.sqrt(1.0 / v) if v > 0 else x * 0.5 / np.abs(x).max(), -1, 1)

    best, best_e = None, math.inf
    for k, x0 in enumerate(starts_iter()):
        if k >= max(starts, 1):
            break
        res = minimize(
            lambda x: 0.5 * x @ x,
            x0,
            jac=lambda x: x,
            method="SLSQP",
            constraints=[cons],
            bounds=[(-1.0, 1.0)] * n,
            options={"ftol": 1e-14, "maxiter": 300},
        )
        x = np.clip(res.x, -1.0, 1.0)
        for _ in range(3):
            free = np.abs(x) < 1.0 - 1e-9
            Jf = jac(x) * free
            f = fun(x)
            try:
                x = np.clip(x - Jf.T @ np.linalg.solve(Jf @ Jf.T, f), -1.0, 1.0)
            except np.linalg.LinAlgError:
                break
        if np.max(np.abs(fun(x))) <= 1e-9:
            e = 0.5 * x @ x
            if e < best_e:
                best, best_e = x, e
            if best_e <= bound_x * (1 + 1e-7):
                break
    return None if best is None else best * U_max
