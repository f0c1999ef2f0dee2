"""Rig and sensor models: sphere, grid, CCDs and their placement, illumination, noise, blur.

A rig is a frozen :class:`Rig` loaded from a hand-written TOML file (:func:`load_rig`) or a
built-in preset (:func:`preset`).  Every field carries its unit, valid range and the reason for
its default (``docs/params.md`` is generated from them).  The camera geometry of a mounted
sensor is :mod:`gridvision.rig.camera`, a readout window :mod:`gridvision.rig.window` (both also
importable from here).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

from ..core.config import ConfigError, from_mapping, load_toml, param, to_mapping
from .camera import Camera, check_view
from .uncertainty import UncertaintySpec
from .window import Window

__all__ = [
    "GridSpec",
    "CodingSpec",
    "SensorSpec",
    "IlluminationSpec",
    "NoiseSpec",
    "BlurSpec",
    "RenderSpec",
    "UncertaintySpec",
    "Rig",
    "Camera",
    "Window",
    "load_rig",
    "preset",
    "PRESETS",
    "rig_to_toml",
    "ConfigError",
]

PRESETS = ("patent-dual", "patent-single", "patent-dual-misbuilt")
#: the largest line code (levels ** window words) accepted: its table is built per frame
MAX_CODE_WORDS = 10000


#: ``[[sensor]] interlaced``: how a stored frame was exposed (gridvision.io.fields splits fields)
INTERLACED_MODES = ("none", "even-first", "odd-first", "progressive")
#: the modes whose frames are one exposure each (not split into fields)
ONE_EXPOSURE_MODES = ("none", "progressive")


@dataclass(frozen=True)
class CodingSpec:
    """Optional line coding so that lines can be identified absolutely (patent claims 2-4, 7-9)."""

    kind: str = param(
        "none",
        choices=("none", "grey", "width", "coarse_fine"),
        doc="none: plain grid; grey: line shade follows a de Bruijn code; width: "
        "line width follows the code; coarse_fine: every n-th line is bold",
    )
    levels: int = param(
        3,
        range=(2, 8),
        doc="distinct shades or widths used by grey/width codes; "
        "3 levels with a window of 4 lines give 81 words, enough for 72 lines",
    )
    window: int = param(4, range=(2, 8), doc="consecutive lines whose codes identify a line")
    every: int = param(2, range=(2, 36), doc="coarse_fine: every n-th line is bold")
    bold_factor: float = param(2.0, range=(1.2, 5.0), doc="width factor of bold or widest lines")
    min_reflectance: float = param(
        0.35, range=(0.0, 1.0), doc="grey code: the lightest shade (the darkest is the grid's line_reflectance)"
    )


@dataclass(frozen=True)
class GridSpec:
    """Latitude/longitude grid on the sphere, in rotor coordinates (design notes sec. 2).

    alpha-lines: circles alpha = k * d_alpha about +u; beta-lines: meridians beta = k * d_beta
    through P (beta measured about u from +v towards +w).
    """

    d_alpha_deg: float = param(
        5.0,
        unit="deg",
        range=(0.5, 45.0),
        doc="spacing of alpha-lines (latitude circles about the shaft); "
        "5 deg at R = 50 mm is a 4.4 mm cell, about 4 cells across "
        "the default 192 px window",
    )
    d_beta_deg: float = param(
        5.0,
        unit="deg",
        range=(0.5, 45.0),
        doc="spacing of beta-lines (meridians through P); 360 / d_beta must "
        "be a whole number; equal to d_alpha gives square cells at the "
        "equator, where the default sensors look",
    )
    line_width_mm: float = param(
        0.35,
        unit="mm",
        range=(0.01, 5.0),
        doc="printed line width; 0.35 mm is about 3.4 px at the default "
        "optics, wide enough for subpixel centre-line fits",
    )
    line_profile: str = param(
        "box",
        choices=("box", "gaussian"),
        doc="ink profile across a line: box (printed) or gaussian (sigma = width / 2.355, a blurred print)",
    )
    line_reflectance: float = param(0.1, range=(0.0, 1.0), doc="reflectance of line ink")
    background_reflectance: float = param(0.9, range=(0.0, 1.0), doc="reflectance of the bare surface")
    texture_amplitude: float = param(
        0.0,
        range=(0.0, 0.5),
        doc="amplitude of a smooth random surface texture added to the background (rotor-fixed); 0 disables",
    )
    texture_scale_mm: float = param(
        2.0, unit="mm", range=(0.05, 100.0), doc="typical wavelength of the surface texture"
    )
    defect_count: int = param(
        0, range=(0, 10000), doc="number of round print defects (missing ink / ink blots) scattered over the sphere"
    )
    defect_radius_mm: float = param(0.3, unit="mm", range=(0.01, 10.0), doc="radius of a print defect")
    seed: int = param(1, range=(0, None), doc="seed of the texture and defect positions")
    coding: CodingSpec = dataclasses.field(default_factory=CodingSpec)

    def __post_init__(self):
        n = 360.0 / self.d_beta_deg
        if abs(n - round(n)) > 1e-9:
            raise ValueError(
                f"d_beta_deg = {self.d_beta_deg:g}: 360 / d_beta_deg must be a whole number of lines (got {n:.4g})"
            )
        if self.line_reflectance == self.background_reflectance:
            raise ValueError("line_reflectance equals background_reflectance: no contrast")
        c = self.coding
        if c.kind in ("grey", "width") and c.levels**c.window > MAX_CODE_WORDS:
            # the de Bruijn sequence B(levels, window) is built whole (gridvision.rig.pattern) for every
            # frame's code evidence: about 3.3 us and 16 bytes per word, measured at B(8, 6)
            words = c.levels**c.window
            need = max(self.n_alpha_lines + 2, self.n_beta_lines)
            w_min = max(2, int(np.ceil(np.log(need) / np.log(c.levels) - 1e-9)))
            raise ValueError(
                f"[grid.coding] levels = {c.levels}, window = {c.window}: the code has {words} "
                f"words (levels^window), about {words * 3.3e-6:.3g} s and {words * 16 / 1e6:.3g} MB to "
                f"build for "
                f"every frame; at most {MAX_CODE_WORDS} are accepted. The grid's {need} lines need only "
                f"{need} words: window = {w_min} with {c.levels} levels"
            )

    @property
    def n_beta_lines(self) -> int:
        """Number of beta-lines (meridians) around the shaft: 360 / d_beta."""
        return int(round(360.0 / self.d_beta_deg))

    @property
    def n_alpha_lines(self) -> int:
        """alpha-lines strictly between the poles: k = 1 .. n (alpha = 0, 180 are points)."""
        return int(np.ceil(180.0 / self.d_alpha_deg - 1e-9)) - 1


@dataclass(frozen=True)
class SensorSpec:
    """One CCD with its lens, mounted on the stator with its optical axis through the centre.

    Defaults are the TI TC211 (192 x 165 active pixels, 13.75 um x 16 um pixels on a
    2.64 mm x 2.64 mm area, per its datasheet) behind an 8 mm lens.
    """

    name: str = param("Q1", doc="sensor name; frames go to DIR/<name>/")
    plane: str = param(
        "XY",
        choices=("XY", "XZ", "direction"),
        doc="placement: on the XY-plane (the patent's Q1) or XZ-plane (Q2) at angle_deg from +X, or along `direction`",
    )
    angle_deg: float = param(
        90.0,
        unit="deg",
        range=(-180.0, 180.0),
        doc="A_Q: angle of the optical centre from +X in its plane; 90 puts "
        "Q1 on +Y and Q2 on +Z, 90 deg apart, and keeps the view on "
        "the grid for any shaft inclination below 90 deg",
    )
    direction: tuple[float, float, float] = param(
        (0.0, 1.0, 0.0), doc="stator-frame direction of the optical centre (plane = direction)"
    )
    roll_deg: float = param(0.0, unit="deg", range=(-180.0, 180.0), doc="roll of the image about the optical axis")
    width_px: int = param(192, unit="px", range=(8, 4096), doc="active columns (TC211: 192)")
    height_px: int = param(165, unit="px", range=(8, 4096), doc="active rows (TC211: 165)")
    pixel_pitch_h_um: float = param(
        13.75, unit="um", range=(0.5, 100.0), doc="horizontal pixel pitch (TC211 datasheet: 13.75 um)"
    )
    pixel_pitch_v_um: float = param(
        16.0, unit="um", range=(0.5, 100.0), doc="vertical pixel pitch (TC211 datasheet: 16 um)"
    )
    focal_length_mm: float = param(8.0, unit="mm", range=(0.5, 200.0), doc="lens focal length (pinhole)")
    working_distance_mm: float = param(
        60.0,
        unit="mm",
        range=(1.0, 5000.0),
        doc="sphere surface to pinhole along the optical axis; with 8 mm it images a ~20 mm field, 4-5 cells",
    )
    principal_point_px: tuple[float, float] | None = param(
        None,
        unit="px",
        doc="(u, v) of the optical axis; default the image centre ((W-1)/2, (H-1)/2) in the pixel-centre convention",
    )
    readout_pixel_rate_hz: float = param(
        6.2e6,
        unit="Hz",
        range=(1e3, 1e9),
        doc="rate of read pixels through the ADC. Calibrated, not "
        "derived: with the three assumed timings below it is "
        "the rate that makes the quarter window (82 x 96) read "
        "at the patent's 480 fps (482; full frame 173). The "
        "patent's flash ADC allows up to 25 MHz: 893 fps "
        "quarter, 519 full with these timings (gridvision.rig.readout)",
    )
    readout_row_overhead_s: float = param(
        4e-6,
        unit="s",
        range=(0.0, 1.0),
        doc="transfer and settling time of each read row (assumed: the sources give no figure)",
    )
    readout_skip_row_s: float = param(
        1e-6, unit="s", range=(0.0, 1.0), doc="fast shift of a row outside the window (assumed)"
    )
    readout_skip_col_s: float = param(
        5e-8, unit="s", range=(0.0, 1.0), doc="fast shift of a column outside the window, per read row (assumed)"
    )
    integration_s: float = param(
        1e-3,
        unit="s",
        range=(0.0, 10.0),
        doc="light integration per frame; overlaps the readout and the "
        "computation of the previous frame (patent FIG. 8)",
    )
    bit_depth: int = param(
        8,
        unit="bit",
        range=(8, 16),
        doc="ADC resolution, 8 to 16 bits; 8-bit frames are 8-bit PNG, deeper ones "
        "16-bit PNG holding the raw DN (not rescaled)",
    )
    focal_px: tuple[float, float] | None = param(
        None,
        unit="px",
        range=(1.0, 1e6),
        doc="(fx, fy) focal lengths in pixels, as a calibration gives them; default focal_length_mm / pixel pitch",
    )
    lens: str = param(
        "pinhole",
        choices=("pinhole", "fisheye"),
        doc="distortion model: pinhole = OpenCV's radial-tangential model (k1, k2, p1, "
        "p2, k3); fisheye = cv2.fisheye's equidistant model (k1, k2, k3, k4)",
    )
    distortion: tuple[float, ...] = param(
        (),
        range=(-10.0, 10.0),
        doc="distortion coefficients in OpenCV's order: pinhole (k1, k2, p1, p2, k3) (missing "
        "trailing ones are 0), fisheye (k1, k2, k3, k4); default none",
    )
    mount_rotation_deg: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0),
        unit="deg",
        range=(-30.0, 30.0),
        doc="mounting error as a rotation vector in the nominal camera frame (x right, y down, "
        "z forward): R_stator_from_cam = R_nominal @ exp(rotation)",
    )
    mount_offset_mm: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0),
        unit="mm",
        range=(-100.0, 100.0),
        doc="shift of the pinhole from its nominal place, in the nominal camera frame",
    )
    interlaced: str = param(
        "none",
        choices=INTERLACED_MODES,
        doc="interlaced video (RS-170, the patent's live view): each stored frame holds two fields "
        "exposed field_interval_s apart; even-first: the even sensor rows (0, 2, ...) are the "
        "first field, odd-first: the odd rows. recover then tracks each field at its own time "
        "(two rows per frame, field numbers 2 frame + 0 and + 1); none: one exposure per frame, each "
        "frame tested for combing (an interlaced camera not declared); progressive: a camera known "
        "to expose each frame at once (progressive scan, global shutter), not tested (the test costs "
        "about 0.9 ms a frame pair)",
    )
    field_interval_s: float = param(
        0.0,
        unit="s",
        range=(0.0, 10.0),
        doc="time from the first field's exposure to the second's (interlaced only); 0: half the "
        "frame interval (the field rate is twice the frame rate; RS-170: 1/59.94 s)",
    )

    def __post_init__(self):
        if self.plane == "direction" and np.linalg.norm(self.direction) < 1e-9:
            raise ValueError("direction must not be the zero vector")
        n_max = 5 if self.lens == "pinhole" else 4
        if len(self.distortion) > n_max:
            raise ValueError(
                f"sensor {self.name}: distortion has {len(self.distortion)} coefficients; the "
                f"{self.lens} model takes at most {n_max} "
                f"({'k1, k2, p1, p2, k3' if n_max == 5 else 'k1, k2, k3, k4'})"
            )


@dataclass(frozen=True)
class IlluminationSpec:
    """Image formation: DN = full_scale * (gain * vignetting * reflectance + offset + spot)."""

    gain: float = param(
        0.9,
        range=(0.0, 10.0),
        doc="fraction of full scale for reflectance 1 at the image centre; 0.9 keeps the background below saturation",
    )
    offset: float = param(0.02, range=(-1.0, 1.0), doc="black level, fraction of full scale")
    vignetting: float = param(
        0.0, range=(0.0, 1.0), doc="relative fall-off at the image corner (quadratic in radius); 0 disables"
    )
    spot_amplitude: float = param(
        0.0, range=(0.0, 10.0), doc="peak of a specular highlight, fraction of full scale; 0 disables"
    )
    spot_center_px: tuple[float, float] = param((120.0, 60.0), unit="px", doc="(u, v) of the specular highlight")
    spot_sigma_px: float = param(8.0, unit="px", range=(0.1, 1000.0), doc="Gaussian radius of the highlight")


@dataclass(frozen=True)
class NoiseSpec:
    """Sensor noise, applied after blur and before quantisation. All zero = noise-free."""

    read_noise_dn: float = param(0.0, unit="DN", range=(0.0, 1000.0), doc="Gaussian read noise sigma, in output DN")
    full_well_e: float = param(
        0.0, unit="e-", range=(0.0, 1e7), doc="electrons at full scale for photon shot noise; 0 disables shot noise"
    )
    dark_dn: float = param(
        0.0, unit="DN", range=(0.0, 1000.0), doc="mean dark signal (with its shot noise when full_well_e > 0)"
    )
    seed: int = param(
        0,
        range=(0, None),
        doc="base seed; frame k of sensor s uses SeedSequence([seed, k, s]), so parallel runs are reproducible",
    )


@dataclass(frozen=True)
class BlurSpec:
    """Optical and motion blur."""

    defocus_sigma_px: float = param(0.0, unit="px", range=(0.0, 20.0), doc="Gaussian defocus sigma; 0 disables")
    exposure_s: float = param(0.0, unit="s", range=(0.0, 1.0), doc="light integration time for motion blur; 0 disables")
    motion_samples: int = param(5, range=(1, 64), doc="poses averaged over the exposure when exposure_s > 0")


@dataclass(frozen=True)
class RenderSpec:
    """Rendering settings shared by the backends."""

    samples_per_pixel: int = param(
        4,
        choices=(1, 4, 9, 16, 25),
        doc="n x n stratified samples over each pixel (box filter, "
        "100 % fill factor); each sample is also prefiltered "
        "analytically over its own footprint",
    )
    mesh_segments: int = param(
        720,
        range=(16, 4096),
        doc="pyrender backend: meridian segments of the UV sphere (half as "
        "many rings); chord error R(1 - cos(pi/N)) = 0.5 um at 720",
    )
    mesh_lighting: str = param(
        "flat",
        choices=("flat", "lit"),
        doc="pyrender backend: flat = unlit texture (reflectance, as the "
        "exact backend); lit = a point light at each camera, "
        "Lambertian shading, scaled to flat at the image centre",
    )
    mesh_shaft_radius_mm: float = param(
        0.0,
        unit="mm",
        range=(0.0, 500.0),
        doc="pyrender backend: radius of a matte black shaft along +u from the sphere; 0 = no shaft",
    )
    mesh_shaft_length_mm: float = param(
        30.0, unit="mm", range=(0.1, 5000.0), doc="pyrender backend: shaft length outside the sphere"
    )
    mesh_opening_deg: float = param(
        0.0,
        unit="deg",
        range=(0.0, 90.0),
        doc="pyrender backend: half-angle about P of the cover "
        "shell's opening, where no grid is printed (black); 0 = none",
    )


@dataclass(frozen=True)
class Rig:
    """A complete sensor rig (all lengths mm, angles deg at this edge)."""

    name: str = param("custom", doc="rig name, written into outputs")
    radius_mm: float = param(50.0, unit="mm", range=(1.0, 2000.0), doc="R1, radius of the grid sphere")
    max_inclination_deg: float = param(
        45.0,
        unit="deg",
        range=(0.0, 90.0),
        doc="feasible shaft inclination from +X (picks roots of the patent's quadratic, eq. 24)",
    )
    rated_speed_deg_s: float = param(
        360.0,
        unit="deg/s",
        range=(0.0, 1e6),
        doc="fastest rotation the rig is rated for (bounds the tracking search radius r_m)",
    )
    rated_accel_deg_s2: float = param(
        1000.0,
        unit="deg/s^2",
        range=(0.0, 1e9),
        doc="largest angular acceleration the rig is rated for "
        "(bounds how far a frame may stray from the motion "
        "predicted by the last ones: the judge's motion check)",
    )
    grid: GridSpec = dataclasses.field(default_factory=GridSpec)
    sensors: tuple[SensorSpec, ...] = dataclasses.field(default_factory=lambda: (SensorSpec(),))
    illumination: IlluminationSpec = dataclasses.field(default_factory=IlluminationSpec)
    noise: NoiseSpec = dataclasses.field(default_factory=NoiseSpec)
    blur: BlurSpec = dataclasses.field(default_factory=BlurSpec)
    render: RenderSpec = dataclasses.field(default_factory=RenderSpec)
    #: the rig file's own 1-sigma (gridvision.rig.uncertainty); default: workshop tolerances
    uncertainty: UncertaintySpec = dataclasses.field(default_factory=UncertaintySpec)

    def __post_init__(self):
        if not self.sensors:
            raise ValueError("a rig needs at least one [[sensor]]")
        names = [s.name for s in self.sensors]
        if len(set(names)) != len(names):
            raise ValueError(f"sensor names must be unique, got {names}")
        for p in self.uncertainty.parameters:
            if p.rpartition(".")[0] not in names:
                raise ValueError(f"[uncertainty] parameters: {p!r} names no sensor of the rig ({', '.join(names)})")
        for s in self.sensors:
            if s.working_distance_mm <= 0:
                raise ValueError(f"sensor {s.name}: working_distance_mm must be > 0")
        modes = {(s.interlaced, s.field_interval_s) for s in self.sensors}
        if len(modes) > 1:
            raise ValueError(
                "the sensors differ in interlaced / field_interval_s ("
                + ", ".join(f"{s.name}: {s.interlaced}, {s.field_interval_s:g} s" for s in self.sensors)
                + "): the fields of one sensor would have no partner in the others; give every "
                "[[sensor]] the same"
            )
        for cam in self.cameras:
            check_view(cam, self.grid)

    @cached_property
    def cameras(self) -> tuple[Camera, ...]:
        """The :class:`~gridvision.rig.camera.Camera` of every sensor, in the rig file's order."""
        return tuple(Camera(s, self.radius_mm) for s in self.sensors)

    def camera(self, name: str) -> Camera:
        """The camera of the sensor named ``name`` (KeyError naming the rig's sensors otherwise)."""
        for c in self.cameras:
            if c.spec.name == name:
                return c
        raise KeyError(f"no sensor named {name!r} in rig {self.name!r}")


# --------------------------------------------------------------------------- loading


def rig_from_mapping(data: dict, source: str) -> Rig:
    """Build a :class:`Rig` from a parsed TOML document; errors name ``source``."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a TOML document")
    data = dict(data)
    top = dict(data.pop("rig", {}))
    for key in ("grid", "illumination", "noise", "blur", "render", "uncertainty"):
        if key in data:
            top[key] = data.pop(key)
    if "sensor" in data:
        top["sensors"] = data.pop("sensor")
    if data:
        raise ConfigError(
            f"{source}: unknown table [{sorted(data)[0]}] (accepted: rig, grid, "
            f"sensor, illumination, noise, blur, render, uncertainty)"
        )

    def sub(cls, nested=None, name=None):
        # tables are named as the file spells them ([grid], [grid.coding]), not rig.grid
        return lambda v, key: from_mapping(cls, v, source, name or key.removeprefix("rig."), nested)

    def sensors(v, key):
        if not isinstance(v, list) or not v:
            raise ConfigError(f"{source}: [[sensor]] must be a non-empty array of tables")
        return tuple(from_mapping(SensorSpec, s, source, f"sensor[{i}]") for i, s in enumerate(v))

    nested = {
        "grid": sub(GridSpec, {"coding": sub(CodingSpec)}),
        "sensors": sensors,
        "illumination": sub(IlluminationSpec),
        "noise": sub(NoiseSpec),
        "blur": sub(BlurSpec),
        "render": sub(RenderSpec),
        "uncertainty": sub(UncertaintySpec),
    }
    return from_mapping(Rig, top, source, "rig", nested)


def load_rig(path_or_preset: str | Path) -> Rig:
    """Load a rig from a TOML file, or a preset by name (``patent-dual``, ``patent-single``)."""
    name = str(path_or_preset)
    if name in PRESETS:
        return preset(name)
    path = Path(name)
    data = load_toml(path)
    rig = rig_from_mapping(data, str(path))
    if isinstance(data, dict) and "uncertainty" not in data and _written_by_a_render(path):
        # a render's rig.toml from before [uncertainty] existed: the truth of its frames, exact
        from .uncertainty import EXACT

        rig = dataclasses.replace(rig, uncertainty=EXACT)
    return rig


def _written_by_a_render(path: Path) -> bool:
    """Whether ``path`` is the ``rig.toml`` of a gridvision render (beside its ``dataset.json``)."""
    meta = path.parent / "dataset.json"
    if path.name != "rig.toml" or not meta.is_file():
        return False
    import json

    try:
        return str(json.loads(meta.read_text(encoding="utf-8")).get("format", "")).startswith("gridvision-dataset")
    except (OSError, ValueError, AttributeError):
        return False


def preset(name: str) -> Rig:
    """A built-in rig (its TOML lives in ``gridvision/presets/NAME.toml``)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r} (presets: {', '.join(PRESETS)})")
    import tomllib

    text = resources.files("gridvision").joinpath("presets", f"{name}.toml").read_text()
    return rig_from_mapping(tomllib.loads(text), f"preset {name}")


def with_sensor_noise(rig: Rig, read_noise_dn: float = 2.0, defocus_px: float = 0.7, seed: int = 1) -> Rig:
    """The rig with a realistic sensor: read noise ``read_noise_dn`` (DN at 8 bit) and
    ``defocus_px`` px defocus blur (issue 3's "noisy": the demo, the benchmarks and the tests)."""
    return dataclasses.replace(
        rig,
        noise=NoiseSpec(read_noise_dn=read_noise_dn, seed=seed),
        blur=dataclasses.replace(rig.blur, defocus_sigma_px=defocus_px),
    )


def rig_to_toml(rig: Rig) -> str:
    """Serialise a rig to TOML that :func:`load_rig` reads back to an equal rig."""
    m = to_mapping(rig)
    doc = {
        "rig": {
            k: m[k] for k in ("name", "radius_mm", "max_inclination_deg", "rated_speed_deg_s", "rated_accel_deg_s2")
        }
    }
    for key in ("grid", "illumination", "noise", "blur", "render", "uncertainty"):
        doc[key] = m[key]
    doc["sensor"] = m["sensors"]
    return dump_toml(doc)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(float(v))  # numpy floats too (their repr is np.float64(...))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(doc: dict) -> str:
    lines: list[str] = []

    def table(prefix: str, t: dict, array: bool = False):
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict)}
        subs = {k: v for k, v in t.items() if isinstance(v, dict)}
        lines.append(f"[[{prefix}]]" if array else f"[{prefix}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        lines.append("")
        for k, v in subs.items():
            table(f"{prefix}.{k}", v)

    for key, value in doc.items():
        if isinstance(value, list):
            for item in value:
                table(key, item, array=True)
        else:
            table(key, value)
    return "\n".join(lines)
