"""Motions: sequences of timed orientations R_stator_from_rotor (patent stator frame).

Built-in kinds: the paper's six Table 2 motion types as step sequences, constant-rate
rotations, random orientations inside a shaft cone with full spin, and a user CSV resampled by
slerp.  A trajectory file is TOML (``[trajectory] kind = ...``) or a CSV; see
``docs/params.md`` for the fields and ``docs/schema.md`` for the CSV columns.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..core import conventions as cv
from ..core.config import ConfigError, check_quaternions, from_mapping, load_toml, param, read_text_file

__all__ = [
    "truth_velocity",
    "Trajectory",
    "TrajectorySpec",
    "table2_rows",
    "table2",
    "constant_rate",
    "random_cone",
    "from_csv",
    "load_trajectory",
    "TABLE2_GROUPS",
    "CSV_CONVENTIONS",
    "matrix_from_columns",
    "read_csv_rows",
    "BUILTIN",
    "DEMO_FRAME_RATE_HZ",
]

TABLE2_GROUPS = ("X", "Y", "XY", "z", "Yz", "XYz")


@dataclass(frozen=True)
class Trajectory:
    """Timed orientations.

    Attributes
    ----------
    t_s : (n,) float, seconds, strictly increasing
    R_stator_from_rotor : (n, 3, 3) float
    label : (n,) str, optional step labels (e.g. ``"XY,3"``) for reports
    """

    t_s: np.ndarray
    R_stator_from_rotor: np.ndarray
    label: tuple[str, ...] = ()

    def __post_init__(self):
        t = np.asarray(self.t_s, float)
        R = np.asarray(self.R_stator_from_rotor, float)
        if R.ndim == 3 and R.shape[1:] == (3, 3) and not np.all(np.isfinite(R)):
            i = int(np.argmin(np.isfinite(R).reshape(len(R), -1).all(axis=1)))
            raise ValueError(f"trajectory: frame {i}: orientation is not finite")
        R = cv.as_rotation_matrix(R, "trajectory orientations")
        if t.ndim != 1 or R.shape != (len(t), 3, 3):
            raise ValueError(f"trajectory: {len(t)} times but orientations of shape {R.shape}")
        if len(t) == 0:
            raise ValueError("trajectory: no frames")
        if not np.all(np.isfinite(t)):
            i = int(np.argmin(np.isfinite(t)))
            raise ValueError(f"trajectory: frame {i}: time {t[i]:g} is not finite")
        if np.any(np.diff(t) <= 0):
            i = int(np.argmax(np.diff(t) <= 0)) + 1
            raise ValueError(
                f"trajectory: frame {i}: time {t[i]:.9g} s after {t[i - 1]:.9g} s; times must increase strictly"
            )
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "R_stator_from_rotor", R)

    def __len__(self) -> int:
        return len(self.t_s)

    def exposure_poses(self, i: int, exposure_s: float, n: int) -> np.ndarray:
        """``(n, 3, 3)`` poses spread over [t_i - exposure/2, t_i + exposure/2] (slerp, clamped
        to the trajectory's span); ``(1, 3, 3)`` when exposure is 0 or n is 1."""
        if exposure_s <= 0 or n <= 1 or len(self) < 2:
            return self.R_stator_from_rotor[i][None]
        ts = self.t_s[i] + np.linspace(-0.5, 0.5, n) * exposure_s
        ts = np.clip(ts, self.t_s[0], self.t_s[-1])
        slerp = Slerp(self.t_s, Rotation.from_matrix(self.R_stator_from_rotor))
        return slerp(ts).as_matrix()

    def max_rate_deg_s(self) -> float:
        """Largest angular rate between consecutive frames (deg/s); 0 for one frame."""
        if len(self) < 2:
            return 0.0
        ang = cv.angle_between_rotations(self.R_stator_from_rotor[:-1], self.R_stator_from_rotor[1:])
        return float(np.rad2deg(np.max(ang / np.diff(self.t_s))))


def _frame_count(duration_s: float, frame_rate_hz: float, what: str) -> int:
    """Frames of ``duration_s`` at ``frame_rate_hz`` (both ends included), refused before any
    allocation when they would not fit in memory."""
    if not (np.isfinite(duration_s) and np.isfinite(frame_rate_hz)) or frame_rate_hz <= 0 or duration_s < 0:
        raise ValueError(
            f"{what}: duration {float(duration_s):g} s at {float(frame_rate_hz):g} Hz: need a finite "
            f"duration >= 0 and a frame rate > 0"
        )
    n = int(np.floor(duration_s * frame_rate_hz + 1e-9)) + 1
    _check_frames(n, f"{what}: {duration_s:g} s at {frame_rate_hz:g} Hz ({n} frames)")
    return n


def _check_frames(n: int, what: str) -> None:
    from ..core.resources import TRAJECTORY_BYTES_PER_FRAME, check_memory

    check_memory(float(n) * TRAJECTORY_BYTES_PER_FRAME, what)


def _resample(
    t_knots: np.ndarray,
    R_knots: np.ndarray,
    frame_rate_hz: float,
    labels_knots: list[str] | None = None,
    ease: bool = False,
) -> Trajectory:
    """Slerp the knots at a frame rate.  With ``ease`` each segment is traversed with a cosine
    velocity profile, f' = (1 - cos(pi f)) / 2, so the rotation starts and stops without a jump
    in angular velocity (as a stepper-driven wrist does); otherwise at constant rate."""
    n = _frame_count((t_knots[-1] - t_knots[0]), frame_rate_hz, "resampled trajectory")
    t = t_knots[0] + np.arange(n) / frame_rate_hz
    t_eval = t
    if ease and len(t_knots) > 1:
        i = np.clip(np.searchsorted(t_knots, t, side="right") - 1, 0, len(t_knots) - 2)
        f = (t - t_knots[i]) / (t_knots[i + 1] - t_knots[i])
        t_eval = t_knots[i] + 0.5 * (1.0 - np.cos(np.pi * np.clip(f, 0.0, 1.0))) * (t_knots[i + 1] - t_knots[i])
    R = Slerp(t_knots, Rotation.from_matrix(R_knots))(t_eval).as_matrix()
    labels: tuple[str, ...] = ()
    if labels_knots:
        idx = np.searchsorted(t_knots, t + 1e-12, side="right") - 1
        labels = tuple(labels_knots[i] for i in idx)
    return Trajectory(t, R, labels)


# --------------------------------------------------------------------------- the paper's Table 2


def table2_rows() -> list[dict]:
    """Rows of the paper's Table 2 (shipped as ``gridvision/data/paper_table2.csv``)."""
    text = resources.files("gridvision").joinpath("data", "paper_table2.csv").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#"))
    rows = []
    for r in csv.DictReader(io.StringIO(body)):
        rows.append(
            {
                "group": r["group"],
                "step": int(r["step"]),
                **{k: float(r[k]) for k in r if k.startswith(("spec_", "meas_"))},
            }
        )
    return rows


def table2(
    groups: tuple[str, ...] = TABLE2_GROUPS,
    frame_rate_hz: float = 30.0,
    dwell_s: float = 0.5,
    transition_s: float = 1.0,
) -> Trajectory:
    """The paper's six motion types as step sequences (Lee & Zhou 2003, Table 2).

    Each group starts at alpha = gamma = 0, moves to each specified (phi_X, phi_Y, phi_z) in
    ``transition_s`` (slerp with a cosine velocity profile: no jump in angular velocity) and
    dwells ``dwell_s`` there; groups follow one another, each
    returning to rest first.  Labels are ``"GROUP,STEP"`` during the dwell of that step and
    ``"moving"`` between steps.
    """
    rows = table2_rows()
    bad = [g for g in groups if g not in TABLE2_GROUPS]
    if bad:
        raise ValueError(f"unknown Table 2 group {bad[0]!r} (groups: {', '.join(TABLE2_GROUPS)})")
    t, Rs, labels = [], [], []
    now = 0.0
    for g in groups:
        for r in (r for r in rows if r["group"] == g):
            R = cv.matrix_from_paper_angles(
                *np.deg2rad([r["spec_phi_x_deg"], r["spec_phi_y_deg"], r["spec_phi_z_deg"]])
            )
            if t:
                now += transition_s
            t.append(now)
            Rs.append(R)
            labels.append(f"{g},{r['step']}")
            now += dwell_s
            t.append(now)
            Rs.append(R)
            labels.append("moving")
    return _resample(np.array(t), np.array(Rs), frame_rate_hz, labels, ease=True)


def constant_rate(
    axis_stator: tuple[float, float, float] = (1.0, 0.0, 0.0),
    rate_deg_s: float = 30.0,
    duration_s: float = 2.0,
    frame_rate_hz: float = 30.0,
    start: np.ndarray | None = None,
    ramp_s: float = 0.0,
) -> Trajectory:
    """Rotation at a constant rate about a fixed stator axis, starting from ``start``.

    With ``ramp_s`` > 0 the rate rises from 0 with a cosine profile over the first ``ramp_s``
    seconds (omega = rate (1 - cos(pi t / ramp)) / 2), as a real rotor spins up.
    """
    axis = np.asarray(axis_stator, float)
    if np.linalg.norm(axis) < 1e-12:
        raise ValueError("constant_rate: axis must not be zero")
    axis = axis / np.linalg.norm(axis)
    n = _frame_count(duration_s, frame_rate_hz, "constant_rate trajectory")
    t = np.arange(n) / frame_rate_hz
    if ramp_s > 0:
        tr = np.minimum(t, ramp_s)
        ang_t = 0.5 * (tr - ramp_s / np.pi * np.sin(np.pi * tr / ramp_s)) + np.maximum(t - ramp_s, 0.0)
    else:
        ang_t = t
    R0 = np.eye(3) if start is None else cv.as_rotation_matrix(start, "start")
    Rs = cv.matrix_from_rotvec(axis[None] * np.deg2rad(rate_deg_s) * ang_t[:, None]) @ R0
    return Trajectory(t, Rs)


def random_cone(
    count: int,
    max_inclination_deg: float = 45.0,
    frame_rate_hz: float = 30.0,
    rng: np.random.Generator | None = None,
    seed: int = 0,
) -> Trajectory:
    """Independent random orientations: shaft uniform over the cap within the cone about +X,
    spin uniform in [0, 360) deg."""
    if count < 1:
        raise ValueError(f"random_cone: count must be >= 1, got {count}")
    _check_frames(int(count), f"random_cone trajectory of {count} orientations")
    rng = np.random.default_rng(seed) if rng is None else rng
    c = rng.uniform(np.cos(np.deg2rad(max_inclination_deg)), 1.0, count)
    az = rng.uniform(0, 2 * np.pi, count)
    s = np.sqrt(1 - c**2)
    u = np.stack([c, s * np.cos(az), s * np.sin(az)], axis=1)
    spin = rng.uniform(-np.pi, np.pi, count)
    A, Phi, Theta = (np.arccos(np.clip(u[:, k], -1, 1)) for k in range(3))
    R = cv.matrix_from_patent_angles(A, Phi, Theta, spin)
    return Trajectory(np.arange(count) / frame_rate_hz, R)


# --------------------------------------------------------------------------- user CSV

CSV_CONVENTIONS = {
    "quaternion": ("qw", "qx", "qy", "qz"),
    "rotvec": ("rx_deg", "ry_deg", "rz_deg"),
    "patent": ("A_deg", "Phi_deg", "Theta_deg", "spin_deg"),
    "paper": ("phi_x_deg", "phi_y_deg", "phi_z_deg"),
    "euler": ("roll_deg", "pitch_deg", "yaw_deg"),
}


def matrix_from_columns(
    convention: str, values: np.ndarray, where_row=lambda i: f"row {i}", where: str = "orientations"
) -> np.ndarray:
    """``(n, 3, 3)`` R_stator_from_rotor from one convention's CSV columns (``values`` ``(n, k)``
    in the order of ``CSV_CONVENTIONS[convention]``: quaternion w, x, y, z; rotation vector,
    deg; the patent's A, Phi, Theta, spin, deg (patent eq. 1-2); the paper's phi_X, phi_Y,
    phi_z, deg (Lee & Zhou eq. 10); Euler roll, pitch, yaw, deg, as R = Rz(yaw) Ry(pitch) Rx(roll),
    the aerospace Z-Y-X sequence).  A zero quaternion or one more than
    ``QUAT_NORM_TOLERANCE`` from unit norm is a :class:`ConfigError` naming ``where_row(i)``
    (nearer ones are normalised); any other refusal names ``where``."""
    a = np.asarray(values, float)
    try:
        if convention == "quaternion":
            check_quaternions(a, where_row)
            return cv.matrix_from_quat_wxyz(a)
        if convention == "rotvec":
            return cv.matrix_from_rotvec(np.deg2rad(a))
        r = np.deg2rad(a)
        if convention == "patent":
            return cv.matrix_from_patent_angles(r[:, 0], r[:, 1], r[:, 2], r[:, 3])
        if convention == "paper":
            return cv.matrix_from_paper_angles(r[:, 0], r[:, 1], r[:, 2])
        if convention == "euler":
            from scipy.spatial.transform import Rotation

            # yaw about Z, then pitch about the new Y, then roll about the newest X (aerospace ZYX):
            # R_stator_from_rotor = Rz(yaw) Ry(pitch) Rx(roll)
            return Rotation.from_euler("ZYX", r[:, ::-1]).as_matrix()
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    raise ValueError(f"unknown orientation convention {convention!r} (conventions: {', '.join(CSV_CONVENTIONS)})")


def read_csv_rows(path: Path, what: str) -> tuple[list[str], list[list[str]], list[int]]:
    """(header, rows, line number of each row) of a CSV of orientations; blank lines and lines
    starting with ``#`` are skipped.  An empty file, no data rows or a repeated column is a
    :class:`ConfigError` naming the file (and the header's line)."""
    text = read_text_file(path, what)
    numbered = [
        (k + 1, line) for k, line in enumerate(text.splitlines()) if line.strip() and not line.lstrip().startswith("#")
    ]
    if not numbered:
        raise ConfigError(f"{path}: empty {what} (expected a header line, then one row per orientation)")
    records = list(csv.reader(line for _, line in numbered))
    header, body = [h.strip() for h in records[0]], records[1:]
    if not body:
        raise ConfigError(f"{path}: no data rows")
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise ConfigError(f"{path}: row {numbered[0][0]}: column {dup[0]!r} appears twice")
    return header, body, [k for k, _ in numbered][1:]


def from_csv(path: str | Path, frame_rate_hz: float | None = None) -> Trajectory:
    """Read ``t_s`` plus one convention's columns (see ``CSV_CONVENTIONS``), resample by slerp.

    With ``frame_rate_hz`` None the rows are used as they are.  Lines starting with ``#`` and
    blank lines are skipped.  Errors name the file, the line and the column: a row with more or
    fewer fields than the header, a value that is not a finite number, times that do not
    increase strictly, a zero quaternion or one whose norm is more than 5 % from 1
    (``QUAT_NORM_TOLERANCE``; nearer ones are normalised).
    """
    path = Path(path)
    header, body, linenos = read_csv_rows(path, "trajectory CSV")
    cols = set(header)
    if "t_s" not in cols:
        raise ConfigError(f"{path}: missing column 't_s' (columns: {', '.join(header)})")
    found = [name for name, c in CSV_CONVENTIONS.items() if set(c) <= cols]
    if len(found) != 1:
        want = "; ".join(f"{k}: {', '.join(v)}" for k, v in CSV_CONVENTIONS.items())
        raise ConfigError(f"{path}: need exactly one set of orientation columns ({want}); found {found or 'none'}")
    names = ("t_s",) + CSV_CONVENTIONS[found[0]]
    idx = [header.index(c) for c in names]
    _check_frames(len(body), f"{path}: {len(body)} rows")
    vals = np.empty((len(body), len(names)))
    for i, (line, rec) in enumerate(zip(linenos, body)):
        if len(rec) != len(header):
            raise ConfigError(
                f"{path}: row {line}: {len(rec)} fields, the header has {len(header)} ({', '.join(header)})"
            )
        for j, (c, k) in enumerate(zip(names, idx)):
            try:
                vals[i, j] = float(rec[k])
            except ValueError:
                raise ConfigError(f"{path}: row {line}, column {c!r}: not a number: {rec[k]!r}") from None
            if not np.isfinite(vals[i, j]):
                raise ConfigError(f"{path}: row {line}, column {c!r}: {rec[k].strip()!r} is not a finite number")
    t, a = vals[:, 0], vals[:, 1:]
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise ConfigError(
            f"{path}: row {linenos[i]}: t_s = {t[i]:.9g} after {t[i - 1]:.9g}; t_s must increase strictly"
        )
    R = matrix_from_columns(found[0], a, lambda i: f"{path}: row {linenos[i]}", str(path))
    if frame_rate_hz is None or len(t) == 1:
        return Trajectory(t, R)
    return _resample(t, R, frame_rate_hz)


# --------------------------------------------------------------------------- trajectory files


@dataclass(frozen=True)
class TrajectorySpec:
    """A motion described in a TOML file's ``[trajectory]`` table."""

    kind: str = param(
        "table2",
        choices=("table2", "constant_rate", "random_cone", "hand", "csv"),
        doc="which motion; hand: a ball turned by hand (smooth random tilts and spin, the calibration recording)",
    )
    frame_rate_hz: float = param(30.0, unit="Hz", range=(0.001, 1e6), doc="frame rate")
    groups: tuple[str, ...] = param(TABLE2_GROUPS, doc="table2: groups to run, in order")
    dwell_s: float = param(0.5, unit="s", range=(0.0, 1e4), doc="table2: time held at each step")
    transition_s: float = param(1.0, unit="s", range=(0.001, 1e4), doc="table2: time to move between steps")
    axis: tuple[float, float, float] = param((1.0, 0.0, 0.0), doc="constant_rate: stator-frame rotation axis")
    rate_deg_s: float = param(30.0, unit="deg/s", range=(-1e6, 1e6), doc="constant_rate: rate")
    duration_s: float = param(2.0, unit="s", range=(0.0, 1e5), doc="constant_rate, hand: duration")
    count: int = param(100, range=(1, 10_000_000), doc="random_cone: number of orientations")
    max_inclination_deg: float = param(
        45.0, unit="deg", range=(0.0, 180.0), doc="random_cone: half-angle of the shaft cone about +X"
    )
    seed: int = param(0, range=(0, None), doc="random_cone, hand: seed")
    tilt_deg: float = param(
        30.0,
        unit="deg",
        range=(0.0, 90.0),
        doc="hand: the largest tilt of the shaft about Y and about Z (paper angles)",
    )
    spin_deg: float = param(90.0, unit="deg", range=(0.0, 360.0), doc="hand: the largest spin about the shaft")
    path: str = param("", doc="csv: file of t_s + orientations, relative to the TOML file")

    def build(self, base_dir: Path | None = None) -> Trajectory:
        """The trajectory this spec describes (a CSV path is taken relative to ``base_dir``)."""
        if self.kind == "table2":
            return table2(self.groups, self.frame_rate_hz, self.dwell_s, self.transition_s)
        if self.kind == "constant_rate":
            return constant_rate(self.axis, self.rate_deg_s, self.duration_s, self.frame_rate_hz)
        if self.kind == "random_cone":
            return random_cone(self.count, self.max_inclination_deg, self.frame_rate_hz, seed=self.seed)
        if self.kind == "hand":
            return wander(self.duration_s, self.frame_rate_hz, self.tilt_deg, self.spin_deg, self.seed)
        if not self.path:
            raise ConfigError("trajectory kind 'csv' needs a path")
        p = Path(self.path)
        return from_csv(p if p.is_absolute() or base_dir is None else base_dir / p, self.frame_rate_hz)


#: frame rate of the ``demo`` motion (Hz): fast enough that continuity keeps a plain grid's identity
#: under the default rig's rated motion (360 deg/s, 1000 deg/s^2): with the velocity known, the
#: rated acceleration moves the pose off its prediction by at most 1.25 x 1000 x (1/30)^2 = 1.4 deg
#: a frame, well under the 5 deg grid period (at the former 4 fps it was 78 deg: nothing could be
#: tracked)
DEMO_FRAME_RATE_HZ = 30.0

BUILTIN = {
    # the paper's Table 2 motion XY (moves of up to 28 deg, 0.45 s each, cosine-eased: under 100 deg/s
    # and 700 deg/s^2, within the default rig's ratings; 0.1 s held at each step): 70 frames at 30 fps
    "demo": TrajectorySpec(
        kind="table2", groups=("XY",), frame_rate_hz=DEMO_FRAME_RATE_HZ, dwell_s=0.1, transition_s=0.45
    ),
    "table2": TrajectorySpec(kind="table2"),
    "random-cone": TrajectorySpec(kind="random_cone", count=100),
    "spin": TrajectorySpec(kind="constant_rate", axis=(1.0, 0.0, 0.0), rate_deg_s=90.0, duration_s=4.0),
    # a calibration recording: the ball turned by hand for 6 s, 300 frames, from the rest pose
    "hand": TrajectorySpec(kind="hand", frame_rate_hz=50.0, duration_s=6.0, seed=3),
}


def load_trajectory(spec: str | Path) -> Trajectory:
    """A trajectory from a built-in name (``demo``, ``table2``, ``random-cone``, ``spin``, ``hand``), a
    TOML file with a ``[trajectory]`` table, or a CSV file."""
    s = str(spec)
    if s in BUILTIN:
        return BUILTIN[s].build()
    path = Path(s)
    if path.suffix.lower() == ".csv":
        return from_csv(path, None)
    if path.suffix.lower() != ".toml":
        raise ConfigError(f"{path}: a trajectory is a built-in name ({', '.join(BUILTIN)}), a .toml or a .csv file")
    data = load_toml(path)
    extra = sorted(set(data) - {"trajectory"})
    if extra or "trajectory" not in data:
        raise ConfigError(f"{path}: expected one [trajectory] table" + (f", found [{extra[0]}]" if extra else ""))
    tspec = from_mapping(TrajectorySpec, data["trajectory"], str(path), "trajectory")
    try:
        return tspec.build(path.parent)
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{path}: {exc}") from None


def resample(traj: Trajectory, frame_rate_hz: float) -> Trajectory:
    """The same motion at another frame rate (slerp between its samples)."""
    if len(traj) < 2:
        return traj
    return _resample(traj.t_s, traj.R_stator_from_rotor, frame_rate_hz)


def wander(
    duration_s: float = 60.0,
    frame_rate_hz: float = 1500.0,
    tilt_deg: float = 20.0,
    spin_deg: float = 60.0,
    seed: int = 0,
) -> Trajectory:
    """A smooth, long wrist motion for drift studies: phi_X, phi_Y and phi_z (paper angles)
    each a sum of three sinusoids of random phase at 0.05 .. 0.4 Hz, tilts within
    +-``tilt_deg`` and spin within +-``spin_deg``."""
    rng = np.random.default_rng(seed)
    n = _frame_count(duration_s, frame_rate_hz, "wander trajectory")
    t = np.arange(n) / frame_rate_hz
    ang = []
    for amp in (tilt_deg, tilt_deg, spin_deg):
        f = rng.uniform(0.05, 0.4, 3)
        ph = rng.uniform(0, 2 * np.pi, 3)
        a = np.sum(np.sin(2 * np.pi * f[:, None] * t[None] + ph[:, None]), axis=0) / 3.0
        ang.append(np.deg2rad(amp) * (a - a[0]))
    return Trajectory(t, cv.matrix_from_paper_angles(*ang))


def truth_velocity(R_stator_from_rotor: np.ndarray, t_s: np.ndarray) -> np.ndarray | None:
    """Angular velocity (rad/s, stator frame) at the first of a sequence of poses ``(n, 3, 3)``
    at times ``(n,)``: what a start from the truth knows besides the pose; None when unknown."""
    from ..core.conventions import angular_velocity_rad_s

    if len(t_s) < 2 or not t_s[1] > t_s[0]:
        return None
    return angular_velocity_rad_s(R_stator_from_rotor[0], R_stator_from_rotor[1], t_s[1] - t_s[0])
