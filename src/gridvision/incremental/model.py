"""The paper's dual optical-sensor incremental encoder (Lee & Zhou 2003): kinematics, the
sensor count model, and recovery by integrating counts.

All in the paper's stator frame (+Z the rest shaft; :mod:`gridvision.core.conventions` converts to
the internal patent frame).  Sensor k sits at r_k = R [-sin th_k, 0, cos th_k] (paper eq. 5;
th_1 = 0, th_2 = theta); its frame is the stator frame turned about Y by th_k, so its x axis
is [cos th_k, 0, sin th_k] and its y axis is Y.  The rotor's angular velocity is written
w = w_X X + w_Y Y + w_z z (eq. 4: fixed X and Y, the body's z = shaft).

Forward (eq. 9, re-derived from v_k = w x r_k):
    v_x1 = R (w_Y + w_z sg sa)
    v_y1 = R (-w_X - w_z sg ca)
    v_y2 = R (-ct w_X - (st cg + ct sg ca) w_z)          (v_x2 repeats v_x1)
Erratum: the paper's general row for v_yk prints "-sin g sin th_k" where the derivation (and
its own eq. 9, third row) has "-sin th_k cos g".

Inverse (eq. 11, re-derived):
    d_phi_X = (-(st cg + ct sg ca) dy1 + sg ca dy2) / (R st cg)
    d_phi_Y = (st cg dx1 - ct sg sa dy1 + sg sa dy2) / (R st cg)
    d_phi_z = (ct dy1 - dy2) / (R st cg)
Erratum: eq. 11's first row prints +(st cg + ct sg ca) for the dy1 term; the sign is minus
(tests pin the inverse against the forward model).  At g = a = 0 this gives d_phi_X = -dy1/R,
d_phi_Y = dx1/R (as the paper's singular case says) and d_phi_z = (ct dy1 - dy2)/(R st); the
paper's printed "(dy2 - dy1 cos th)/(R cos th)" for the last is a second erratum.  Singular at
g = 90 deg and theta = 0.

Shaft update (eq. 10, 13): x_P = z_P tan phi_Y, y_P = -z_P tan phi_X (sign of 10b corrected,
see conventions), so alpha = atan2(-tan phi_X, tan phi_Y), gamma = acos(1 / sqrt(1 + tan^2
phi_X + tan^2 phi_Y)); the paper's atan2 in eq. 13a is undefined at phi_X = phi_Y = 0, where
alpha is set to 0.

Wrist apparatus: its phi_z is driven through a universal joint,
theta_out = atan(tan(theta_in) / cos(gamma)) + constant (:func:`universal_joint_out`).

Integration (:func:`integrate_counts`), two modes on the same counts:

- ``so3`` (the default): R <- exp(d_phi_X X + d_phi_Y Y + d_phi_z z) R per cycle, z the current
  shaft: eq. 4 integrated on SO(3), first order within a cycle, so what is left is the counts'
  quantisation and noise, and a small step error of the first-order update.
- ``paper``: phi <- phi + d_phi (the paper's sec. 3.2) and the shaft from eq. 10, 13.  Adding
  the increments treats (phi_X, phi_Y, phi_z) as coordinates whose rates are (w_X, w_Y, w_z);
  they are not (the rotations do not commute), so on combined motion the sum depends on the
  path and drifts even with perfect counts.  It is exact for one axis at a time from rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import conventions as cv
from ..core.config import param

__all__ = [
    "IncrementalSpec",
    "forward_matrix",
    "forward",
    "inverse",
    "shaft_angles",
    "paper_step",
    "universal_joint_out",
    "angular_rates",
    "CountModel",
    "simulate_counts",
    "cycle_frames",
    "integrate_counts",
    "IncrementalResult",
    "MODES",
    "COUNTS_COLUMNS",
    "read_counts",
    "write_counts",
]

#: integration modes of :func:`integrate_counts`, the default first
MODES = ("so3", "paper")


@dataclass(frozen=True)
class IncrementalSpec:
    """The dual optical-sensor prototype (defaults: the paper's Table 1)."""

    radius_mm: float = param(75.0, unit="mm", range=(1.0, 2000.0), doc="rotor radius R (Table 1)")
    theta_deg: float = param(
        22.0, unit="deg", range=(1.0, 90.0), doc="angle between the two sensors' optical axes (Table 1)"
    )
    counts_per_mm: float = param(
        19.49, unit="counts/mm", range=(0.1, 1e4), doc="measured resolution at 2 mm spacing (Table 1: 495 cpi)"
    )
    frame_rate_hz: float = param(1500.0, unit="Hz", range=(1.0, 1e6), doc="sensor frame rate (HDNS-2000, Table 1)")
    cycle_s: float = param(
        4.3538e-3,
        unit="s",
        range=(1e-6, 10.0),
        doc="computer cycle time: counts are summed and inverted per cycle (Table 1)",
    )
    missed_count_low: float = param(
        0.0,
        unit="counts",
        range=(-100.0, 100.0),
        doc="white noise added to every readout of every computer cycle, "
        "uniform in [low, high]; its mean is a bias that the "
        "integration sums (the paper's Fig. 8 adds (-4, 0) to one "
        "calculation only: `gridvision.incremental.paperstudy.fig8_paper`)",
    )
    missed_count_high: float = param(0.0, unit="counts", range=(-100.0, 100.0), doc="see missed_count_low")
    axis_offset_mm: float = param(
        0.0,
        unit="mm",
        range=(-50.0, 50.0),
        doc="sensor 2's optical axis passes this far from the centre (along Y): the axes do not meet",
    )
    seed: int = param(0, range=(0, None), doc="seed of the count noise")


def forward_matrix(gamma, alpha, theta):
    """(3, 3) map of (w_X, w_Y, w_z) to (v_x1, v_y1, v_y2) / R (eq. 9)."""
    sg, cg, sa, ca = np.sin(gamma), np.cos(gamma), np.sin(alpha), np.cos(alpha)
    st, ct = np.sin(theta), np.cos(theta)
    return np.array([[0.0, 1.0, sg * sa], [-1.0, 0.0, -sg * ca], [-ct, 0.0, -(st * cg + ct * sg * ca)]])


def forward(w, gamma, alpha, theta, radius):
    """Sensor surface velocities (v_x1, v_y1, v_y2) (mm/s) for rates w = (w_X, w_Y, w_z)."""
    return radius * forward_matrix(gamma, alpha, theta) @ np.asarray(w, float)


def inverse(d, gamma, alpha, theta, radius):
    """Closed-form eq. 11 (corrected): (dx1, dy1, dy2) in mm -> (d_phi_X, d_phi_Y, d_phi_z) rad."""
    dx1, dy1, dy2 = d
    sg, cg, sa, ca = np.sin(gamma), np.cos(gamma), np.sin(alpha), np.cos(alpha)
    st, ct = np.sin(theta), np.cos(theta)
    k = 1.0 / (radius * st * cg)
    return np.array(
        [
            k * (-(st * cg + ct * sg * ca) * dy1 + sg * ca * dy2),
            k * (st * cg * dx1 - ct * sg * sa * dy1 + sg * sa * dy2),
            k * (ct * dy1 - dy2),
        ]
    )


def shaft_angles(phi_X, phi_Y):
    """(alpha, gamma) of the shaft from the tilt angles (eq. 10, 13; sign of 10b corrected)."""
    z = cv.shaft_from_paper_tilt(phi_X, phi_Y)
    gamma = np.arccos(np.clip(z[..., 2], -1.0, 1.0))
    alpha = np.where(np.hypot(z[..., 0], z[..., 1]) > 1e-12, np.arctan2(z[..., 1], z[..., 0]), 0.0)
    return alpha, gamma


def paper_step(phi, d_mm, theta, radius):
    """One calculation of the paper's inverse kinematics from the state ``phi``.

    Eq. 11 at the shaft that ``phi`` gives (eq. 10, 13), the increments added (eq. 10), and
    the new shaft: inclination (eq. 13) and position r_P = R z (eq. 12).

    Parameters
    ----------
    phi : (3, ...) float, rad
        (phi_X, phi_Y, phi_z) before the calculation.
    d_mm : (3, ...) float, mm
        Readouts (dx1, dy1, dy2) of the cycle (counts / counts_per_mm).
    theta, radius : float
        Sensor spacing (rad) and rotor radius (mm).

    Returns
    -------
    phi_new : (3, ...) float, rad
    alpha, gamma : (...) float, rad
        Azimuth and inclination of the new shaft (alpha = 0 where gamma = 0).
    r_P : (..., 3) float, mm
        The new shaft's point P on the rotor surface, paper stator frame.
    """
    phi = np.asarray(phi, float)
    a, g = shaft_angles(phi[0], phi[1])
    new = phi + inverse(d_mm, g, a, theta, radius)
    a_new, g_new = shaft_angles(new[0], new[1])
    return new, a_new, g_new, radius * cv.shaft_from_paper_tilt(new[0], new[1])


def universal_joint_out(theta_in, gamma, constant=0.0):
    """Output angle of the wrist's universal joint: atan(tan(theta_in) / cos(gamma)) + c,
    continued across quadrants (atan2 of sin and cos cos(gamma))."""
    return np.arctan2(np.sin(theta_in), np.cos(theta_in) * np.cos(gamma)) + constant


def angular_rates(R_stator_from_rotor: np.ndarray, t_s: np.ndarray):
    """True (w_X, w_Y, w_z) (rad/s) between consecutive poses, in the paper's frame, and the
    (gamma, alpha) at the interval's midpoint: w (stator) from the relative rotation, split
    along the non-orthogonal basis X, Y, z_body (eq. 4)."""
    P = cv.R_PAPER_FROM_PATENT
    Rp = P @ np.asarray(R_stator_from_rotor) @ P.T
    dt = np.diff(t_s)
    rel = Rp[1:] @ np.swapaxes(Rp[:-1], -1, -2)
    w_st = cv.rotvec_from_matrix(rel) / dt[:, None]
    mid = cv.matrix_from_rotvec(cv.rotvec_from_matrix(rel) * 0.5) @ Rp[:-1]
    z = mid[:, :, 2]
    B = np.stack([np.broadcast_to([1.0, 0, 0], z.shape), np.broadcast_to([0, 1.0, 0], z.shape), z], axis=-1)
    w = np.linalg.solve(B, w_st[..., None])[..., 0]
    gamma = np.arccos(np.clip(z[:, 2], -1, 1))
    alpha = np.arctan2(z[:, 1], z[:, 0])
    return w, gamma, alpha, mid


@dataclass(frozen=True)
class CountModel:
    """Integer counts per sensor frame: t_s (n,), counts (n, 4) int = (x1, y1, x2, y2)."""

    t_s: np.ndarray
    counts: np.ndarray


COUNTS_COLUMNS = ("t_s", "x1", "y1", "x2", "y2")


def write_counts(path, counts: CountModel) -> None:
    """``counts.csv``: header ``t_s,x1,y1,x2,y2``, one row per sensor frame (written atomically)."""
    from ..io import files as gio

    lines = [",".join(COUNTS_COLUMNS)] + [
        f"{t:.9g},{c[0]},{c[1]},{c[2]},{c[3]}" for t, c in zip(counts.t_s, counts.counts)
    ]
    gio.atomic_write_text(path, "\n".join(lines) + "\n")


def read_counts(path) -> CountModel:
    """Read a counts CSV by its header names (``t_s, x1, y1, x2, y2`` in any column order).

    Refused, with the file and the row named (row 1 is the header): an empty file, a missing,
    repeated or unknown column, a row with more or fewer fields than the header, a time that is
    not a finite number or does not increase strictly, a count that is not a whole number
    (fractional, NaN, inf, text).  Blank lines and lines starting with ``#`` are skipped.
    """
    import csv
    import math
    from pathlib import Path

    from ..core.config import ConfigError, read_text_file

    path = Path(path)
    text = read_text_file(path, "counts CSV")
    numbered = [
        (k + 1, line) for k, line in enumerate(text.splitlines()) if line.strip() and not line.lstrip().startswith("#")
    ]
    want = ",".join(COUNTS_COLUMNS)
    if not numbered:
        raise ConfigError(f"{path}: empty (expected a header {want} and one row per sensor frame)")
    records = list(csv.reader(line for _, line in numbered))
    header = [h.strip() for h in records[0]]
    hline = numbered[0][0]
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise ConfigError(f"{path}: row {hline}: column {dup[0]!r} appears twice")
    missing = [c for c in COUNTS_COLUMNS if c not in header]
    extra = [c for c in header if c not in COUNTS_COLUMNS]
    if missing or extra:
        parts = ([f"missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)}"] if missing else []) + (
            [f"unknown column{'s' if len(extra) > 1 else ''} {', '.join(map(repr, extra))}"] if extra else []
        )
        raise ConfigError(f"{path}: row {hline}: expected 5 columns {want} (in any order); {'; '.join(parts)}")
    body = records[1:]
    if not body:
        raise ConfigError(f"{path}: no data rows after the header")
    idx = [header.index(c) for c in COUNTS_COLUMNS]
    t = np.empty(len(body))
    c = np.empty((len(body), 4), np.int64)
    for i, ((line, _), rec) in enumerate(zip(numbered[1:], body)):
        if len(rec) != len(header):
            raise ConfigError(f"{path}: row {line}: {len(rec)} fields, the header has {len(header)} ({want})")
        raw = [rec[k].strip() for k in idx]
        try:
            t[i] = float(raw[0])
        except ValueError:
            raise ConfigError(f"{path}: row {line}, column 't_s': not a number: {raw[0]!r}") from None
        if not math.isfinite(t[i]):
            raise ConfigError(f"{path}: row {line}, column 't_s': {raw[0]!r} is not a finite time")
        if i and t[i] <= t[i - 1]:
            raise ConfigError(
                f"{path}: row {line}, column 't_s': {t[i]:.9g} after {t[i - 1]:.9g}; times must increase strictly"
            )
        for j, (name, v) in enumerate(zip(COUNTS_COLUMNS[1:], raw[1:])):
            try:
                c[i, j] = int(v)
                continue
            except ValueError:
                pass
            try:
                f = float(v)
            except ValueError:
                raise ConfigError(f"{path}: row {line}, column {name!r}: not a number: {v!r}") from None
            if not math.isfinite(f) or f != math.floor(f) or abs(f) >= 2**62:
                raise ConfigError(f"{path}: row {line}, column {name!r}: {v!r} is not a whole number of counts")
            c[i, j] = int(f)
    return CountModel(t, c)


def simulate_counts(spec: IncrementalSpec, R_stator_from_rotor: np.ndarray, t_s: np.ndarray) -> CountModel:
    """Kinematic count model: surface displacement of each sensor between consecutive sensor
    frames (v_k = w x r_k, seen in the sensor frame), times counts per mm, output as integers
    with the fractional remainder carried to the next frame, as a real sensor does.

    ``R_stator_from_rotor``/``t_s`` must be sampled at the sensor frame rate.  The displacement
    of a frame is computed exactly from the relative rotation (p_next - p_prev of the rotor
    point under the sensor), not from a linearised velocity.
    """
    P = cv.R_PAPER_FROM_PATENT
    Rp = P @ np.asarray(R_stator_from_rotor) @ P.T
    R = spec.radius_mm
    th = np.deg2rad(spec.theta_deg)
    r1 = np.array([0.0, 0.0, R])
    r2 = np.array([-R * np.sin(th), spec.axis_offset_mm, R * np.cos(th)])
    r2 *= R / np.linalg.norm(r2)
    ex = [np.array([1.0, 0, 0]), np.array([np.cos(th), 0.0, np.sin(th)])]
    ey = np.array([0.0, 1.0, 0.0])
    rel = Rp[1:] @ np.swapaxes(Rp[:-1], -1, -2)  # stator-frame motion of one frame
    out = []
    for k, r in enumerate((r1, r2)):
        d = rel @ r - r  # (n-1, 3) surface displacement, mm
        out += [d @ ex[k], d @ ey]
    disp = np.stack(out, axis=1) * spec.counts_per_mm  # (n-1, 4) counts, real
    acc = np.cumsum(disp, axis=0)
    whole = np.floor(acc + 0.5)  # carry the remainder
    counts = np.diff(np.vstack([np.zeros((1, 4)), whole]), axis=0).astype(np.int64)
    return CountModel(np.asarray(t_s)[1:], counts)


@dataclass(frozen=True)
class IncrementalResult:
    """Orientations recovered from counts, one per computer cycle (angles in rad)."""

    t_s: np.ndarray  # (m,) end of each computer cycle
    phi: np.ndarray  # (m, 3) (phi_X, phi_Y, phi_z), rad
    alpha: np.ndarray  # (m,)
    gamma: np.ndarray  # (m,)
    R_paper: np.ndarray  # (m, 3, 3) orientation in the paper's frame

    def R_stator_from_rotor(self) -> np.ndarray:
        """Patent-frame (internal) rotations."""
        P = cv.R_PAPER_FROM_PATENT
        return P.T @ self.R_paper @ P


def cycle_frames(spec: IncrementalSpec) -> int:
    """Sensor frames summed per computer cycle: round(cycle_s * frame_rate_hz), at least 1.

    With Table 1 (4.3538 ms at 1,500 fps) that is 7 frames, so a simulated cycle lasts
    4.667 ms (214 cycles per second), not 4.3538 ms: the counts of a cycle are whole frames.
    """
    return max(1, int(round(spec.cycle_s * spec.frame_rate_hz)))


def integrate_counts(
    spec: IncrementalSpec,
    counts: CountModel,
    phi0=(0.0, 0.0, 0.0),
    rng: np.random.Generator | None = None,
    mode: str = "so3",
) -> IncrementalResult:
    """Recover the orientation by summing counts over each computer cycle (adding the spec's
    readout noise), inverting with eq. 11 at the current shaft (alpha, gamma), and updating.

    Parameters
    ----------
    spec : IncrementalSpec
        The prototype; ``missed_count_low/high`` add uniform noise (counts) to every readout
        of every cycle.
    counts : CountModel
        Counts per sensor frame; :func:`cycle_frames` frames make one cycle.
    phi0 : (3,) float, rad
        Start (phi_X, phi_Y, phi_z).
    rng : numpy Generator, optional
        Source of the readout noise (default: seeded from ``spec.seed``).
    mode : {"so3", "paper"}
        ``so3`` (default): the rotation is integrated on SO(3),
        R <- exp(d_phi_X X + d_phi_Y Y + d_phi_z z) R with z the current shaft (eq. 4, first
        order within a cycle); phi is then read from R.  ``paper``: the paper's integration (sec. 3.2):
        phi += d_phi, the shaft from eq. 10 and 13, the orientation from (phi_X, phi_Y, phi_z)
        as in :func:`cv.matrix_from_paper_angles`.  This treats the integrated angles as
        coordinates, which holds for one axis at a time from rest but not for combined motion,
        where the sum depends on the path and drifts even with perfect counts (measured:
        ``gridvision incremental paper``, report section "combined motion").

    Returns
    -------
    IncrementalResult
        One orientation per complete cycle (m = frames // cycle_frames).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(map(repr, MODES))}, got {mode!r}")
    from ..core.conventions import exp_so3

    rng = np.random.default_rng(spec.seed) if rng is None else rng
    t = counts.t_s
    per_cycle = cycle_frames(spec)
    n = len(t) // per_cycle
    c = counts.counts[: n * per_cycle].reshape(n, per_cycle, 4).sum(axis=1).astype(float)
    if spec.missed_count_low != 0 or spec.missed_count_high != 0:
        c += rng.uniform(spec.missed_count_low, spec.missed_count_high, size=c.shape)
    d = c / spec.counts_per_mm  # mm: x1, y1, x2, y2
    th = np.deg2rad(spec.theta_deg)
    phi = np.array(phi0, float)
    Rp = cv.R_PAPER_FROM_PATENT @ cv.matrix_from_paper_angles(*phi) @ cv.R_PAPER_FROM_PATENT.T
    out = np.empty((n, 3))
    al, ga = np.empty(n), np.empty(n)
    Rs = np.empty((n, 3, 3))
    a, g = shaft_angles(phi[0], phi[1])
    X, Y = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    for i in range(n):
        dphi = inverse((d[i, 0], d[i, 1], d[i, 3]), g, a, th, spec.radius_mm)
        if mode == "paper":
            phi = phi + dphi
            a, g = shaft_angles(phi[0], phi[1])
        else:
            z = Rp[:, 2]
            Rp = exp_so3(dphi[0] * X + dphi[1] * Y + dphi[2] * z) @ Rp
            z = Rp[:, 2]
            g = float(np.arccos(np.clip(z[2], -1, 1)))
            a = float(np.arctan2(z[1], z[0])) if np.hypot(z[0], z[1]) > 1e-12 else 0.0
        out[i], al[i], ga[i] = phi, a, g
        Rs[i] = Rp
    P = cv.R_PAPER_FROM_PATENT
    if mode == "paper":
        Rs = P @ cv.matrix_from_paper_angles(out[:, 0], out[:, 1], out[:, 2]) @ P.T
    else:
        out = cv.paper_angles_from_matrix(P.T @ Rs @ P)[:, :3]
    return IncrementalResult(t[per_cycle - 1 :: per_cycle][:n], out, al, ga, Rs)
