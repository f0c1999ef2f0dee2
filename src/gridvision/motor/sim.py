"""Closed loop of the spherical motor with the grid encoder in it (US 5,319,577, FIG. 6, FIG. 8, FIG. 10).

The patent's motor control system (FIG. 6) closes the loop through the vision system: the motor
controller's DSP reads the rotor orientation from the vision DSP, computes the actuating torque
that follows the desired trajectory ("a computed torque method ... Spong et al.", section "C.
Motor Control Algorithm", FIG. 10 block 282) and turns it into stator currents (FIG. 10 blocks
284-302, :func:`gridvision.motor.allocate`).  This module simulates that loop:

* **plant** (:class:`RotorPlant`): the rotor as a rigid body on SO(3), ``R_stator_from_rotor``
  and the body (rotor-frame) angular velocity ``w``, with ``J w' = tau - w x J w - b w``
  (Euler's equations with viscous friction ``b``), integrated by a Lie-group Runge-Kutta method
  (:func:`rkmk4_step`, Munthe-Kaas RK4: the orientation is always ``R0 exp(Omega)``, so it stays
  on SO(3) to rounding);
* **reference** (:class:`SplineReference`, :class:`AxisMotion`): ``R_des(t)`` with its body
  angular velocity and acceleration -- any :class:`gridvision.motion.trajectory.Trajectory` (the
  paper's Table 2 motions) through a C2 rotation spline, or an analytic rotation about a fixed
  stator axis (a point-to-point slew with a quintic profile, a ramped spin);
* **controller** (:class:`ComputedTorque`): computed torque on SO(3) with the attitude error
  ``xi = log(R_des^T R)`` and the velocity error ``e_w = w - E^T w_des`` (``E = R_des^T R``):
  ``J w'_cmd = J (E^T a_des - e_w x E^T w_des - Kd e_w - Kp xi) + w x J w + b w``, so that the
  error obeys ``e_w' = -Kd e_w - Kp xi`` exactly (a critically damped second-order system for
  ``Kp = wn^2``, ``Kd = 2 zeta wn``);
* **actuator**: :func:`motor_actuator` (M1's :func:`gridvision.motor.allocate`: the currents
  and *the torque they actually make*, U_max clamp included, drive the plant; where the
  patent's method finds no currents, a warm-started Newton solve of the same least-energy
  problem, :func:`kkt_newton`) or :func:`ideal_actuator`; the torque is held in the stator
  frame over one control period (the DACs hold the currents; the torque's change as the rotor
  turns within one period is neglected).  The torque held over ``[t, t + dt)`` is computed for
  the period's midpoint (the reference there, the state predicted there), which takes out the
  zero-order hold's half-period lag;
* **feedback**: ``truth`` (the true state at every control tick), ``encoder`` (frames rendered
  by the exact renderer through the readout window at its frame rate, recovered by
  :class:`gridvision.encoder.tracking.Tracker`, fed to :class:`FrameEstimator`), or ``delayed`` (the
  true pose sampled and delayed as the encoder's: a perfect sensor at that frame rate).

**Timing (patent FIG. 8).**  Frame ``k`` integrates light around ``t_k = k / frame_rate``
(exposure centred on ``t_k``; the rig's ``[blur] exposure_s`` blurs it over the simulated
motion).  While frame ``k + 1`` integrates, frame ``k`` is read out and its pose computed
("computations by the DSP occur concurrently with the retrieval of images"), so the pose of
the rotor at ``t_k`` reaches the controller at ``t_k + L``, ``L = latency_frames / frame_rate``:
one frame period by default, 2.07 ms at the quarter window's 482 fps.  The controller samples
the latest pose at its own ticks (1 kHz by default), so the information it acts on is ``L`` to
``L`` + one control period old.  The readout window is fixed and centred on the optical axis
(the quarter frame, rows 41-122 and columns 48-143 of the TC211, by default): the grid element
holding the optical centre is always inside it, and its frame rate is the readout model's
(:mod:`gridvision.rig.readout`) unless a slower one is asked for.

**What the controller does with the encoder** (:class:`FrameEstimator`).  It uses ``ok``
poses only.  With ``prediction = "model"`` (default) an alpha-beta observer on SO(3) runs at the
frames' times: its prediction is the rotor model under the torques actually applied, so the
state is carried from ``t_k`` over the latency to now (a Smith-predictor-like compensation);
with the default gains (1, 1) its velocity is the finite difference of the last two ``ok``
poses, moved from their midpoint to ``t_k`` by the model's acceleration.  ``prediction =
"hold"`` uses the last pose and the finite-difference velocity as they are (no compensation).
A frame that is not ``ok`` is skipped: the controller keeps predicting from the last ``ok``
one; once the last ``ok`` pose is older than the latency plus ``max_missed_frames`` frame
periods it commands zero torque (the rotor coasts, braked by its friction) until an ``ok``
frame comes back.  At the start the encoder knows the initial pose and velocity (the tracker's
start, as after homing).
"""

from __future__ import annotations

import bisect
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import conventions as cv
from ..core.config import param
from .framelog import frame_log_entry
from .rotor import rkmk4_kernel

__all__ = [
    "RotorPlant",
    "rkmk4_step",
    "propagate",
    "dexpinv_so3",
    "SplineReference",
    "AxisMotion",
    "slew",
    "spin_up",
    "reference_table",
    "ComputedTorque",
    "Actuation",
    "ideal_actuator",
    "motor_actuator",
    "kkt_newton",
    "least_energy_newton",
    "project_to_torque",
    "FrameEstimator",
    "SimConfig",
    "SimResult",
    "simulate",
    "readout_window",
    "readout_window_spec",
    "encoder_frame_rate_hz",
    "MOTOR_TRAJECTORIES",
    "load_reference",
    "write_outputs",
    "FEEDBACKS",
    "COLUMNS",
]

FEEDBACKS = ("truth", "delayed", "encoder")


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` of two ``(3,)`` vectors (numpy's ``cross`` costs ~30 us a call in the loop)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


# --------------------------------------------------------------------------- the plant


@dataclass(frozen=True, eq=False)
class RotorPlant:
    """The rotor as a rigid body: inertia ``(3, 3)`` kg m^2 about the sphere centre in the rotor
    frame, viscous friction ``b`` (N m s/rad, a scalar or ``(3,)`` per rotor axis), torque
    ``J w' = tau - w x J w - b w`` (Euler's equations, body frame)."""

    inertia_kg_m2: np.ndarray
    friction_Nm_s: np.ndarray | float = 0.0

    def __post_init__(self):
        J = np.asarray(self.inertia_kg_m2, float)
        if J.shape == (3,):
            J = np.diag(J)
        if J.shape != (3, 3) or not np.all(np.isfinite(J)) or not np.allclose(J, J.T, atol=1e-15 + 1e-9 * abs(J).max()):
            raise ValueError(f"inertia must be 3 principal values or a symmetric 3x3 matrix (kg m^2), got {J!r}")
        if np.linalg.eigvalsh(J).min() <= 0:
            raise ValueError(f"inertia must be positive definite, got eigenvalues {np.linalg.eigvalsh(J)}")
        b = np.broadcast_to(np.asarray(self.friction_Nm_s, float), (3,)).copy()
        if not np.all(np.isfinite(b)) or b.min() < 0:
            raise ValueError(f"friction must be finite and >= 0 (N m s/rad), got {self.friction_Nm_s!r}")
        object.__setattr__(self, "inertia_kg_m2", J)
        object.__setattr__(self, "friction_Nm_s", b)
        object.__setattr__(self, "_Jinv", np.linalg.inv(J))

    @classmethod
    def from_motor(cls, motor) -> RotorPlant:
        """The plant of a :class:`gridvision.motor.MotorSpec` (its ``inertia_kg_m2`` and
        ``friction_Nm_s``)."""
        J = getattr(motor, "inertia_rotor_kg_m2", None)
        return cls(
            np.asarray(motor.inertia_kg_m2 if J is None else J, float),
            np.asarray(getattr(motor, "friction_Nm_s", 0.0), float),
        )

    def accel_body(self, R_stator_from_rotor: np.ndarray, w_rad_s: np.ndarray, tau_stator_Nm: np.ndarray) -> np.ndarray:
        """Body angular acceleration ``(3,)`` rad/s^2 (rotor frame) under a stator-frame torque."""
        J = self.inertia_kg_m2
        tau_b = R_stator_from_rotor.T @ tau_stator_Nm
        return self._Jinv @ (tau_b - _cross(w_rad_s, J @ w_rad_s) - self.friction_Nm_s * w_rad_s)

    def kinetic_energy_J(self, w_rad_s: np.ndarray) -> np.ndarray:
        """``1/2 w^T J w`` (J) for body angular velocities ``(..., 3)`` rad/s."""
        w = np.asarray(w_rad_s, float)
        return 0.5 * np.einsum("...i,ij,...j->...", w, self.inertia_kg_m2, w)

    def momentum_stator(self, R_stator_from_rotor: np.ndarray, w_rad_s: np.ndarray) -> np.ndarray:
        """Angular momentum ``R J w`` ``(..., 3)`` (N m s, stator frame): constant without torque and friction."""
        w = np.asarray(w_rad_s, float)
        return np.einsum(
            "...ij,...j->...i",
            np.asarray(R_stator_from_rotor, float),
            np.einsum("ij,...j->...i", self.inertia_kg_m2, w),
        )

    def feedback_torque(
        self, R_stator_from_rotor: np.ndarray, w_rad_s: np.ndarray, accel_body: np.ndarray
    ) -> np.ndarray:
        """The stator-frame torque (N m) that gives the body acceleration ``accel_body``:
        ``R (J a + w x J w + b w)`` (the inverse of :meth:`accel_body`)."""
        J = self.inertia_kg_m2
        return R_stator_from_rotor @ (J @ accel_body + _cross(w_rad_s, J @ w_rad_s) + self.friction_Nm_s * w_rad_s)


def dexpinv_so3(omega: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Right-trivialised inverse differential of exp on so(3) (Iserles et al., Acta Numerica
    2000, sec. 2.4): for ``R(t) = R0 exp(Omega(t))`` with body velocity ``w`` (rad/s, ``(3,)``),
    ``Omega' = w + 1/2 Omega x w + c Omega x (Omega x w)``, ``c = (1 - (th/2) cot(th/2)) / th^2``
    (``th = |Omega|``; the series 1/12 + th^2/720 near 0)."""
    th2 = float(omega @ omega)
    if th2 < 1e-8:
        c = 1.0 / 12.0 + th2 / 720.0
    else:
        th = math.sqrt(th2)
        c = (1.0 - 0.5 * th / math.tan(0.5 * th)) / th2
    ox = _cross(omega, v)
    return v + 0.5 * ox + c * _cross(omega, ox)


def rkmk4_step(
    plant: RotorPlant, R: np.ndarray, w: np.ndarray, tau_stator_Nm: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray]:
    """One Runge-Kutta-Munthe-Kaas step of order 4 (the classical RK4 tableau on the Lie algebra;
    H. Munthe-Kaas, BIT 38, 1998; Iserles et al., Acta Numerica 2000, sec. 8): ``R`` ``(3, 3)``
    R_stator_from_rotor and ``w`` ``(3,)`` body rad/s over ``h`` s under a torque held in the
    stator frame, for Euler's equations :meth:`RotorPlant.accel_body` and ``R' = R [w]x``.  The
    new orientation is ``R exp(Omega)``: on SO(3) to rounding whatever ``h``."""
    f = plant.accel_body
    k1w = f(R, w, tau_stator_Nm)
    k1o = w
    o2 = 0.5 * h * k1o
    w2 = w + 0.5 * h * k1w
    R2 = R @ cv.exp_so3(o2)
    k2o = dexpinv_so3(o2, w2)
    k2w = f(R2, w2, tau_stator_Nm)
    o3 = 0.5 * h * k2o
    w3 = w + 0.5 * h * k2w
    R3 = R @ cv.exp_so3(o3)
    k3o = dexpinv_so3(o3, w3)
    k3w = f(R3, w3, tau_stator_Nm)
    o4 = h * k3o
    w4 = w + h * k3w
    R4 = R @ cv.exp_so3(o4)
    k4o = dexpinv_so3(o4, w4)
    k4w = f(R4, w4, tau_stator_Nm)
    omega = (h / 6.0) * (k1o + 2.0 * k2o + 2.0 * k3o + k4o)
    return R @ cv.exp_so3(omega), w + (h / 6.0) * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)


def propagate(
    plant: RotorPlant, R: np.ndarray, w: np.ndarray, tau_stator_Nm: np.ndarray, duration_s: float, max_step_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(R, w)`` after ``duration_s`` s under a constant stator-frame torque, in equal
    :func:`rkmk4_step` steps of at most ``max_step_s`` (compiled: the same arithmetic as
    :func:`rkmk4_step`, which a test pins it to)."""
    if duration_s <= 0:
        return R, w
    n = max(1, int(math.ceil(duration_s / max_step_s - 1e-9)))
    return rkmk4_kernel(
        np.ascontiguousarray(R, dtype=np.float64),
        np.ascontiguousarray(w, dtype=np.float64),
        np.ascontiguousarray(tau_stator_Nm, dtype=np.float64),
        plant.inertia_kg_m2,
        plant._Jinv,
        plant.friction_Nm_s,
        duration_s / n,
        n,
    )


# --------------------------------------------------------------------------- references


class SplineReference:
    """A :class:`gridvision.motion.trajectory.Trajectory` as a C2 reference: scipy's cubic
    ``RotationSpline`` through its samples gives ``R_des`` and the body-frame angular velocity
    and acceleration; time 0 is the trajectory's first sample, and after its last one the
    reference holds still."""

    def __init__(self, traj, name: str = "trajectory"):
        from scipy.spatial.transform import Rotation, RotationSpline

        self.name = name
        self.t0_s = float(traj.t_s[0])
        self.duration_s = float(traj.t_s[-1] - traj.t_s[0])
        self._R_end = traj.R_stator_from_rotor[-1]
        self._R0 = traj.R_stator_from_rotor[0]
        self._spline = (
            RotationSpline(traj.t_s - self.t0_s, Rotation.from_matrix(traj.R_stator_from_rotor))
            if len(traj) > 1
            else None
        )

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(R_des (3, 3), w_des (3,) rad/s body frame, a_des (3,) rad/s^2 body frame)`` at ``t_s``."""
        if self._spline is None:
            return self._R0, np.zeros(3), np.zeros(3)
        if t_s >= self.duration_s:
            return self._R_end, np.zeros(3), np.zeros(3)
        t = max(float(t_s), 0.0)
        s = self._spline
        return s(t).as_matrix(), s(t, 1), s(t, 2)

    def at_many(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`at` for times ``(n,)`` at once: ``(R (n, 3, 3), w (n, 3), a (n, 3))``."""
        t = np.asarray(t_s, float)
        R = np.broadcast_to(self._R_end, (len(t), 3, 3)).copy()
        w = np.zeros((len(t), 3))
        a = np.zeros((len(t), 3))
        if self._spline is None:
            R[:] = self._R0
            return R, w, a
        inside = t < self.duration_s
        if inside.any():
            ti = np.maximum(t[inside], 0.0)
            R[inside] = self._spline(ti).as_matrix()
            w[inside] = self._spline(ti, 1)
            a[inside] = self._spline(ti, 2)
        return R, w, a


class AxisMotion:
    """A rotation about one fixed stator axis: ``R_des(t) = exp(theta(t) n) R0`` with a
    profile ``theta(t)`` (rad) and its first two derivatives; body velocity ``R^T n theta'``,
    body acceleration ``R^T n theta''`` (the axis is fixed, so no transport term)."""

    def __init__(self, R0: np.ndarray, axis_stator: np.ndarray, profile, duration_s: float, name: str = "axis"):
        n = np.asarray(axis_stator, float)
        if np.linalg.norm(n) < 1e-12:
            raise ValueError("AxisMotion: the axis must not be zero")
        self.R0 = cv.as_rotation_matrix(R0, "AxisMotion start")
        self.axis = n / np.linalg.norm(n)
        self.profile = profile
        self.duration_s = float(duration_s)
        self.name = name

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(R_des, w_des body rad/s, a_des body rad/s^2)`` at ``t_s`` (s, from 0)."""
        th, dth, ddth = self.profile(max(float(t_s), 0.0))
        R = cv.exp_so3(th * self.axis) @ self.R0
        return R, R.T @ (self.axis * dth), R.T @ (self.axis * ddth)


def slew(R_from: np.ndarray, R_to: np.ndarray, move_s: float = 0.8, hold_s: float = 0.2) -> AxisMotion:
    """Point-to-point slew along the geodesic from ``R_from`` to ``R_to`` in ``move_s`` with a
    quintic (minimum-jerk) profile ``s = 10 u^3 - 15 u^4 + 6 u^5``: rest to rest, zero
    acceleration at both ends; then held for ``hold_s``."""
    rv = cv.log_so3(np.asarray(R_to, float) @ np.asarray(R_from, float).T)
    ang = float(np.linalg.norm(rv))
    axis = rv / ang if ang > 0 else np.array([1.0, 0.0, 0.0])
    T = float(move_s)
    if not T > 0:
        raise ValueError(f"slew: move_s must be > 0, got {move_s}")

    def profile(t):
        u = min(max(t / T, 0.0), 1.0)
        s = u**3 * (10 - 15 * u + 6 * u * u)
        ds = 30 * u * u * (1 - u) ** 2 / T if u < 1 else 0.0
        dds = 60 * u * (1 - u) * (1 - 2 * u) / T**2 if u < 1 else 0.0
        return ang * s, ang * ds, ang * dds

    return AxisMotion(R_from, axis, profile, T + hold_s, name="slew")


def spin_up(R0: np.ndarray, rate_deg_s: float = 180.0, ramp_s: float = 0.5, duration_s: float = 1.5) -> AxisMotion:
    """Spin about the shaft of ``R0`` (its rotor u axis, a stator direction that stays fixed
    while spinning): the rate rises from rest with a cosine profile over ``ramp_s``
    (``theta'' = rate pi / (2 ramp) sin(pi t / ramp)``, as :func:`gridvision.motion.trajectory.constant_rate`
    ramps) to ``rate_deg_s``, then stays."""
    rate = np.deg2rad(rate_deg_s)
    Tr = float(ramp_s)

    def profile(t):
        if Tr > 0 and t < Tr:
            return (
                0.5 * rate * (t - Tr / np.pi * np.sin(np.pi * t / Tr)),
                0.5 * rate * (1 - np.cos(np.pi * t / Tr)),
                0.5 * rate * np.pi / Tr * np.sin(np.pi * t / Tr),
            )
        return 0.5 * rate * Tr + rate * (t - Tr), rate, 0.0

    R0 = cv.as_rotation_matrix(R0, "spin_up start")
    return AxisMotion(R0, R0[:, 0], profile, duration_s, name="spin-up")


def _tilted(tilt_toward_deg: float, tilt_deg: float, spin_deg: float) -> np.ndarray:
    """An orientation with the shaft tilted ``tilt_deg`` from +X toward the direction at
    ``tilt_toward_deg`` in the YZ-plane (from +Y toward +Z), spun ``spin_deg`` about it."""
    a = np.deg2rad(tilt_toward_deg)
    tilt_axis = _cross([1.0, 0.0, 0.0], [0.0, np.cos(a), np.sin(a)])
    R_tilt = cv.exp_so3(np.deg2rad(tilt_deg) * tilt_axis)
    return R_tilt @ cv.exp_so3(np.deg2rad(spin_deg) * np.array([1.0, 0.0, 0.0]))


def _table2_short():
    from ..motion.trajectory import table2

    return SplineReference(table2(("XYz",), frame_rate_hz=100.0, dwell_s=0.2, transition_s=0.6), "table2-short")


#: the closed loop's built-in motions (besides :func:`gridvision.motion.trajectory.load_trajectory`'s):
#: a Table 2 group short enough for a quick run, a point-to-point slew inside a 30 deg cone,
#: and a ramped spin about a tilted shaft
MOTOR_TRAJECTORIES = {
    "table2-short": _table2_short,
    "slew": lambda: slew(_tilted(90.0, 20.0, 0.0), _tilted(200.0, 25.0, 30.0)),
    "spin-up": lambda: spin_up(_tilted(45.0, 20.0, 0.0)),
}


def load_reference(spec: str):
    """A reference motion: a :data:`MOTOR_TRAJECTORIES` name, or anything
    :func:`gridvision.motion.trajectory.load_trajectory` reads (built-in name, TOML, CSV) as a
    :class:`SplineReference`."""
    if spec in MOTOR_TRAJECTORIES:
        return MOTOR_TRAJECTORIES[spec]()
    from ..motion.trajectory import load_trajectory

    return SplineReference(load_trajectory(spec), Path(spec).stem)


def reference_table(reference, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(R_des (n, 3, 3), w_des (n, 3), a_des (n, 3))`` of a reference at times ``(n,)`` s
    (body frame, rad/s and rad/s^2): its ``at_many`` when it has one, else ``at`` per time."""
    t_s = np.asarray(t_s, float)
    if hasattr(reference, "at_many"):
        return reference.at_many(t_s)
    vals = [reference.at(float(t)) for t in t_s]
    return (
        np.array([v[0] for v in vals]).reshape(-1, 3, 3),
        np.array([v[1] for v in vals]).reshape(-1, 3),
        np.array([v[2] for v in vals]).reshape(-1, 3),
    )


# --------------------------------------------------------------------------- controller and actuator


@dataclass(frozen=True)
class ComputedTorque:
    """Computed-torque control on SO(3) (Spong & Vidyasagar, Robot Dynamics and Control, 1989,
    which the patent cites for FIG. 10 block 282; the attitude error on SO(3) as in Bullo &
    Murray, Automatica 35, 1999).

    With ``E = R_des^T R``, ``xi = log(E)`` (rad, rotor frame) and ``e_w = w - E^T w_des``
    (rad/s, rotor frame), the commanded body acceleration is
    ``E^T a_des - e_w x (E^T w_des) - Kd e_w - Kp xi`` and the torque the rotor model needs for
    it (:meth:`RotorPlant.feedback_torque`), so that ``e_w' = -Kd e_w - Kp xi``:
    ``Kp = wn^2``, ``Kd = 2 zeta wn``.
    """

    plant: RotorPlant
    natural_frequency_rad_s: float = 30.0
    damping_ratio: float = 1.0

    @property
    def gains(self) -> tuple[float, float]:
        """``(Kp 1/s^2, Kd 1/s)``."""
        wn = self.natural_frequency_rad_s
        return wn * wn, 2.0 * self.damping_ratio * wn

    def torque_stator(
        self, R: np.ndarray, w: np.ndarray, R_des: np.ndarray, w_des: np.ndarray, a_des: np.ndarray
    ) -> np.ndarray:
        """The stator-frame torque (N m) for the (estimated) state ``R`` ``(3, 3)``, ``w`` body
        rad/s and the reference ``R_des``, ``w_des``, ``a_des`` (body frame of ``R_des``)."""
        kp, kd = self.gains
        E = R_des.T @ R
        xi = cv.log_so3(E)
        wd = E.T @ w_des
        ew = w - wd
        a = E.T @ a_des - _cross(ew, wd) - kd * ew - kp * xi
        return self.plant.feedback_torque(R, w, a)


@dataclass(frozen=True)
class Actuation:
    """What one control tick's actuator did: the stator-frame torque the currents make
    ``torque_Nm`` ``(3,)`` (N m), the currents ``(n_s,)`` (A-turns; empty for the ideal
    actuator), their cost ``energy`` = 1/2 U^T U (A-turns^2, the patent's J), whether the
    U_max clamp changed them, whether currents for the torque were found (``ok``) and whether
    the allocation method failed so that :func:`motor_actuator`'s fallback made them."""

    torque_Nm: np.ndarray
    currents: np.ndarray = field(default_factory=lambda: np.zeros(0))
    energy: float = float("nan")
    clamped: bool = False
    ok: bool = True
    fallback: bool = False


def ideal_actuator(R_stator_from_rotor: np.ndarray, torque_Nm: np.ndarray) -> Actuation:
    """An actuator that makes exactly the torque asked for (no currents, no limit)."""
    return Actuation(np.asarray(torque_Nm, float).copy())


def kkt_newton(
    A: np.ndarray,
    torque_Nm: np.ndarray,
    U0_At: np.ndarray,
    lam0: np.ndarray | None = None,
    iters: int = 24,
    rtol: float = 1e-9,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """A local least-energy solution of ``min 1/2 U^T U`` s.t. ``1/2 U^T A_I U = T_I`` (the
    patent's problem, FIG. 10, without the U_max box) by Newton's method on its KKT conditions
    ``U = sum_I lam_I A_I U``, ``1/2 U^T A_I U = T_I``, from ``U0_At`` (A-turns; e.g. the last
    control tick's currents, so that it follows the solution as the rotor turns).

    ``A`` ``(3, n, n)`` H/rad (:func:`gridvision.motor.torque_matrices`), ``torque_Nm`` ``(3,)``.
    The start is scaled to the request's size first (the torque is quadratic in U) and each
    Newton step is halved until the residual falls.  Returns ``(U (n,) A-turns, lam (3,) rad/H,
    converged)``; converged when the torque is within ``rtol`` of the request and the
    stationarity residual within ``rtol`` of |U|.
    """
    A = np.asarray(A, float)
    tau = np.asarray(torque_Nm, float)
    n = A.shape[-1]
    if not np.any(tau):
        return np.zeros(n), np.zeros(3), True
    s = float(np.abs(A).max()) or 1.0
    An, tn = A / s, tau / s  # lam in units of 1/s: O(1 / U^2) numbers
    U = np.asarray(U0_At, float).copy()
    # scale the start to the requested torque's size (the torque is quadratic in U)
    T0 = 0.5 * (An @ U) @ U
    if T0 @ tn > 0:
        U *= math.sqrt(float(T0 @ tn) / float(T0 @ T0))
    lam = np.linalg.lstsq((An @ U).T, U, rcond=None)[0] if lam0 is None else np.asarray(lam0, float) * s
    eye = np.eye(n)
    A2 = An.reshape(3, n * n)
    tol_t2 = (rtol * rtol) * float(tn @ tn)
    Jac = np.zeros((n + 3, n + 3))
    rhs = np.empty(n + 3)

    def residual(U, lam):
        AU = An @ U
        r_t = 0.5 * AU @ U - tn
        r_s = U - AU.T @ lam
        return AU, r_t, r_s, float(r_t @ r_t) + float(r_s @ r_s)

    def converged(U, r_t, r_s):
        return float(r_t @ r_t) <= tol_t2 and float(r_s @ r_s) <= (rtol * rtol) * max(float(U @ U), 1e-300)

    AU, r_t, r_s, f2 = residual(U, lam)
    f2_start = f2
    for it in range(iters):
        if converged(U, r_t, r_s):
            return U, lam / s, True
        if it == iters // 2 and f2 > 1e-6 * f2_start:
            break  # not converging from this start: give it up early
        Jac[:n, :n] = eye - (lam @ A2).reshape(n, n)
        Jac[:n, n:] = -AU.T
        Jac[n:, :n] = AU
        rhs[:n], rhs[n:] = -r_s, -r_t
        try:
            d = np.linalg.solve(Jac, rhs)
        except np.linalg.LinAlgError:
            return U, lam / s, False
        # backtrack on the residual's norm, so that a far start does not throw it off
        step = 1.0
        for _ in range(12):
            Un, ln = U + step * d[:n], lam + step * d[n:]
            AUn, rtn, rsn, f2n = residual(Un, ln)
            if f2n < f2 or step < 1e-3:
                break
            step *= 0.5
        U, lam, AU, r_t, r_s, f2 = Un, ln, AUn, rtn, rsn, f2n
    return U, lam / s, bool(converged(U, r_t, r_s))


def least_energy_newton(A: np.ndarray, torque_Nm: np.ndarray, U_prev_At: np.ndarray | None = None) -> np.ndarray | None:
    """The least-energy of the local solutions :func:`kkt_newton` reaches from a few starts: the
    last tick's currents ``U_prev_At`` (when given) and the four sign combinations of the
    Appendix's principal control vectors (:func:`gridvision.motor.principal_control_vector`,
    scaled to their own constraint), as the reference solver starts.  ``(n,)`` A-turns, or None
    when no start converges."""
    from .model import principal_control_vector

    A = np.asarray(A, float)
    tau = np.asarray(torque_Nm, float)
    u_hat, lam, _ = principal_control_vector(A, tau)
    with np.errstate(divide="ignore", invalid="ignore"):
        mag = np.sqrt(np.abs(2 * tau / np.where(lam != 0, lam, np.inf)))
    starts = [] if U_prev_At is None or not np.any(U_prev_At) else [np.asarray(U_prev_At, float)]
    for sg in ([1, 1, 1], [1, 1, -1], [1, -1, 1], [-1, 1, 1]):
        starts.append(np.einsum("I,I,Ia->a", np.array(sg, float), mag, u_hat))
    best, best_e = None, math.inf
    for U0 in starts:
        if not np.all(np.isfinite(U0)) or not np.any(U0):
            continue
        U, _, conv = kkt_newton(A, tau, U0)
        if conv and np.all(np.isfinite(U)) and 0.5 * U @ U < best_e:
            best, best_e = U, 0.5 * U @ U
    return best


def project_to_torque(
    A: np.ndarray, torque_Nm: np.ndarray, U0_At: np.ndarray, iters: int = 30, rtol: float = 1e-9
) -> np.ndarray | None:
    """Currents near ``U0_At`` (A-turns) that make ``torque_Nm`` exactly: Gauss-Newton steps of
    least norm onto ``1/2 U^T A_I U = T_I`` (no energy minimisation: a feasible point next to the
    last one).  ``(n,)`` A-turns, or None when it does not converge to ``rtol``."""
    A = np.asarray(A, float)
    tau = np.asarray(torque_Nm, float)
    U = np.asarray(U0_At, float).copy()
    T0 = 0.5 * (A @ U) @ U
    if T0 @ tau > 0:
        U *= math.sqrt(float(T0 @ tau) / float(T0 @ T0))
    for _ in range(iters):
        G = A @ U  # (3, n): the torque's Jacobian
        r = tau - 0.5 * G @ U
        if np.linalg.norm(r) <= rtol * np.linalg.norm(tau):
            return U
        try:
            U = U + G.T @ np.linalg.solve(G @ G.T, r)
        except np.linalg.LinAlgError:
            return None
    return U if np.linalg.norm(tau - 0.5 * (A @ U) @ U) <= rtol * np.linalg.norm(tau) else None


def motor_actuator(motor, method: str = "patent"):
    """``actuate(R, torque) -> Actuation`` through :func:`gridvision.motor.allocate` (the
    patent's minimum-energy allocation with the U_max clamp, or the reference solver): the
    torque the currents make (:func:`gridvision.motor.torque_Nm`) is the torque the plant gets.
    ``method="ideal"`` is :func:`ideal_actuator` (no currents).  ``method="newton"`` solves
    the least-energy conditions by :func:`kkt_newton` from the last
    tick's currents (the patent's method only to start, or where Newton does not converge), so
    the currents follow one local solution smoothly instead of hopping between the patent's
    solution and the fallback's.

    When the allocation finds no currents (``ok`` false: e.g. no root of the patent's quartic
    in its range of eq. 36, which happens on a sizeable share of the torques a trajectory asks
    for), the controller falls back on :func:`least_energy_newton` (Newton on the same
    least-energy problem from the last tick's currents and the principal control vectors), or,
    when no start converges, on :func:`project_to_torque` (currents next to the last ones that
    make the torque), or else on the reference solver (slow; in practice once, where the motion
    starts), and clips the result to U_max as FIG. 10 does; the tick is counted as a fallback.
    When all fail, the last currents are held (the DACs keep their value) and make whatever torque
    they make now (zero before the first success); the tick is an allocation failure.  The torque
    is quadratic in the currents, so U and -U make the same torque with the same energy: of the
    two, the one nearer the last tick's currents is applied, so that the coils do not reverse
    from one tick to the next."""
    if method == "ideal":
        return ideal_actuator
    from . import model as motor_mod

    held = {"U": None}
    U_max = float(motor.current_limit_At)

    def nearer(U):
        # U and -U make the same torque with the same energy: take the sign nearer the last currents
        return -U if held["U"] is not None and float(U @ held["U"]) < 0 else U

    def actuate(R_stator_from_rotor, torque_Nm):
        tau = np.asarray(torque_Nm, float)
        if method == "newton" and held["U"] is not None and np.any(held["U"]):
            A = motor_mod.torque_matrices(motor, R_stator_from_rotor)
            U, _, conv = kkt_newton(A, tau, held["U"])
            if conv and np.all(np.isfinite(U)):
                U = nearer(U)
                Uc = np.clip(U, -U_max, U_max)
                held["U"] = Uc
                return Actuation(
                    np.asarray(motor_mod.torque_Nm(motor, R_stator_from_rotor, Uc), float),
                    Uc,
                    0.5 * float(Uc @ Uc),
                    bool(np.any(Uc != U)),
                    True,
                )
        a = motor_mod.allocate(motor, R_stator_from_rotor, tau, method="patent" if method == "newton" else method)
        if a.ok:
            held["U"] = nearer(np.asarray(a.currents, float))
            return Actuation(np.asarray(a.torque_Nm, float), held["U"], float(a.energy), bool(a.clamped), True)
        A = motor_mod.torque_matrices(motor, R_stator_from_rotor)
        U = least_energy_newton(A, tau, held["U"])
        if U is None and held["U"] is not None and np.any(held["U"]):
            U = project_to_torque(A, tau, held["U"])
        if U is None:
            b = motor_mod.allocate(motor, R_stator_from_rotor, tau, method="reference")
            U = np.asarray(b.currents, float) if b.ok else None
        if U is None:
            U = held["U"] if held["U"] is not None else np.zeros(motor.n_stator)
            return Actuation(
                np.asarray(motor_mod.torque_Nm(motor, R_stator_from_rotor, U), float),
                U,
                0.5 * float(U @ U),
                False,
                False,
                True,
            )
        U = nearer(U)
        Uc = np.clip(U, -U_max, U_max)
        held["U"] = Uc
        return Actuation(
            np.asarray(motor_mod.torque_Nm(motor, R_stator_from_rotor, Uc), float),
            Uc,
            0.5 * float(Uc @ Uc),
            bool(np.any(Uc != U)),
            True,
            True,
        )

    return actuate


# --------------------------------------------------------------------------- feedback


class FrameEstimator:
    """The controller's view of the rotor from delayed frame poses (see the module docstring).

    ``measure(t_k, R_k)`` takes an ``ok`` pose of the rotor at ``t_k`` (s) when it arrives;
    ``applied(t, tau)`` records the stator-frame torque the actuator makes from ``t`` on;
    ``state(t)`` returns ``(R, w body rad/s, age s)``: the estimate now and how old the pose it
    rests on is.

    ``prediction = "model"``: an alpha-beta observer on SO(3) run at the frames' times, its
    prediction the rotor model under the torques actually applied.  At a new pose ``R_k`` the
    state predicted for ``t_k`` from the last corrected one (at ``t_j``) is corrected by the
    innovation ``nu = log(R_k R_pred^T)`` (stator frame): ``R = exp(alpha nu) R_pred``,
    ``w = w_pred + beta nu / (t_k - t_j)``; then it is propagated from ``t_k`` to now.  With
    ``alpha = beta = 1`` this is the finite difference of the last two poses, moved from their
    midpoint to ``t_k`` by the model's acceleration.  ``prediction = "hold"``: the last pose
    and the finite difference of the last two, used as they are (no latency compensation).
    """

    def __init__(
        self,
        plant: RotorPlant,
        R0: np.ndarray,
        w0_body: np.ndarray,
        t0_s: float = 0.0,
        prediction: str = "model",
        max_step_s: float = 1e-3,
        pose_gain: float = 1.0,
        velocity_gain: float = 1.0,
    ):
        if prediction not in ("model", "hold"):
            raise ValueError(f"prediction must be 'model' or 'hold', got {prediction!r}")
        if not (0 < pose_gain <= 1 and 0 <= velocity_gain < 4 - 2 * pose_gain):
            raise ValueError(
                f"observer gains alpha {pose_gain:g}, beta {velocity_gain:g}: need 0 < alpha <= 1 "
                f"and 0 <= beta < 4 - 2 alpha (a stable alpha-beta filter)"
            )
        self.plant = plant
        self.prediction = prediction
        self.max_step_s = max_step_s
        self.pose_gain = float(pose_gain)
        self.velocity_gain = float(velocity_gain)
        self._last = (float(t0_s), np.asarray(R0, float))  # last ok pose (the start counts)
        self._anchor = (float(t0_s), np.asarray(R0, float), np.asarray(w0_body, float))
        self._pred = self._anchor
        self._dirty = False
        self._tau_t: list = []
        self._tau: list = []

    def applied(self, t_s: float, tau_stator_Nm: np.ndarray) -> None:
        """The actuator makes ``tau_stator_Nm`` (N m, stator frame) from ``t_s`` on."""
        self._tau_t.append(float(t_s))
        self._tau.append(np.asarray(tau_stator_Nm, float))
        # forget what no propagation can need any more (older than the anchor and the last pose)
        keep = min(self._anchor[0], self._last[0], self._pred[0])
        i = bisect.bisect_right(self._tau_t, keep) - 1
        if i > 64:
            del self._tau_t[:i], self._tau[:i]

    def _torque_pieces(self, t_a: float, t_b: float):
        """(duration, torque) pieces of the applied torque over [t_a, t_b)."""
        if not self._tau_t or t_b <= t_a:
            if t_b > t_a:
                yield t_b - t_a, np.zeros(3)
            return
        i = max(bisect.bisect_right(self._tau_t, t_a) - 1, 0)
        t = t_a
        if t < self._tau_t[0]:
            yield min(self._tau_t[0], t_b) - t, np.zeros(3)
            t = self._tau_t[0]
        while t < t_b:
            end = self._tau_t[i + 1] if i + 1 < len(self._tau_t) else t_b
            end = min(end, t_b)
            if end > t:
                yield end - t, self._tau[i]
            t = end
            i += 1

    def _propagate(self, R, w, t_a, t_b):
        for dt, tau in self._torque_pieces(t_a, t_b):
            R, w = propagate(self.plant, R, w, tau, dt, self.max_step_s)
        return R, w

    def measure(self, t_s: float, R_stator_from_rotor: np.ndarray) -> None:
        """An ``ok`` pose of the rotor at ``t_s`` (s): corrects the state at ``t_s``, the new
        anchor of the prediction."""
        R_k = np.asarray(R_stator_from_rotor, float)
        t_j, R_j = self._last
        if not t_s > t_j:
            return
        if self.prediction == "hold":
            w_fd = cv.log_so3(R_k @ R_j.T) / (t_s - t_j)  # stator frame, the mean over (t_j, t_k)
            self._anchor = (float(t_s), R_k, R_k.T @ w_fd)
        else:
            t_a, R_a, w_a = self._anchor
            R_p, w_p = self._propagate(R_a, w_a, t_a, float(t_s))
            nu = cv.log_so3(R_k @ R_p.T)
            R_c = cv.exp_so3(self.pose_gain * nu) @ R_p
            self._anchor = (float(t_s), R_c, w_p + (self.velocity_gain / (t_s - t_a)) * (R_c.T @ nu))
        self._last = (float(t_s), R_k)
        self._dirty = True

    def state(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        """``(R_stator_from_rotor, w body rad/s, age s)`` the controller believes at ``t_s``
        and the age of the pose that rests on."""
        t_a, R_a, w_a = self._anchor
        age = float(t_s) - t_a
        if self.prediction == "hold":
            return R_a, w_a, age
        if self._dirty:
            R, w = self._propagate(R_a, w_a, t_a, float(t_s))
            self._dirty = False
        else:
            t_p, R_p, w_p = self._pred
            R, w = self._propagate(R_p, w_p, t_p, float(t_s))
        self._pred = (float(t_s), R, w)
        return R, w, age

    def ahead(self, R: np.ndarray, w: np.ndarray, lookahead_s: float) -> tuple[np.ndarray, np.ndarray]:
        """A state of :meth:`state` predicted ``lookahead_s`` further on with the last applied
        torque (``prediction = "model"``; unchanged with ``"hold"``)."""
        if self.prediction == "hold" or lookahead_s <= 0:
            return R, w
        return propagate(self.plant, R, w, self._tau[-1] if self._tau else np.zeros(3), lookahead_s, self.max_step_s)


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class SimConfig:
    """One closed-loop run: feedback, control, encoder timing (``gridvision motor simulate``)."""

    feedback: str = param(
        "encoder",
        choices=FEEDBACKS,
        doc="truth: the true state at every tick; encoder: rendered frames recovered by the "
        "tracker; delayed: the true pose sampled and delayed as the encoder's",
    )
    control_rate_hz: float = param(
        1000.0,
        unit="Hz",
        range=(1.0, 1e6),
        doc="controller ticks (currents held between them): about 2 per quarter-window "
        "frame, so the information's age is set by the frames",
    )
    natural_frequency_rad_s: float = param(
        30.0,
        unit="rad/s",
        range=(1e-3, 1e5),
        doc="wn of the error dynamics (Kp = wn^2): well below the frame rate (wn L = 0.06 rad at 2 ms latency)",
    )
    damping_ratio: float = param(1.0, range=(0.01, 100.0), doc="zeta (Kd = 2 zeta wn); 1 = critically damped")
    window: str = param(
        "quarter", doc="readout window of every sensor: quarter (the patent's, centred), full, or rows:cols as n-m:j-k"
    )
    frame_rate_hz: float = param(
        0.0,
        unit="Hz",
        range=(0.0, 1e6),
        doc="encoder frame rate; 0: the readout model's rate for the window "
        "(gridvision.rig.readout; 482 fps quarter, 173 fps full)",
    )
    latency_frames: float = param(
        1.0,
        unit="frames",
        range=(0.0, 1000.0),
        doc="pose of frame k reaches the controller this many frame periods after its "
        "exposure's centre (patent FIG. 8: computed while frame k+1 integrates)",
    )
    prediction: str = param(
        "model",
        choices=("model", "hold"),
        doc="model: propagate the last ok pose to now with the rotor model and the applied "
        "torques; hold: use it as it is",
    )
    pose_gain: float = param(
        1.0,
        range=(1e-6, 1.0),
        doc="observer's alpha: share of a frame's pose innovation taken. 1 (the frame's pose): "
        "lower gains filter the encoder's noise but lag when the model is wrong",
    )
    velocity_gain: float = param(
        1.0,
        range=(0.0, 2.0),
        doc="observer's beta: innovation / frame interval added to the velocity; alpha = "
        "beta = 1 is the finite difference of the last two frames",
    )
    max_missed_frames: float = param(
        10.0,
        unit="frames",
        range=(0.0, 1e6),
        doc="with no ok pose for this many frame periods beyond the latency, the "
        "controller commands zero torque (the rotor coasts) until one comes",
    )
    model_inertia_error: float = param(
        0.0,
        range=(-0.9, 10.0),
        doc="the controller's rotor model has the inertia times (1 + this): a "
        "model error, so that prediction over the latency is not exact",
    )
    allocation: str = param(
        "patent",
        choices=("patent", "reference", "newton", "ideal"),
        doc="current allocation: gridvision.motor.allocate's patent or reference method, or "
        "newton (the least-energy conditions solved by Newton from the last tick's currents: "
        "currents that change smoothly), or ideal (the torque asked for, exactly, no currents: the "
        "allocation's cost left out, which --encoder live needs to keep real time in Python)",
    )
    solver: str = param("lsq", choices=("lsq", "patent"), doc="the tracker's solver")
    encoder: str = param(
        "offline",
        choices=("offline", "live"),
        doc="encoder feedback's pipeline: offline (each frame rendered and tracked in step with "
        "simulated time, its pose delivered latency_frames later) or live (the loop in real time, "
        "the frames through gridvision.live: the latency and drops measured on this machine; "
        "gridvision.motor.liveloop)",
    )

    def __post_init__(self):
        readout_window_spec(self.window)


def readout_window_spec(text: str):
    """Check a window setting (``quarter``, ``full`` or ``n-m:j-k``); returns it or the parsed
    :class:`gridvision.rig.window.Window`."""
    from ..rig.window import Window

    if text in ("quarter", "full"):
        return text
    return Window.parse(text)


def readout_window(rig, window: str):
    """The readout :class:`gridvision.rig.window.Window` of ``window`` on the rig's first sensor:
    the patent's quarter frame centred (:func:`gridvision.rig.readout.quarter_window`), the full
    frame, or rows/columns ``n-m:j-k`` (checked against every sensor)."""
    from ..rig.readout import quarter_window
    from ..rig.window import Window

    s = rig.sensors[0]
    w = readout_window_spec(window)
    if w == "quarter":
        w = quarter_window(s)
    elif w == "full":
        w = Window.full(s.width_px, s.height_px)
    for sp in rig.sensors:
        w.check_fits(sp.width_px, sp.height_px, f"window {window} on sensor {sp.name}")
    return w


def encoder_frame_rate_hz(rig, window) -> float:
    """The readout model's frame rate (Hz) for ``window`` (the slowest sensor's)."""
    from ..rig.readout import frame_rate_hz

    return min(frame_rate_hz(s, window) for s in rig.sensors)


# --------------------------------------------------------------------------- result


@dataclass
class SimResult:
    """One closed-loop run, per control tick (``n``) and per encoder frame (``m``).

    Per tick: ``t_s`` (n,) s; ``R_true``, ``R_des``, ``R_feedback`` (n, 3, 3) R_stator_from_rotor
    (the rotor, the reference, what the controller believed); ``w_true`` (n, 3) body rad/s;
    ``tau_cmd``, ``tau`` (n, 3) stator-frame N m (asked for, made by the currents); ``currents``
    (n, n_s) A-turns; ``energy`` (n,) 1/2 U^T U (A-turns^2); ``clamped``, ``alloc_ok``,
    ``alloc_fallback`` (n,) bool (the U_max clamp acted; currents were found; by the fallback);
    ``feedback`` (n,) str (truth / fresh / predict / coast); ``age_s`` (n,) s.  Per frame:
    ``frame_t_s`` (exposure centre), ``frame_avail_s``, ``frame_status``, ``frame_reason``,
    ``frame_err_deg`` (the estimate against the truth at t_k), ``frame_protection_deg``,
    ``frame_R`` (m, 3, 3) the estimates (NaN where none) and ``frame_R_true`` the truth at t_k.
    """

    config: SimConfig
    reference: str
    t_s: np.ndarray
    R_true: np.ndarray
    w_true: np.ndarray
    R_des: np.ndarray
    R_feedback: np.ndarray
    tau_cmd: np.ndarray
    tau: np.ndarray
    currents: np.ndarray
    energy: np.ndarray
    clamped: np.ndarray
    alloc_ok: np.ndarray
    alloc_fallback: np.ndarray
    feedback: np.ndarray
    age_s: np.ndarray
    frame_rate_hz: float = float("nan")
    latency_s: float = float("nan")
    window: str = ""
    frame_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frame_avail_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frame_status: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    frame_reason: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    frame_err_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frame_protection_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frame_R: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    frame_R_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    seconds: float = 0.0
    live: dict = field(default_factory=dict)  # --encoder live: gridvision.motor.liveloop.LiveFeed.figures

    @property
    def error_deg(self) -> np.ndarray:
        """``(n, 4)`` tracking error R_true R_des^T: [angle, |about X|, |about Y|, |about Z|] deg (stator axes)."""
        from ..motion.evaluate import rotation_errors_deg

        return rotation_errors_deg(self.R_true, self.R_des)

    @property
    def feedback_error_deg(self) -> np.ndarray:
        """``(n,)`` angle (deg) between what the controller used and the true orientation."""
        return np.rad2deg(cv.angle_between_rotations(self.R_feedback, self.R_true))

    def summary(self) -> dict:
        """Figures of the run (JSON-ready): tracking error (deg), feedback error, torque and
        clamp, allocation energy, frame statuses, encoder error, timing."""
        e = self.error_deg[:, 0]
        dt = np.diff(self.t_s, append=self.t_s[-1] + (self.t_s[1] - self.t_s[0] if len(self.t_s) > 1 else 0.0))
        fb = self.feedback_error_deg
        ok = self.frame_status == "ok"
        counts = {s: int(np.sum(self.frame_status == s)) for s in ("ok", "ambiguous", "lost", "bad-image")}
        if self.live:
            counts["dropped"] = int(np.sum(self.frame_status == "dropped"))
        fe = self.frame_err_deg[ok] if ok.any() else np.zeros(0)
        gaps = np.diff(np.concatenate([[0.0], self.frame_t_s[ok]])) if len(self.frame_t_s) else np.zeros(0)
        energy = np.where(np.isfinite(self.energy), self.energy, 0.0)
        from .model import shaft_inclination_rad

        inc = np.rad2deg(shaft_inclination_rad(self.R_true))
        return {
            "feedback": self.config.feedback,
            "reference": self.reference,
            "duration_s": float(self.t_s[-1]),
            "control_rate_hz": self.config.control_rate_hz,
            "ticks": int(len(self.t_s)),
            "natural_frequency_rad_s": self.config.natural_frequency_rad_s,
            "damping_ratio": self.config.damping_ratio,
            "prediction": self.config.prediction,
            "window": self.window,
            "frame_rate_hz": self.frame_rate_hz,
            "latency_s": self.latency_s,
            "tracking_error_rms_deg": float(np.sqrt(np.mean(e**2))),
            "tracking_error_max_deg": float(e.max()),
            "tracking_error_final_deg": float(e[-1]),
            "feedback_error_rms_deg": float(np.sqrt(np.mean(fb**2))),
            "feedback_error_max_deg": float(fb.max()),
            "age_mean_s": float(np.mean(self.age_s)),
            "age_max_s": float(np.max(self.age_s)),
            "torque_rms_Nm": float(np.sqrt(np.mean(np.sum(self.tau**2, axis=1)))),
            "torque_shortfall_max_Nm": float(np.max(np.linalg.norm(self.tau - self.tau_cmd, axis=1))),
            "clamped_fraction": float(np.mean(self.clamped)),
            "allocation_failures": int(np.sum(~self.alloc_ok)),
            "allocation_fallbacks": int(np.sum(self.alloc_fallback)),
            "energy_integral_A2_s": float(np.sum(energy * dt)) if np.isfinite(self.energy).any() else float("nan"),
            "energy_peak_A2": float(np.max(energy)) if np.isfinite(self.energy).any() else float("nan"),
            "current_peak_A": float(np.max(np.abs(self.currents))) if self.currents.size else float("nan"),
            # how much the currents jump from one tick to the next (|U_k+1 - U_k|, RMS over ticks)
            "current_step_rms_A": (
                float(np.sqrt(np.mean(np.sum(np.diff(self.currents, axis=0) ** 2, axis=1))))
                if self.currents.size and len(self.currents) > 1
                else float("nan")
            ),
            "coast_ticks": int(np.sum(self.feedback == "coast")),
            "frames": int(len(self.frame_status)),
            "frame_counts": counts,
            "frame_error_rms_deg": float(np.sqrt(np.mean(fe**2))) if len(fe) else float("nan"),
            "frame_error_max_deg": float(fe.max()) if len(fe) else float("nan"),
            "longest_gap_between_ok_frames_s": float(gaps.max()) if len(gaps) else float("nan"),
            "shaft_inclination_max_deg": float(inc.max()),
            "seconds": self.seconds,
            **({"encoder": "live", "live": dict(self.live)} if self.live else {}),
        }


# --------------------------------------------------------------------------- the loop


def _tick_bar(n_ticks: int, desc: str):
    """A tqdm bar over control ticks on stderr (none when stderr is not a terminal)."""
    import sys

    from tqdm import tqdm

    return tqdm(total=n_ticks, unit="tick", file=sys.stderr, disable=None, desc=desc)


class _EncoderFeed:
    """The frames of a closed-loop run on their way to the controller: the true poses sampled
    over each exposure (``frame_poses``: k -> list), rendered and tracked when complete
    (``encoder`` feedback) or passed on as they are (``delayed``), queued with their arrival
    time (``pending``: (t_avail, k, t_k, R or None), delivered in order) and logged
    (``frame_log``: (k, t_k, t_avail, status, reason, err_deg, protection_deg, R, R_true))."""

    def __init__(self, rig, cfg: SimConfig, window, frame_rate: float, latency: float, R: np.ndarray, w: np.ndarray):
        self.cfg, self.window, self.frame_rate, self.latency = cfg, window, frame_rate, latency
        self.frame_poses: dict = {}
        self.pending: list = []
        self.frame_log: list = []
        self.renderer = self.tracker = None
        if cfg.feedback == "encoder":
            from ..encoder.tracking import RecoverConfig, Tracker
            from ..render import RigRenderer

            self.renderer = RigRenderer(rig, windows={c.name: window for c in rig.cameras})
            # the loop renders every frame itself, one exposure each: no combing test
            self.tracker = Tracker(
                rig, RecoverConfig(window="full", solver=cfg.solver, combing=False), init_R=R, init_w_rad_s=R @ w
            )

    def take_frame(self, k: int) -> None:
        """Frame ``k``'s exposure is complete: measure it and queue its pose."""
        poses = np.array(self.frame_poses.pop(k))
        t_k = k / self.frame_rate
        t_avail = t_k + self.latency
        R_mid = poses[len(poses) // 2]
        if self.cfg.feedback == "delayed":
            self.pending.append((t_avail, k, t_k, R_mid))
            self.frame_log.append((k, t_k, t_avail, "ok", "", 0.0, 0.0, R_mid, R_mid))
            return
        imgs = self.renderer.render(poses, frame_index=k)
        est = self.tracker.step({name: (img, self.window) for name, img in imgs.items()}, t_k)
        self.pending.append((t_avail, k, t_k, est.R_stator_from_rotor if est.status == "ok" else None))
        self.frame_log.append(frame_log_entry(k, t_k, t_avail, est, R_mid))

    def pace(self, t: float) -> None:
        """Offline: simulated time does not wait for the wall clock."""

    def figures(self) -> dict:
        """Offline: no live figures (SimResult.live stays empty)."""
        return {}

    def close(self) -> None:
        """Release the renderer."""
        if self.renderer is not None:
            self.renderer.close()


def _frame_timeline(rig, cfg: SimConfig, n_ticks: int, dt_c: float):
    """The encoder's timeline of a closed-loop run of ``n_ticks`` control ticks ``dt_c`` s apart:
    (readout window, its text, frame rate Hz, latency s, exposure samples per frame, the sorted
    exposure sample times ``[(t_s, frame k)]`` of the frames whose pose arrives by the last tick).
    No frames (NaN rate and latency) unless the feedback is ``encoder`` or ``delayed``."""
    window = None
    frame_rate = latency = float("nan")
    win_text = ""
    samples: list = []  # (t, frame k) exposure sample times, in order
    n_samples = 1
    exposure = 0.0
    if cfg.feedback in ("encoder", "delayed"):
        if rig is None:
            raise ValueError(f"feedback {cfg.feedback!r} needs a rig")
        window = readout_window(rig, cfg.window)
        win_text = f"{cfg.window} ({window})" if cfg.window in ("quarter", "full") else str(window)
        readout_fps = encoder_frame_rate_hz(rig, window)
        frame_rate = readout_fps if cfg.frame_rate_hz == 0 else cfg.frame_rate_hz
        if frame_rate > readout_fps * (1 + 1e-9):
            raise ValueError(
                f"frame rate {frame_rate:g} Hz: the readout of window {window} allows at most "
                f"{readout_fps:.1f} Hz (gridvision.rig.readout)"
            )
        latency = cfg.latency_frames / frame_rate
        exposure = rig.blur.exposure_s if rig.blur.motion_samples > 1 else 0.0
        n_samples = rig.blur.motion_samples if exposure > 0 else 1
        if latency < 0.5 * exposure - 1e-12:
            raise ValueError(
                f"latency {latency * 1e3:.3f} ms is shorter than half the exposure "
                f"({exposure * 1e3:.3f} ms): a pose cannot be known before its light is in"
            )
        # frames whose pose arrives by the last tick
        t_last = (n_ticks - 1) * dt_c
        n_frames = int(math.floor((t_last - latency) * frame_rate + 1e-9)) + 1 if t_last >= latency else 0
        offs = np.linspace(-0.5, 0.5, n_samples) * exposure if n_samples > 1 else np.zeros(1)
        for k in range(n_frames):
            for o in offs:
                samples.append((min(max(k / frame_rate + o, 0.0), t_last), k))
        samples.sort(key=lambda s: (s[0], s[1]))
    return window, win_text, frame_rate, latency, n_samples, samples


def _sim_result(
    cfg: SimConfig,
    reference,
    out: dict,
    frame_log: list,
    n_ticks: int,
    dt_c: float,
    frame_rate: float,
    latency: float,
    win_text: str,
    seconds: float,
) -> SimResult:
    """The :class:`SimResult` of a run from its per-tick lists ``out`` and its ``frame_log``."""
    fl = frame_log
    n_cur = max((len(c) for c in out["cur"]), default=0)
    cur = np.array([c if len(c) == n_cur else np.full(n_cur, np.nan) for c in out["cur"]]).reshape(n_ticks, n_cur)
    return SimResult(
        config=cfg,
        reference=getattr(reference, "name", "reference"),
        t_s=np.arange(n_ticks) * dt_c,
        R_true=np.array(out["R_true"]),
        w_true=np.array(out["w_true"]),
        R_des=np.array(out["R_des"]),
        R_feedback=np.array(out["R_fb"]),
        tau_cmd=np.array(out["tau_cmd"]),
        tau=np.array(out["tau"]),
        currents=cur,
        energy=np.array(out["energy"], float),
        clamped=np.array(out["clamped"], bool),
        alloc_ok=np.array(out["aok"], bool),
        alloc_fallback=np.array(out["fallback"], bool),
        feedback=np.array(out["fb"], dtype=object),
        age_s=np.array(out["age"], float),
        frame_rate_hz=frame_rate,
        latency_s=latency,
        window=win_text,
        frame_t_s=np.array([f[1] for f in fl], float),
        frame_avail_s=np.array([f[2] for f in fl], float),
        frame_status=np.array([f[3] for f in fl], dtype=object),
        frame_reason=np.array([f[4] for f in fl], dtype=object),
        frame_err_deg=np.array([f[5] for f in fl], float),
        frame_protection_deg=np.array([f[6] for f in fl], float),
        frame_R=np.array([f[7] for f in fl], float).reshape(-1, 3, 3),
        frame_R_true=np.array([f[8] for f in fl], float).reshape(-1, 3, 3),
        seconds=seconds,
    )


def simulate(
    plant: RotorPlant,
    actuator,
    reference,
    rig=None,
    config: SimConfig | None = None,
    duration_s: float | None = None,
    initial_offset_rad: np.ndarray | None = None,
    progress: bool = False,
) -> SimResult:
    """Run the closed loop (see the module docstring for the timing and what the controller
    does when a frame is not ``ok``).

    Parameters
    ----------
    plant : RotorPlant
    actuator : callable ``(R, torque_stator) -> Actuation`` (:func:`motor_actuator`, :func:`ideal_actuator`)
    reference : an object with ``at(t) -> (R_des, w_des, a_des)`` and ``duration_s``
    rig : Rig, needed for ``encoder`` and ``delayed`` feedback (frames, frame rate, ratings)
    config : SimConfig
    duration_s : float, optional
        Simulated time (s); default the reference's duration.
    initial_offset_rad : (3,) rotor-frame rotation vector, optional
        The rotor starts at ``R_des(0) exp(offset)`` (at the reference's velocity); default on
        the reference.  The encoder's start is the true initial state.
    progress : bool
        A tqdm bar over simulated time (stderr).
    """
    import time

    cfg = config or SimConfig()
    T = float(reference.duration_s if duration_s is None else duration_s)
    if not (math.isfinite(T) and T > 0):
        raise ValueError(f"duration {T:g} s: need a finite duration > 0")
    dt_c = 1.0 / cfg.control_rate_hz
    n_ticks = int(math.floor(T * cfg.control_rate_hz + 1e-9)) + 1
    from ..core.resources import check_memory

    check_memory(n_ticks * 600.0, f"a closed-loop run of {T:g} s at {cfg.control_rate_hz:g} Hz ({n_ticks} ticks)")
    model = _controller_model(plant, cfg)
    ctrl = ComputedTorque(model, cfg.natural_frequency_rad_s, cfg.damping_ratio)
    R_d0, w_d0, _ = reference.at(0.0)
    R = R_d0 @ (cv.exp_so3(np.asarray(initial_offset_rad, float)) if initial_offset_rad is not None else np.eye(3))
    w = R.T @ (R_d0 @ w_d0)

    # ---------------------------------------------------------------- the encoder's timeline
    frames_on = cfg.feedback in ("encoder", "delayed")
    window, win_text, frame_rate, latency, n_samples, samples = _frame_timeline(rig, cfg, n_ticks, dt_c)
    estimator = (
        FrameEstimator(
            model, R, w, 0.0, cfg.prediction, max_step_s=dt_c, pose_gain=cfg.pose_gain, velocity_gain=cfg.velocity_gain
        )
        if frames_on
        else None
    )

    # ---------------------------------------------------------------- outputs
    out = {k: [] for k in _TICK_LOG}
    bar = _tick_bar(n_ticks, f"{cfg.feedback} feedback") if progress else None
    t_wall = time.perf_counter()
    ref_R, ref_w, ref_a = reference_table(reference, (np.arange(n_ticks) + 0.5) * dt_c)
    R_des_ticks = reference_table(reference, np.arange(n_ticks) * dt_c)[0]
    # the feed last: a live one starts its clock (its first frame due a quarter second on)
    if cfg.feedback == "encoder" and cfg.encoder == "live":
        from .liveloop import LiveFeed

        # the loop's own first-call costs (its compiled kernels loaded) paid before the clock starts
        simulate(plant, actuator, reference, None, dataclasses.replace(cfg, feedback="truth"), duration_s=3 * dt_c)
        feed = LiveFeed(rig, cfg, window, frame_rate, R, w)
    else:
        feed = _EncoderFeed(rig, cfg, window, frame_rate, latency, R, w)
    frame_poses, pending, frame_log, take_frame = feed.frame_poses, feed.pending, feed.frame_log, feed.take_frame
    tau_prev = np.zeros(3)
    si = 0
    try:
        for i in range(n_ticks):
            t = i * dt_c
            feed.pace(t)
            _deliver_frames(pending, estimator, t)
            # the torque held over [t, t + dt) is computed for the period's midpoint: the
            # reference there and the state predicted there (with the last torque), which takes
            # out the zero-order hold's half-period lag
            R_d, w_d, a_d = ref_R[i], ref_w[i], ref_a[i]
            R_now, age, mode, R_fb, w_fb = _feedback_state(
                cfg, model, estimator, R, w, tau_prev, t, dt_c, latency, frame_rate
            )
            tau_cmd = ctrl.torque_stator(R_fb, w_fb, R_d, w_d, a_d) if mode != "coast" else np.zeros(3)
            act = actuator(R, tau_cmd)
            tau_prev = act.torque_Nm
            if estimator is not None:
                estimator.applied(t, act.torque_Nm)
            _log_tick(out, R, w, R_des_ticks[i], R_now, tau_cmd, act, mode, age)
            if bar is not None:
                bar.update(1)
            if i + 1 == n_ticks:
                break
            # integrate to the next tick, stopping at the exposure samples on the way
            R, w, si = _integrate_tick(
                plant, R, w, act.torque_Nm, t, (i + 1) * dt_c, dt_c, samples, si, frame_poses, n_samples, take_frame
            )
    finally:
        if bar is not None:
            bar.close()
        feed.close()
    res = _sim_result(
        cfg, reference, out, frame_log, n_ticks, dt_c, frame_rate, latency, win_text, time.perf_counter() - t_wall
    )
    return dataclasses.replace(res, live=feed.figures())


# what :func:`simulate` logs per control tick (the lists :func:`_sim_result` stacks)
_TICK_LOG = (
    "R_true",
    "w_true",
    "R_des",
    "R_fb",
    "tau_cmd",
    "tau",
    "cur",
    "energy",
    "clamped",
    "aok",
    "fb",
    "age",
    "fallback",
)


def _controller_model(plant: RotorPlant, cfg: SimConfig) -> RotorPlant:
    """The controller's (and the predictor's) rotor model: the plant, its inertia off by the configured fraction."""
    return (
        plant
        if cfg.model_inertia_error == 0
        else RotorPlant(plant.inertia_kg_m2 * (1.0 + cfg.model_inertia_error), plant.friction_Nm_s)
    )


def _deliver_frames(pending: list, estimator, t: float) -> None:
    """Hand the estimator the frame poses that have arrived by t (a frame without a pose is dropped)."""
    while pending and pending[0][0] <= t + 1e-12:
        _, k, t_k, R_k = pending.pop(0)
        if R_k is not None:
            estimator.measure(t_k, R_k)


def _feedback_state(cfg: SimConfig, model, estimator, R, w, tau_prev, t, dt_c, latency, frame_rate):
    """(R_now, age, mode, R_fb, w_fb): what the controller believes now, and at the period's midpoint."""
    if cfg.feedback == "truth":
        R_now, age, mode = R, 0.0, "truth"
        R_fb, w_fb = propagate(model, R, w, tau_prev, 0.5 * dt_c, dt_c)
    else:
        R_now, w_now, age = estimator.state(t)
        R_fb, w_fb = estimator.ahead(R_now, w_now, 0.5 * dt_c)
        mode = "fresh" if age <= latency + dt_c + 1e-12 else "predict"
        if age > latency + cfg.max_missed_frames / frame_rate + 1e-12:
            mode = "coast"
    return R_now, age, mode, R_fb, w_fb


def _log_tick(out: dict, R, w, R_des, R_now, tau_cmd, act: Actuation, mode: str, age: float) -> None:
    """Append one control tick's state, command and actuation to the lists of ``out`` (:data:`_TICK_LOG`)."""
    out["R_true"].append(R)
    out["w_true"].append(w)
    out["R_des"].append(R_des)
    out["R_fb"].append(R_now)
    out["tau_cmd"].append(tau_cmd)
    out["tau"].append(act.torque_Nm)
    out["cur"].append(act.currents)
    out["energy"].append(act.energy)
    out["clamped"].append(act.clamped)
    out["aok"].append(act.ok)
    out["fallback"].append(act.fallback)
    out["fb"].append(mode)
    out["age"].append(age)


def _integrate_tick(plant, R, w, torque, t, t_end, dt_c, samples, si, frame_poses, n_samples, take_frame):
    """(R, w, si) at t_end: the plant integrated from t, recording the exposure samples it passes."""
    tt = t
    while si < len(samples) and samples[si][0] <= t_end + 1e-12:
        ts, k = samples[si]
        R, w = propagate(plant, R, w, torque, ts - tt, dt_c)
        tt = max(tt, ts)
        frame_poses.setdefault(k, []).append(R)
        si += 1
        if len(frame_poses[k]) == n_samples:
            take_frame(k)
    R, w = propagate(plant, R, w, torque, t_end - tt, dt_c)
    return R, w, si


# --------------------------------------------------------------------------- files

#: every column of the files :func:`write_outputs` writes, with frame and unit
COLUMNS = {
    "states_MODE.csv": {
        "t_s": "time (s)",
        "qw,qx,qy,qz": "true R_stator_from_rotor, quaternion (w, x, y, z)",
        "des_qw,des_qx,des_qy,des_qz": "reference R_des, quaternion (w, x, y, z)",
        "w_x_deg_s,w_y_deg_s,w_z_deg_s": "true angular velocity, stator frame (deg/s)",
        "err_deg": "tracking error: angle of R_true R_des^T (deg)",
        "err_x_deg,err_y_deg,err_z_deg": "its rotation vector's |components| about stator X, Y, Z (deg)",
        "tau_cmd_x_Nm,tau_cmd_y_Nm,tau_cmd_z_Nm": "torque the controller asked for, stator frame (N m)",
        "tau_x_Nm,tau_y_Nm,tau_z_Nm": "torque the currents make (drives the rotor), stator frame (N m)",
        "clamped": "1 when the U_max clamp changed the currents",
        "energy_A2": "1/2 U^T U (A-turns^2)",
        "feedback": "truth; fresh (a frame pose at most latency + one tick old); predict; coast (zero torque)",
        "age_s": "age of the pose the controller's state rests on (s)",
        "feedback_err_deg": "angle between the controller's state and the truth (deg)",
    },
    "currents_MODE.csv": {"t_s": "time (s)", "U1..Un": "stator pole currents (A-turns), M1's pole order"},
    "frames_MODE.csv": {
        "frame": "frame index k",
        "t_exposure_s": "exposure centre t_k (s)",
        "t_available_s": "when the pose reaches the controller, t_k + latency (s)",
        "status": "ok / ambiguous / lost / bad-image",
        "err_deg": "estimate vs truth at t_k (deg)",
        "protection_deg": "the tracker's protection level (deg)",
        "reason": "why not ok",
    },
}


def _csv(path: Path, header: list[str], rows) -> None:
    from ..io.files import atomic_write_text

    lines = [",".join(header)]
    for r in rows:
        lines.append(",".join(r))
    atomic_write_text(path, "\n".join(lines) + "\n")


def write_outputs(results: dict, out_dir: Path, plots: bool = True, extra: dict | None = None) -> list[Path]:
    """Write every run of ``results`` (feedback name -> :class:`SimResult`) into ``out_dir``:
    ``states_MODE.csv``, ``currents_MODE.csv``, ``frames_MODE.csv``, ``summary.json`` (every
    run's :meth:`SimResult.summary`, the columns' meaning) and, with ``plots``,
    ``tracking_error.png``, ``currents.png``, ``energy.png``.  Returns the files written."""
    from ..io.files import atomic_write_text

    out_dir = Path(out_dir)
    written = []
    f9 = lambda x: f"{x:.9g}"  # noqa: E731
    for mode, r in results.items():
        q = cv.quat_wxyz_from_matrix(r.R_true)
        qd = cv.quat_wxyz_from_matrix(r.R_des)
        w_s = np.rad2deg(np.einsum("nij,nj->ni", r.R_true, r.w_true))
        err = r.error_deg
        fbe = r.feedback_error_deg
        header = [
            "t_s",
            "qw",
            "qx",
            "qy",
            "qz",
            "des_qw",
            "des_qx",
            "des_qy",
            "des_qz",
            "w_x_deg_s",
            "w_y_deg_s",
            "w_z_deg_s",
            "err_deg",
            "err_x_deg",
            "err_y_deg",
            "err_z_deg",
            "tau_cmd_x_Nm",
            "tau_cmd_y_Nm",
            "tau_cmd_z_Nm",
            "tau_x_Nm",
            "tau_y_Nm",
            "tau_z_Nm",
            "clamped",
            "energy_A2",
            "feedback",
            "age_s",
            "feedback_err_deg",
        ]
        rows = (
            [
                f9(r.t_s[i]),
                *map(f9, q[i]),
                *map(f9, qd[i]),
                *map(f9, w_s[i]),
                *map(f9, err[i]),
                *map(f9, r.tau_cmd[i]),
                *map(f9, r.tau[i]),
                str(int(r.clamped[i])),
                f9(r.energy[i]),
                r.feedback[i],
                f9(r.age_s[i]),
                f9(fbe[i]),
            ]
            for i in range(len(r.t_s))
        )
        p = out_dir / f"states_{mode}.csv"
        _csv(p, header, rows)
        written.append(p)
        p = out_dir / f"currents_{mode}.csv"
        n = r.currents.shape[1]
        _csv(
            p,
            ["t_s", *[f"U{j + 1}" for j in range(n)]],
            ([f9(r.t_s[i]), *map(f9, r.currents[i])] for i in range(len(r.t_s))),
        )
        written.append(p)
        if len(r.frame_status):
            p = out_dir / f"frames_{mode}.csv"
            _csv(
                p,
                ["frame", "t_exposure_s", "t_available_s", "status", "err_deg", "protection_deg", "reason"],
                (
                    [
                        str(i),
                        f9(r.frame_t_s[i]),
                        f9(r.frame_avail_s[i]),
                        r.frame_status[i],
                        f9(r.frame_err_deg[i]),
                        f9(r.frame_protection_deg[i]),
                        '"' + str(r.frame_reason[i]).replace('"', "'") + '"',
                    ]
                    for i in range(len(r.frame_status))
                ),
            )
            written.append(p)
    summary = {"runs": {m: r.summary() for m, r in results.items()}, "columns": COLUMNS, **(extra or {})}
    p = out_dir / "summary.json"
    atomic_write_text(p, json.dumps(summary, indent=2, default=_json_default) + "\n")
    written.append(p)
    if plots:
        from ..motion import plots as pl

        written.append(pl.motor_tracking_error(results, out_dir / "tracking_error.png"))
        written.append(pl.motor_currents(results, out_dir / "currents.png"))
        written.append(pl.motor_energy(results, out_dir / "energy.png"))
    return written


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
