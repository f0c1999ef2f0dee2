"""Design-space sweeps (library API of ``gridvision sweep``): rig parameters over a grid or a
random sample, every point through bench cases on a cluster (:mod:`gridvision.tools.cluster`),
results in Parquet, a report with the Pareto front of accuracy, lock speed and readout frame rate.

The study is a hand-written TOML file (README "Design sweeps")::

    [sweep]
    name = "spacing-lens"
    rig = "patent-dual"              # base rig: a preset or a rig TOML (relative to this file)
    mode = "grid"                    # grid: every combination; random: `samples` points
    suites = ["accuracy", "lock"]

    [parameters]
    "grid.d_alpha_deg,grid.d_beta_deg" = [2.5, 5.0, 10.0]     # one value into both keys
    "sensor.focal_length_mm" = { min = 6.0, max = 12.0, steps = 4 }
    "rig.rated_speed_deg_s" = [360.0, 1440.0]

A parameter path names a field of the rig file: ``rig.KEY`` (the ``[rig]`` table),
``grid.KEY``, ``grid.coding.KEY``, ``illumination.KEY``, ``noise.KEY``, ``blur.KEY``,
``render.KEY``, ``sensor.KEY`` (every sensor), ``sensor[i].KEY`` or ``sensor[NAME].KEY`` (one),
or ``recover.window`` / ``recover.solver`` (the recovery settings).  Its values are a list, or
a range ``{min, max, steps, log}`` (grid: ``steps`` values, evenly or, with ``log``,
geometrically spaced; random: uniform, or log-uniform, in [min, max]).  Each value is checked
against the field's type and range (``docs/params.md``) when the file is read; each point's
rig is the base rig with its values put in by ``dataclasses.replace``, so the rig's own
validation runs, and a point it refuses (a view that misses the grid, 360 / d_beta not whole)
is recorded as ``invalid`` with the reason and not run.

Per point (:func:`run_point`), from the suites asked for:

* ``readout_fps`` (always): the slowest sensor's frame rate through the recovery window
  (:func:`gridvision.rig.readout.frame_rate_hz`; quarter window by default), Hz;
* ``accuracy``: the paper's Table 2 ``XYz`` motion (dwell 0.1 s, moves 0.6 s) at
  ``accuracy_fps``, tracked from the truth: RMS, largest and 99th-percentile error of the ok
  frames (deg), the share of frames ok, wrong-ok frames; a point with fewer than
  ``min_ok_fraction`` of these frames ok is kept off the front;
* ``lock``: spins about the (20 deg tilted) shaft at each of ``lock_speeds_deg_s`` in turn,
  ``lock_frames`` frames each at ``readout_fps``, tracked from the truth: the lock speed is
  the fastest speed up to which every frame of every spin was ``ok`` within its protection
  level and within 0.5 deg (deg/s; 0 when the slowest already fails);
* ``bound``: the Cramér-Rao bound of the rig as it is (its own noise and blur) through the
  recovery window, RMS over a few poses (:func:`gridvision.tools.limitbench.rig_bound_deg`), deg: a
  design's physical limit, a fourth objective of the front;
* any bench suite (:data:`gridvision.tools.bench.SUITES`) at its ``--quick`` size (``quick``): its
  pooled RMS error, share ok and wrong-ok count (costly: seconds per point).

Results: one Parquet part per finished point, ``DIR/points/<hash>.parquet``, written
atomically as the point comes back; the hash covers everything the point's result depends
on (its rig as TOML, the recovery settings, the cases), so a rerun -- after an interruption,
or with more values -- skips every point already done.  ``DIR/results.parquet`` gathers the
points of this sweep, ``DIR/report.md`` shows the Pareto front (non-dominated points: lower
RMS error, higher lock speed, higher readout rate) with ``pareto.png``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import re
import time
import typing
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.config import ConfigError, from_mapping, load_toml, param

__all__ = [
    "SweepSpec",
    "Parameter",
    "Point",
    "SweepSummary",
    "load_sweep",
    "apply_parameter",
    "make_point",
    "run_point",
    "pareto_front",
    "run_sweep",
    "read_results",
    "write_report",
    "OBJECTIVES",
    "OWN_SUITES",
    "MAX_POINTS",
    "SWEEP_FORMAT",
]

SWEEP_FORMAT = "gridvision-sweep-1"
#: the sweep's own cases (besides the bench's suites)
OWN_SUITES = ("accuracy", "lock", "bound")
#: the Pareto front's objectives: (column, "min" | "max", label)
OBJECTIVES = (
    ("rms_deg", "min", "RMS error (deg)"),
    ("lock_speed_deg_s", "max", "lock speed (deg/s)"),
    ("readout_fps", "max", "readout frame rate (Hz)"),
    ("bound_deg", "min", "Cramér-Rao bound (deg)"),
)
#: the most points one sweep may have (the driver keeps each point's values, ~100 bytes)
MAX_POINTS = 100_000
_MARKER = "sweep.json"
_RANGE_KEYS = {"min", "max", "steps", "log"}
_SECTIONS = ("rig", "grid", "illumination", "noise", "blur", "render", "sensor", "recover")


@dataclass(frozen=True)
class Parameter:
    """One swept parameter: the key as written (one path, or several joined by commas that
    take the same value), its paths, and a list of values or a range [lo, hi] (``steps``
    values on a grid, ``log`` for geometric spacing / log-uniform sampling)."""

    key: str
    paths: tuple[str, ...]
    values: tuple = ()
    lo: float | None = None
    hi: float | None = None
    steps: int | None = None
    log: bool = False
    kind: type = float

    def grid_values(self) -> tuple:
        """The values a grid takes: the list, or ``steps`` values spanning the range."""
        if self.values:
            return self.values
        v = np.geomspace(self.lo, self.hi, self.steps) if self.log else np.linspace(self.lo, self.hi, self.steps)
        return tuple(self._cast(x) for x in v)

    def sample(self, rng: np.random.Generator):
        """One random value: a list's element, a range's grid value (with ``steps``), or a
        uniform (log-uniform) draw in [lo, hi]."""
        if self.values or self.steps:
            vals = self.grid_values()
            return vals[int(rng.integers(len(vals)))]
        if self.log:
            return self._cast(math.exp(rng.uniform(math.log(self.lo), math.log(self.hi))))
        return self._cast(rng.uniform(self.lo, self.hi))

    def _cast(self, x):
        return int(round(float(x))) if self.kind is int else float(x)


@dataclass(frozen=True)
class Point:
    """One design point: its number in the sweep, its values ((key, value) per parameter),
    the reason it is invalid (``""`` when its rig was built) and its hash (16 hex digits)."""

    index: int
    values: tuple
    invalid: str
    hash: str


@dataclass(frozen=True)
class SweepSpec:
    """A sweep file's ``[sweep]`` table (and its ``[parameters]``, in :attr:`parameters`)."""

    name: str = param("sweep", doc="name of the study, written into the report")
    rig: str = param("patent-dual", doc="base rig: a preset or a rig TOML file (relative to the sweep file)")
    noisy: bool = param(
        True,
        doc="give the base rig a realistic sensor (2 DN read noise, 0.7 px defocus) before the parameters are put in",
    )
    mode: str = param(
        "grid", choices=("grid", "random"), doc="grid: every combination of the values; random: `samples` points drawn"
    )
    samples: int = param(0, range=(0, MAX_POINTS), doc="random: points drawn")
    seed: int = param(1, range=(0, None), doc="random: seed of the draw")
    suites: tuple[str, ...] = param(
        ("accuracy", "lock"),
        doc="cases per point: accuracy, lock, bound (the Cramér-Rao bound, gridvision.limit), and bench suites",
    )
    window: str = param(
        "quarter",
        choices=("quarter", "full"),
        doc="recovery window (so the readout frame rate); a parameter recover.window overrides",
    )
    solver: str = param("lsq", choices=("lsq", "patent"), doc="pose solver")
    accuracy_fps: float = param(
        30.0, unit="Hz", range=(1.0, 10000.0), doc="frame rate of the accuracy case (Table 2 XYz: 67 frames at 30 Hz)"
    )
    accuracy_dwell_s: float = param(0.1, unit="s", range=(0.0, 60.0), doc="accuracy case: rest at each step")
    accuracy_transition_s: float = param(
        0.6,
        unit="s",
        range=(0.05, 60.0),
        doc="accuracy case: duration of each move (0.05 / 0.3 halves the frames and doubles the speeds)",
    )
    min_ok_fraction: float = param(
        0.9,
        range=(0.0, 1.0),
        doc="a point is on the Pareto front only when at least this share of its "
        "accuracy frames is ok (an RMS over a few ok frames says little)",
    )
    lock_frames: int = param(12, range=(2, 100000), doc="frames of each spin of the lock case")
    lock_speeds_deg_s: tuple[float, ...] = param(
        (180.0, 360.0, 720.0, 1440.0, 2880.0, 5760.0),
        unit="deg/s",
        range=(0.0, 1e6),
        doc="spin speeds of the lock case, tried in increasing order until one loses lock",
    )
    quick: bool = param(True, doc="bench suites at their --quick size")
    parameters: tuple = ()
    source: str = ""

    def __post_init__(self):
        from .bench import SUITES

        if not self.suites:
            raise ValueError("suites: give at least one (accuracy, lock or a bench suite)")
        for s in self.suites:
            if s not in OWN_SUITES and s not in SUITES:
                raise ValueError(f"suites: unknown suite {s!r} (accuracy, lock, {', '.join(SUITES)})")
        if len(set(self.suites)) != len(self.suites):
            raise ValueError("suites: a suite is named twice")
        if self.mode == "random" and self.samples < 1:
            raise ValueError("mode = 'random' needs samples >= 1")
        if self.mode == "grid" and self.samples:
            raise ValueError("samples is for mode = 'random' (a grid runs every combination)")
        if not self.lock_speeds_deg_s and "lock" in self.suites:
            raise ValueError("lock_speeds_deg_s: the lock case needs at least one speed")
        if self.point_count() > MAX_POINTS:
            raise ValueError(
                f"{self.point_count():,} points: more than {MAX_POINTS:,} (fewer values, or mode = "
                f"'random' with samples)"
            )

    def point_count(self) -> int:
        """Points of the sweep (grid: the product of the value counts; random: ``samples``)."""
        if self.mode == "random":
            return self.samples
        return math.prod(len(p.grid_values()) for p in self.parameters) if self.parameters else 1

    def combinations(self):
        """Each point's values, ((key, value), ...), in sweep order."""
        keys = [p.key for p in self.parameters]
        if self.mode == "grid":
            for combo in itertools.product(*(p.grid_values() for p in self.parameters)):
                yield tuple(zip(keys, combo))
        else:
            rng = np.random.default_rng(self.seed)
            for _ in range(self.samples):
                yield tuple((p.key, p.sample(rng)) for p in self.parameters)

    def base_rig(self):
        """The base rig (``rig``: a preset, or a file relative to the sweep file), with the
        realistic sensor when ``noisy``."""
        from ..rig.spec import PRESETS, load_rig, with_sensor_noise

        name = self.rig
        if name not in PRESETS and self.source and not Path(name).is_absolute():
            name = str(Path(self.source).parent / name)
        rig = load_rig(name)
        return with_sensor_noise(rig) if self.noisy else rig


# --------------------------------------------------------------------------- parameter paths


def _target(path: str, rig, where: str):
    """(dataclass, field name, sensor indices or None) that ``path`` names; ConfigError otherwise."""
    from ..encoder.tracking import RecoverConfig
    from ..rig.spec import BlurSpec, CodingSpec, GridSpec, IlluminationSpec, NoiseSpec, RenderSpec, Rig, SensorSpec

    m = re.fullmatch(r"(\w+)(?:\[([^\]]+)\])?\.([\w.]+)", path)
    if not m or m.group(1) not in _SECTIONS:
        raise ConfigError(
            f"{where}: {path!r}: expected SECTION.KEY with SECTION one of {', '.join(_SECTIONS)} "
            f"(sensor[i].KEY or sensor[NAME].KEY for one sensor)"
        )
    section, which, key = m.groups()
    if which is not None and section != "sensor":
        raise ConfigError(f"{where}: {path!r}: only sensor takes an index")
    classes = {
        "rig": Rig,
        "illumination": IlluminationSpec,
        "noise": NoiseSpec,
        "blur": BlurSpec,
        "render": RenderSpec,
        "sensor": SensorSpec,
        "recover": RecoverConfig,
        "grid": GridSpec,
    }
    cls = classes[section]
    if section == "grid" and key.startswith("coding."):
        cls, key = CodingSpec, key.removeprefix("coding.")
    if "." in key:
        raise ConfigError(f"{where}: {path!r}: {section} has no table {key.split('.')[0]!r}")
    allowed = {"recover": ("window", "solver")}.get(section)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.metadata or (allowed and f.name in allowed)}
    if section == "rig":
        fields = {
            k: f for k, f in fields.items() if k not in ("grid", "sensors", "illumination", "noise", "blur", "render")
        }
    if key not in fields:
        raise ConfigError(f"{where}: {path!r}: unknown key {key!r} (keys of {section}: {', '.join(sorted(fields))})")
    sensors = None
    if section == "sensor":
        names = [s.name for s in rig.sensors]
        if which is None:
            sensors = tuple(range(len(names)))
        elif which.isdigit():
            if int(which) >= len(names):
                raise ConfigError(f"{where}: {path!r}: the base rig has {len(names)} sensor(s)")
            sensors = (int(which),)
        elif which in names:
            sensors = (names.index(which),)
        else:
            raise ConfigError(f"{where}: {path!r}: no sensor {which!r} (sensors: {', '.join(names)})")
    return cls, key, sensors


def _field_type(cls, key):
    tp = typing.get_type_hints(cls)[key]
    if typing.get_origin(tp) in (typing.Union, __import__("types").UnionType):
        tp = [a for a in typing.get_args(tp) if a is not type(None)][0]
    return tp


def _check_value(cls, key: str, value, where: str):
    """``value`` as field ``key`` of ``cls`` takes it (an int for a float field becomes a
    float; a list for a tuple field a tuple), or ConfigError naming ``where``, the accepted
    type and the range."""
    tp = _field_type(cls, key)
    f = {f.name: f for f in dataclasses.fields(cls)}[key]
    meta = f.metadata or {}
    choices = meta.get("choices")
    if cls.__name__ == "RecoverConfig":  # no field metadata there: its __post_init__'s choices
        choices = {"window": ("quarter", "full"), "solver": ("lsq", "patent")}[key]
    if typing.get_origin(tp) is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list for {key}, got {value!r}")
        inner = typing.get_args(tp)[0]
        return tuple(_scalar(inner, v, meta, choices, f"{where}[{i}]") for i, v in enumerate(value))
    return _scalar(tp, value, meta, choices, where)


def _scalar(tp, value, meta, choices, where):
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
            raise ConfigError(f"{where}: expected a whole number, got {value!r}")
        value = int(value)
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        value = float(value)
    elif tp is str and not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: {value!r} is not one of {', '.join(map(repr, choices))}")
    rng = meta.get("range")
    if rng is not None and isinstance(value, (int, float)) and not isinstance(value, bool):
        lo, hi = rng
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            unit = f" {meta['unit']}" if meta.get("unit") else ""
            raise ConfigError(
                f"{where}: {value!r} is out of range [{'-inf' if lo is None else f'{lo:g}'}, "
                f"{'inf' if hi is None else f'{hi:g}'}]{unit}"
            )
    return value


def apply_parameter(rig, path: str, value, recover: dict | None = None):
    """The rig with ``path`` (a parameter path, module docstring) set to ``value``, built by
    ``dataclasses.replace`` so that every dataclass on the way validates it (ValueError when
    the rig refuses it).  ``recover.*`` paths go into the dict ``recover`` instead (the rig is
    returned unchanged)."""
    cls, key, sensors = _target(path, rig, path)
    value = _check_value(cls, key, value, path)
    section = path.split(".")[0].split("[")[0]
    if section == "recover":
        if recover is not None:
            recover[key] = value
        return rig
    if section == "rig":
        return dataclasses.replace(rig, **{key: value})
    if section == "sensor":
        return dataclasses.replace(
            rig,
            sensors=tuple(
                dataclasses.replace(s, **{key: value}) if i in sensors else s for i, s in enumerate(rig.sensors)
            ),
        )
    sub = getattr(rig, section)
    if cls.__name__ == "CodingSpec":
        sub = dataclasses.replace(sub, coding=dataclasses.replace(sub.coding, **{key: value}))
    else:
        sub = dataclasses.replace(sub, **{key: value})
    return dataclasses.replace(rig, **{section: sub})


def _point_rig(base, values: tuple) -> tuple:
    """(rig, recover settings) of a point; ValueError when a dataclass refuses a value."""
    rig, recover = base, {}
    for key, value in values:
        for path in key.split(","):
            rig = apply_parameter(rig, path, value, recover)
    return rig, recover


# --------------------------------------------------------------------------- loading


def _parameters(data, source: str, base) -> tuple:
    """The ``[parameters]`` table -> (Parameter, ...); keys may be quoted dotted paths or nested
    tables; a value is a list or a range table."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: [parameters] must be a table")
    flat: dict = {}

    def walk(prefix, d):
        for k, v in d.items():
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict) and not (set(v) <= _RANGE_KEYS and v):
                walk(key, v)
            else:
                flat[key] = v

    walk("", data)
    out = []
    for key, v in flat.items():
        where = f"{source}: parameters.{key}"
        paths = tuple(p.strip() for p in key.split(","))
        targets = [_target(p, base, where) for p in paths]
        kinds = {_field_type(cls, k) for cls, k, _ in targets}
        if len(kinds) > 1:
            raise ConfigError(f"{where}: the keys joined by ',' must be of one type")
        kind = kinds.pop()
        kind = tuple if typing.get_origin(kind) is tuple else kind
        if isinstance(v, list):
            if not v:
                raise ConfigError(f"{where}: give at least one value")
            vals = tuple(v)
            for cls, k, _ in targets:
                vals = tuple(_check_value(cls, k, x, f"{where}[{i}]") for i, x in enumerate(vals))
            if len(set(map(repr, vals))) != len(vals):
                raise ConfigError(f"{where}: a value is listed twice")
            out.append(Parameter(key, paths, vals, kind=kind))
        elif isinstance(v, dict):
            if kind not in (int, float):
                raise ConfigError(f"{where}: a range needs a numeric key; give a list of values")
            if "min" not in v or "max" not in v:
                raise ConfigError(f"{where}: a range needs min and max (and steps for mode = 'grid')")
            for cls, k, _ in targets:
                lo = _check_value(cls, k, v["min"], f"{where}.min")
                hi = _check_value(cls, k, v["max"], f"{where}.max")
            if not lo < hi:
                raise ConfigError(f"{where}: min must be below max")
            steps = v.get("steps")
            if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 2):
                raise ConfigError(f"{where}.steps: expected a whole number >= 2, got {steps!r}")
            log = v.get("log", False)
            if not isinstance(log, bool):
                raise ConfigError(f"{where}.log: expected true or false, got {log!r}")
            if log and lo <= 0:
                raise ConfigError(f"{where}: log spacing needs min > 0")
            out.append(Parameter(key, paths, (), float(lo), float(hi), steps, log, kind))
        else:
            raise ConfigError(f"{where}: expected a list of values or a range {{ min, max, steps }}, got {v!r}")
    return tuple(out)


def load_sweep(path: str | Path) -> SweepSpec:
    """Read a sweep file (module docstring): ``[sweep]`` and ``[parameters]``; errors name the
    file and the key.  A range in a grid sweep needs ``steps``."""
    path = Path(path)
    data = load_toml(path)
    extra = sorted(set(data) - {"sweep", "parameters"})
    if extra:
        raise ConfigError(f"{path}: unknown table [{extra[0]}] (expected [sweep] and [parameters])")
    top = data.get("sweep", {})
    if not isinstance(top, dict):
        raise ConfigError(f"{path}: [sweep] must be a table")
    if any(k in top for k in ("parameters", "source")):
        raise ConfigError(f"{path}: sweep.parameters: put the parameters in their own [parameters] table")
    head = from_mapping(SweepSpec, top, str(path), "sweep")
    head = dataclasses.replace(head, source=str(path))
    base = head.base_rig()
    params = _parameters(data.get("parameters", {}), str(path), base)
    if head.mode == "grid":
        for p in params:
            if not p.values and p.steps is None:
                raise ConfigError(f"{path}: parameters.{p.key}: a range in mode = 'grid' needs steps")
    try:
        return dataclasses.replace(head, parameters=params)
    except ValueError as exc:
        raise ConfigError(f"{path}: [sweep]: {exc}") from None


# --------------------------------------------------------------------------- points


def _cases_key(spec: SweepSpec) -> dict:
    return {
        "suites": list(spec.suites),
        "accuracy_fps": spec.accuracy_fps,
        "accuracy_dwell_s": spec.accuracy_dwell_s,
        "accuracy_transition_s": spec.accuracy_transition_s,
        "lock_frames": spec.lock_frames,
        "lock_speeds_deg_s": list(spec.lock_speeds_deg_s),
        "quick": spec.quick,
        "window": spec.window,
        "solver": spec.solver,
    }


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def make_point(spec: SweepSpec, base, index: int, values: tuple) -> Point:
    """The :class:`Point` of ``values``: its rig built (or the reason it cannot be) and its hash
    over the rig as TOML, the recovery settings and the cases (the rig is not kept)."""
    from ..rig.spec import rig_to_toml

    try:
        rig, recover = _point_rig(base, values)
    except ValueError as exc:
        return Point(
            index,
            values,
            str(exc) or type(exc).__name__,
            _digest({"format": SWEEP_FORMAT, "base": rig_to_toml(base), "values": values, "cases": _cases_key(spec)}),
        )
    return Point(
        index,
        values,
        "",
        _digest({"format": SWEEP_FORMAT, "rig": rig_to_toml(rig), "recover": recover, "cases": _cases_key(spec)}),
    )


def _recover_config(spec: SweepSpec, recover: dict):
    from ..encoder.tracking import RecoverConfig

    return RecoverConfig(window=recover.get("window", spec.window), solver=recover.get("solver", spec.solver))


def _readout_fps(rig, window: str) -> float:
    from ..rig.readout import frame_rate_hz, quarter_window
    from ..rig.window import Window

    return min(
        frame_rate_hz(s, quarter_window(s) if window == "quarter" else Window.full(s.width_px, s.height_px))
        for s in rig.sensors
    )


def _lock(rig, spec: SweepSpec, config, fps: float) -> tuple[float, str, int]:
    """(lock speed deg/s, the spins' outcomes, frames tracked) of the lock case."""
    from ..core import conventions as cv
    from ..encoder.sequence import drive
    from ..encoder.tracking import Tracker
    from ..motion.trajectory import constant_rate, random_cone, truth_velocity
    from ..render import RigRenderer
    from ..render.frames import rendered
    from .bench import WRONG_OK_DEG

    R0 = random_cone(1, min(20.0, rig.max_inclination_deg / 2), seed=2).R_stator_from_rotor[0]
    renderer = RigRenderer(rig)
    lock, rungs, frames = 0.0, [], 0
    try:
        for v in sorted(spec.lock_speeds_deg_s):
            traj = constant_rate(tuple(R0[:, 0]), v, (spec.lock_frames - 1) / fps, fps, start=R0)
            R = traj.R_stator_from_rotor
            tracker = Tracker(rig, config, init_R=R[0], init_w_rad_s=truth_velocity(R, traj.t_s))
            outcome = "ok"
            for step in drive(rendered(rig, traj, renderer=renderer), {"lock": tracker}):
                frames += 1
                est = step.estimates["lock"]
                if est.status != "ok":
                    outcome = est.status
                    break
                err = float(np.rad2deg(cv.angle_between_rotations(est.R_stator_from_rotor, R[step.frame.index])))
                if not (err <= est.protection_deg and err <= WRONG_OK_DEG):
                    outcome = "wrong-ok"
                    break
            rungs.append(f"{v:g}:{outcome}")
            if outcome != "ok":
                break
            lock = float(v)
    finally:
        renderer.close()
    return lock, " ".join(rungs), frames


def _pooled(cases) -> dict:
    n = sum(c.errors.n for c in cases)
    sumsq = sum(float(c.errors.sumsq[0]) for c in cases)
    frames = sum(c.frames for c in cases)
    judged = sum(c.frames for c in cases if c.has_status)  # fusion's filters give no status
    return {
        "rms_deg": math.sqrt(sumsq / n) if n else float("nan"),
        "ok_fraction": sum(c.counts.get("ok", 0) for c in cases) / judged if judged else float("nan"),
        "wrong_ok": sum(c.wrong_ok or 0 for c in cases),
        "frames": frames,
    }


def _columns(spec: SweepSpec) -> list[tuple[str, str]]:
    """(column, arrow type name) of a point's row, in order."""
    from .bench import SUITES

    cols = [("point", "int64"), ("hash", "string"), ("status", "string"), ("reason", "string")]
    for p in spec.parameters:
        cols.append((p.key, {int: "int64", float: "float64", bool: "bool_"}.get(p.kind, "string")))
    cols += [("window", "string"), ("readout_fps", "float64")]
    if "accuracy" in spec.suites:
        cols += [
            ("rms_deg", "float64"),
            ("max_deg", "float64"),
            ("p99_deg", "float64"),
            ("ok_fraction", "float64"),
            ("wrong_ok", "int64"),
            ("accuracy_frames", "int64"),
        ]
    if "lock" in spec.suites:
        cols += [("lock_speed_deg_s", "float64"), ("lock_spins", "string"), ("lock_frames_tracked", "int64")]
    if "bound" in spec.suites:
        cols += [("bound_deg", "float64")]
    for s in spec.suites:
        if s in SUITES:
            cols += [
                (f"{s}_rms_deg", "float64"),
                (f"{s}_ok_fraction", "float64"),
                (f"{s}_wrong_ok", "int64"),
                (f"{s}_frames", "int64"),
            ]
    cols += [("seconds", "float64")]
    return cols


def run_point(spec: SweepSpec, base, index: int, values: tuple, hash_: str) -> dict:
    """One design point through the sweep's suites (module docstring) -> its row (``status``
    ``done``; ``invalid`` with the reason when the rig refuses a value; ``failed`` with the
    error when a case raised)."""
    from ..motion.trajectory import table2
    from .bench import SUITES, run_bench, run_case

    t0 = time.perf_counter()
    row = {c: None for c, _ in _columns(spec)}
    row.update(point=index, hash=hash_, status="done", reason="", **{k: _param_cell(v) for k, v in values})
    try:
        rig, recover = _point_rig(base, values)
    except ValueError as exc:
        row.update(status="invalid", reason=str(exc), seconds=time.perf_counter() - t0)
        return row
    try:
        config = _recover_config(spec, recover)
        fps = _readout_fps(rig, config.window)
        row.update(window=config.window, readout_fps=fps)
        if "accuracy" in spec.suites:
            motion = table2(
                ("XYz",),
                frame_rate_hz=spec.accuracy_fps,
                dwell_s=spec.accuracy_dwell_s,
                transition_s=spec.accuracy_transition_s,
            )
            r = run_case("accuracy", "table2 XYz", rig, motion, window=config.window, solver=config.solver)
            s = r.errors.summary()
            row.update(
                rms_deg=s["rms"][0],
                max_deg=s["max"][0],
                p99_deg=s["p99"][0],
                ok_fraction=r.counts["ok"] / max(r.frames, 1),
                wrong_ok=int(r.wrong_ok or 0),
                accuracy_frames=r.frames,
            )
        if "lock" in spec.suites:
            lock, spins, n = _lock(rig, spec, config, fps)
            row.update(lock_speed_deg_s=lock, lock_spins=spins, lock_frames_tracked=n)
        if "bound" in spec.suites:
            from .limitbench import rig_bound_deg

            row.update(bound_deg=rig_bound_deg(rig, config.window))
        for suite in spec.suites:
            if suite in SUITES:
                pooled = _pooled(run_bench(rig, (suite,), quick=spec.quick)["cases"])
                row.update({f"{suite}_{k}": v for k, v in pooled.items()})
    except Exception as exc:  # one point's failure is recorded, the sweep goes on
        from ..core.interrupt import interrupted

        if interrupted(exc):  # Ctrl-C inside a compiled kernel: not the point's failure
            raise
        row.update(status="failed", reason=f"{type(exc).__name__}: {exc}")
    row["seconds"] = time.perf_counter() - t0
    return row


def _param_cell(v):
    return json.dumps(list(v)) if isinstance(v, tuple) else v


# --------------------------------------------------------------------------- Pareto front


def pareto_front(values: np.ndarray, senses) -> np.ndarray:
    """Non-dominated rows of ``values`` ``(n, k)``: row a dominates row b when it is no worse in
    every column and better in one; ``senses[j]`` is ``"min"`` or ``"max"``.  Rows with a NaN
    are never on the front.  Returns a boolean mask ``(n,)``."""
    v = np.asarray(values, float)
    if v.ndim != 2 or v.shape[1] != len(senses):
        raise ValueError(f"values of shape {v.shape} for {len(senses)} objectives")
    sign = np.array([1.0 if s == "min" else -1.0 for s in senses])
    w = v * sign  # everything minimised
    finite = np.isfinite(w).all(axis=1)
    front = finite.copy()
    idx = np.flatnonzero(finite)
    for a in range(0, len(idx), 1024):
        blk = w[idx[a : a + 1024]]
        others = w[idx]
        le = (others[None, :, :] <= blk[:, None, :]).all(axis=2)
        lt = (others[None, :, :] < blk[:, None, :]).any(axis=2)
        front[idx[a : a + 1024]] = ~(le & lt).any(axis=1)
    return front


# --------------------------------------------------------------------------- running


@dataclass(frozen=True)
class SweepSummary:
    """What :func:`run_sweep` did: points of the sweep; run now, found finished, invalid,
    failed (not written: a rerun retries them); points on the Pareto front; the report; seconds."""

    points: int
    ran: int
    skipped: int
    invalid: int
    failed: int
    front: int
    report: Path
    seconds: float
    first_failure: str = ""
    first_invalid: str = ""


def _prepare_folder(out: Path, force: bool) -> None:
    import shutil

    if out.exists() and not out.is_dir():
        if not force:
            raise FileExistsError(f"{out}: exists and is a file, not a folder (use --force to replace it)")
        out.unlink()
    if out.is_dir() and any(out.iterdir()):
        if force:
            here = Path.cwd().resolve()
            if out.resolve() in (here, *here.parents, Path.home().resolve()):
                raise ValueError(f"{out}: --force would remove the current folder, one above it or the home folder")
            shutil.rmtree(out)
        elif not (out / _MARKER).is_file():
            raise FileExistsError(f"{out}: exists, is not empty and is not a sweep folder (use --force to replace it)")
    (out / "points").mkdir(parents=True, exist_ok=True)


def _write_part(out: Path, row: dict, cols) -> None:
    import os
    import tempfile

    import pyarrow as pa
    import pyarrow.parquet as pq

    from ..core.resources import file_mode

    schema = pa.schema([(c, getattr(pa, t)()) for c, t in cols])
    table = pa.Table.from_pylist([{c: row.get(c) for c, _ in cols}], schema=schema)
    final = out / "points" / f"{row['hash']}.parquet"
    fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
    os.close(fd)
    try:
        pq.write_table(table, tmp)
        os.chmod(tmp, file_mode())
        os.replace(tmp, final)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run_sweep(spec: SweepSpec, out: str | Path, engine, *, force: bool = False, on_point=None) -> SweepSummary:
    """Run every point of ``spec`` not finished in ``out`` on ``engine`` (a
    :class:`gridvision.tools.cluster.Engine` or :class:`~gridvision.tools.cluster.InProcess`), writing each
    point's Parquet part as it comes back, then the report (:func:`write_report`).

    ``out``: a new or empty folder, or one an earlier run of a sweep left (resumed: its
    finished points are not run again); anything else only with ``force`` (then emptied
    first).  ``on_point(n)``: called after the n-th point of this run is written (the tests
    interrupt a run there).
    """
    from ..core.version import __version__
    from ..io import files as gio

    try:
        import pyarrow  # noqa: F401
    except ImportError:
        from .cluster import ClusterError

        raise ClusterError(
            "gridvision sweep writes Parquet: it needs pyarrow (pip install 'gridvision[parquet]')"
        ) from None
    t0 = time.perf_counter()
    out = Path(out)
    _prepare_folder(out, force)
    base = spec.base_rig()
    gio.atomic_write_text(
        out / _MARKER,
        json.dumps(
            {
                "format": SWEEP_FORMAT,
                "name": spec.name,
                "sweep_file": spec.source,
                "points": spec.point_count(),
                "gridvision_version": __version__,
            },
            indent=2,
        )
        + "\n",
    )
    if spec.source and Path(spec.source).is_file():
        gio.atomic_write_text(out / "sweep.toml", Path(spec.source).read_text())
    done = {p.stem for p in (out / "points").glob("*.parquet")}
    cols = _columns(spec)
    points, todo, skipped = [], [], 0
    ran = failed = 0
    for i, values in enumerate(spec.combinations()):
        pt = make_point(spec, base, i, values)
        points.append((pt.hash, pt.values))
        if pt.hash in done:
            skipped += 1
        elif pt.invalid:  # refused by the rig: recorded here, nothing to run
            _write_part(
                out,
                {c: None for c, _ in cols}
                | {
                    "point": i,
                    "hash": pt.hash,
                    "status": "invalid",
                    "reason": pt.invalid,
                    "seconds": 0.0,
                    **{k: _param_cell(v) for k, v in values},
                },
                cols,
            )
        else:
            todo.append((i, values, pt.hash))
    first_failure = ""
    for row in engine.map_ordered(run_point, todo, name="sweep-point", shared=(spec, base), ordered=False):
        if row["status"] == "failed":
            failed += 1
            first_failure = first_failure or f"point {row['point']}: {row['reason']}"
            continue
        _write_part(out, row, cols)
        ran += 1
        if on_point is not None:
            on_point(ran)
    table = write_report(spec, out, points, time.perf_counter() - t0)
    status = table.column("status").to_pylist() if table.num_rows else []
    on_front = table.column("pareto").to_pylist() if table.num_rows else []
    invalid_reasons = [
        r for s, r in zip(status, table.column("reason").to_pylist() if table.num_rows else []) if s == "invalid"
    ]
    return SweepSummary(
        len(points),
        ran,
        skipped,
        len(invalid_reasons),
        failed,
        int(sum(bool(x) for x in on_front)),
        out / "report.md",
        time.perf_counter() - t0,
        first_failure,
        invalid_reasons[0] if invalid_reasons else "",
    )


def read_results(out: str | Path, points=None):
    """The finished points of the sweep folder ``out`` as one pyarrow Table (the parts of
    ``points`` = [(hash, values)], or all parts), each part's own columns aligned."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder = Path(out) / "points"
    hashes = [h for h, _ in points] if points is not None else sorted(p.stem for p in folder.glob("*.parquet"))
    tables = [pq.read_table(folder / f"{h}.parquet") for h in hashes if (folder / f"{h}.parquet").is_file()]
    if not tables:
        return pa.table({})
    return pa.concat_tables(tables, promote_options="permissive")


def write_report(spec: SweepSpec, out: Path, points: list, seconds: float):
    """``results.parquet`` (this sweep's finished points, in sweep order, with a ``pareto``
    column), ``pareto.png`` and ``report.md`` in ``out``; returns the table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ..io import files as gio

    cols = _columns(spec)
    keys = {p.key for p in spec.parameters}
    rows = []
    for i, (h, values) in enumerate(points):
        part = out / "points" / f"{h}.parquet"
        if part.is_file():
            # the part's results with this sweep's numbering and parameter columns (a part may
            # come from an earlier sweep that reached the same rig by other parameters)
            r = {k: v for k, v in pq.read_table(part).to_pylist()[0].items() if k not in keys}
            rows.append(dict(r, point=i, **{k: _param_cell(v) for k, v in values}))
    objectives = [(c, s, label) for c, s, label in OBJECTIVES if c in dict(cols)]
    vals = np.array(
        [[r.get(c) if r.get(c) is not None and _eligible(spec, r) else np.nan for c, _, _ in objectives] for r in rows],
        float,
    ).reshape(len(rows), len(objectives))
    front = pareto_front(vals, [s for _, s, _ in objectives]) if rows and objectives else np.zeros(len(rows), bool)
    for r, f in zip(rows, front):
        r["pareto"] = bool(f)
    schema = pa.schema([(c, getattr(pa, t)()) for c, t in cols] + [("pareto", pa.bool_())])
    table = pa.Table.from_pylist([{c: r.get(c) for c in schema.names} for r in rows], schema=schema)
    tmp = out / ".results.parquet.tmp"
    pq.write_table(table, tmp)
    tmp.replace(out / "results.parquet")
    plot = _plot(out, rows, front, objectives)
    gio.atomic_write_text(out / "report.md", _report_md(spec, rows, front, objectives, points, seconds, plot))
    return table


def _eligible(spec: SweepSpec, r: dict) -> bool:
    """Whether a finished point may be on the front: done, and (with the accuracy case) at least
    ``min_ok_fraction`` of its accuracy frames ok."""
    if r["status"] != "done":
        return False
    okf = r.get("ok_fraction")
    return "accuracy" not in spec.suites or (okf is not None and okf >= spec.min_ok_fraction)


def _plot(out: Path, rows: list, front: np.ndarray, objectives) -> str:
    """pareto.png: RMS error against lock speed and against readout rate, the front marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [c for c, _, _ in objectives]
    if len(names) < 2:
        return ""
    labels = {c: label for c, _, label in objectives}
    pairs = [
        (a, b)
        for a, b in (
            ("lock_speed_deg_s", "rms_deg"),
            ("readout_fps", "rms_deg"),
            ("readout_fps", "lock_speed_deg_s"),
            ("bound_deg", "rms_deg"),
            ("readout_fps", "bound_deg"),
        )
        if a in names and b in names
    ][:3]
    if not pairs:
        return ""
    done = [i for i, r in enumerate(rows) if r["status"] == "done"]
    fig, axes = plt.subplots(1, len(pairs), figsize=(5.2 * len(pairs), 4.2), squeeze=False)
    for ax, (x, y) in zip(axes[0], pairs):
        xs = np.array([rows[i][x] if rows[i][x] is not None else np.nan for i in done], float)
        ys = np.array([rows[i][y] if rows[i][y] is not None else np.nan for i in done], float)
        on = front[done] if done else np.zeros(0, bool)
        third = [c for c in names if c not in (x, y)]
        if third:
            cs = np.array([rows[i][third[0]] if rows[i][third[0]] is not None else np.nan for i in done], float)
            sc = ax.scatter(xs, ys, c=cs, s=18, cmap="viridis", alpha=0.8, label="design points")
            fig.colorbar(sc, ax=ax, label=labels[third[0]])
        else:
            ax.scatter(xs, ys, s=18, alpha=0.8, label="design points")
        ax.scatter(xs[on], ys[on], s=90, facecolors="none", edgecolors="red", linewidths=1.5, label="Pareto front")
        if y in ("rms_deg", "bound_deg") and np.nanmin(ys, initial=np.inf) > 0 and np.isfinite(ys).any():
            ax.set_yscale("log")
        ax.set_xlabel(labels[x])
        ax.set_ylabel(labels[y])
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"{len(done)} design points, {int(front.sum())} on the Pareto front")
    fig.tight_layout()
    tmp = out / ".pareto.png.tmp.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out / "pareto.png")
    return "pareto.png"


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


def _report_md(spec: SweepSpec, rows: list, front: np.ndarray, objectives, points, seconds: float, plot: str) -> str:
    keys = [p.key for p in spec.parameters]
    obj = [c for c, _, _ in objectives]
    status = [r["status"] for r in rows]
    lines = [
        f"# Sweep {spec.name}",
        "",
        f"{len(points)} design points ({spec.mode}"
        + (f", {spec.samples} samples, seed {spec.seed}" if spec.mode == "random" else "")
        + f"), base rig `{spec.rig}`{' (noisy sensor)' if spec.noisy else ''}, suites {', '.join(spec.suites)}; "
        f"{status.count('done')} done, {status.count('invalid')} invalid, "
        f"{len(points) - len(rows)} not finished; this run took {seconds:.1f} s.",
        "",
        "Objectives: "
        + "; ".join(f"{label} ({'lower' if s == 'min' else 'higher'} is better)" for _, s, label in objectives)
        + ". A point is on the Pareto front when no other point is at least as good in every objective and "
        "better in one"
        + (
            f"; only points with at least {spec.min_ok_fraction:.0%} of their accuracy frames ok take part"
            if "accuracy" in spec.suites
            else ""
        )
        + ".",
        "",
    ]
    if plot:
        lines += [f"![Pareto front]({plot})", ""]
    on = [r for r, f in zip(rows, front) if f]
    on.sort(key=lambda r: (r.get("rms_deg") is None, r.get("rms_deg") or 0.0))
    lines += [f"## Pareto front ({len(on)} points)", ""]
    head = ["point", *keys, *obj]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(_fmt(r.get(c)) for c in head) + " |" for r in on]
    lines += ["", "## Every finished point", "", "All columns: `results.parquet` (`pareto` marks the front).", ""]
    extra = [c for c in ("ok_fraction", "wrong_ok", "lock_spins", "seconds") if rows and c in rows[0]]
    head = ["point", *keys, *obj, *extra, "status"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    shown = rows[:200]
    lines += ["| " + " | ".join(_fmt(r.get(c)) for c in head) + " |" for r in shown]
    if len(rows) > len(shown):
        lines += ["", f"({len(rows) - len(shown)} more in results.parquet)"]
    bad = [r for r in rows if r["status"] == "invalid"]
    if bad:
        lines += ["", f"## Invalid points ({len(bad)})", "", "The rig refused these values:", ""]
        lines += [f"- point {r['point']}: {r['reason']}" for r in bad[:50]]
    lines.append("")
    return "\n".join(lines)
