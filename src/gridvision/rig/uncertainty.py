"""The rig file's own uncertainty: the ``[uncertainty]`` table of a rig (issue 19).

A rig file states where the sensors are and how they image; a real rig differs from it.  A
principal point 2 px off in both sensors turns every pose by about 0.2 deg, and no image can
show it (a shift common to the sensors is a turn of the stator frame).  So every rig carries
the 1-sigma of its parameters, and the judge adds the pose error they can cause to every
protection level (:mod:`gridvision.encoder.protection`).

* A hand-written rig without an ``[uncertainty]`` table gets the workshop tolerances below
  (:data:`WORKSHOP`): what an uncalibrated, carefully assembled rig is good to.
* ``exact = true`` drops the term: the rigs gridvision renders from (presets, the ``rig.toml``
  a render writes) are the truth of those renders.
* ``gridvision calibrate`` writes its posterior: ``parameters`` and ``covariance`` over the
  sensor parameters it adjusted (names ``SENSOR.PARAM``, PARAM of
  :data:`gridvision.calibrate.PARAMETERS`, in their units: deg, mm, px, distortion
  coefficients unitless), and ``stator_rotation_deg`` for what its gauge leaves unknown.

All sigmas are 1-sigma, per axis, in the units their names carry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.config import param

__all__ = ["UncertaintySpec", "WORKSHOP", "EXACT", "SENSOR_PARAMETERS", "posterior_uncertainty"]

#: per-sensor parameters a covariance may name (the order and units of
#: :data:`gridvision.calibrate.PARAMETERS`, repeated here so that rig loading needs no solver)
SENSOR_PARAMETERS = (
    "rot_x",
    "rot_y",
    "rot_z",
    "off_x",
    "off_y",
    "off_z",
    "fx",
    "fy",
    "cx",
    "cy",
    "k1",
    "k2",
    "p1",
    "p2",
    "k3",
)


@dataclass(frozen=True)
class UncertaintySpec:
    """1-sigma of the rig file's parameters (defaults: workshop tolerances of a hand-built rig)."""

    exact: bool = param(
        False,
        doc="true: the rig file is the rig exactly (renders, synthetic truth); "
        "protection levels then bound only the image noise. Hand-written rigs are not "
        "exact unless they say so",
    )
    principal_point_px: float = param(
        5.0,
        unit="px",
        range=(0.0, 1000.0),
        doc="1-sigma of each sensor's principal point, per axis. Workshop: "
        "a CCD die sits +-0.2 mm in its package and lens mount, "
        "about 15 px at 13.75 um (3 sigma)",
    )
    focal_length_rel: float = param(
        0.02,
        range=(0.0, 0.5),
        doc="1-sigma of each sensor's focal length, relative. Workshop: stock lenses are sold at +-5 % focal length",
    )
    mount_rotation_deg: float = param(
        0.5,
        unit="deg",
        range=(0.0, 30.0),
        doc="1-sigma of each sensor's mounting rotation, per axis. "
        "Workshop: a machined mount holds +-1.5 deg (3 sigma)",
    )
    mount_offset_mm: float = param(
        0.1,
        unit="mm",
        range=(0.0, 100.0),
        doc="1-sigma of each sensor's pinhole position, per axis. Workshop: +-0.3 mm (3 sigma)",
    )
    radius_mm: float = param(
        0.02,
        unit="mm",
        range=(0.0, 100.0),
        doc="1-sigma of the sphere radius. Workshop: a turned and printed ball, +-0.06 mm (3 sigma)",
    )
    grid_line_mm: float = param(
        0.02,
        unit="mm",
        range=(0.0, 10.0),
        doc="1-sigma of each printed line's position on the sphere, across the "
        "line, independent from line to line. Workshop: a laser-marked or "
        "pad-printed grid, +-0.06 mm (3 sigma)",
    )
    stator_rotation_deg: float = param(
        0.0,
        unit="deg",
        range=(0.0, 30.0),
        doc="1-sigma, per axis, of a turn of the whole stator frame "
        "that images cannot show: calibrate without --home "
        "writes what its gauge leaves unknown",
    )
    parameters: tuple[str, ...] = param(
        (),
        doc="names SENSOR.PARAM (PARAM: rot_x rot_y rot_z "
        "off_x off_y off_z fx fy cx cy k1 k2 p1 p2 k3) of the "
        "covariance's rows; these replace the per-sensor sigmas "
        "above (calibrate writes them)",
    )
    covariance: tuple[tuple[float, ...], ...] = param(
        (),
        doc="covariance of `parameters` (deg, mm, px; distortion unitless), a symmetric "
        "positive semi-definite square list of lists",
    )

    def __post_init__(self):
        # plain floats and strings (a covariance built from numpy arrays writes back as TOML)
        object.__setattr__(self, "covariance", tuple(tuple(float(x) for x in row) for row in self.covariance))
        object.__setattr__(self, "parameters", tuple(str(p) for p in self.parameters))
        n = len(self.parameters)
        if len(self.covariance) != n or any(len(row) != n for row in self.covariance):
            raise ValueError(
                f"covariance must be {n} x {n} (one row and column per entry of parameters), "
                f"got {len(self.covariance)} rows"
            )
        for p in self.parameters:
            sensor, _, name = p.rpartition(".")
            if not sensor or name not in SENSOR_PARAMETERS:
                raise ValueError(
                    f"parameters: {p!r} is not SENSOR.PARAM with PARAM one of {', '.join(SENSOR_PARAMETERS)}"
                )
        if len(set(self.parameters)) != n:
            raise ValueError("parameters: a name appears twice")
        if n:
            c = np.asarray(self.covariance, float)
            if not np.all(np.isfinite(c)):
                raise ValueError("covariance: not every entry is finite")
            if not np.allclose(c, c.T, rtol=1e-6, atol=1e-12 * max(float(np.abs(c).max()), 1e-300)):
                raise ValueError("covariance is not symmetric")
            w = np.linalg.eigvalsh(0.5 * (c + c.T))
            if w.min() < -1e-9 * max(w.max(), 1e-300):
                raise ValueError(f"covariance is not positive semi-definite (eigenvalue {w.min():.3g})")
            if self.exact:
                raise ValueError("exact = true contradicts a covariance: an exact rig has none")

    def sensor_sigma(self, fx_px: float, fy_px: float) -> np.ndarray:
        """(15,) 1-sigma of one sensor's parameters in :data:`SENSOR_PARAMETERS` order and units,
        from the scalar sigmas (distortion: 0, only a covariance states it); zeros when exact."""
        if self.exact:
            return np.zeros(len(SENSOR_PARAMETERS))
        r, o, c, f = self.mount_rotation_deg, self.mount_offset_mm, self.principal_point_px, self.focal_length_rel
        return np.array([r, r, r, o, o, o, f * fx_px, f * fy_px, c, c, 0.0, 0.0, 0.0, 0.0, 0.0])


#: the default of a hand-written rig without an ``[uncertainty]`` table
WORKSHOP = UncertaintySpec()
#: the uncertainty of rigs that are their renders' truth
EXACT = UncertaintySpec(exact=True)


def posterior_uncertainty(nominal, labels, cov, home_known: bool) -> tuple[UncertaintySpec, float]:
    """The ``[uncertainty]`` of a calibrated rig, and the gauge's 1-sigma (deg).

    ``labels`` / ``cov``: the bundle adjustment's posterior over the parameters it adjusted
    (:func:`gridvision.calibrate.bundle`).  Parameters it did not adjust (held ones, the radius,
    the grid print) keep the nominal rig's scalar sigmas (workshop tolerances when the nominal
    rig says it is exact: a rig being calibrated is not).  Without a known first pose the
    adjustment holds the sensors' mean mounting rotation at zero, so the calibrated stator frame
    is off the true one by the true mean mounting error: per axis the mounting rotation's sigma
    and the principal point's (as an angle, sigma / f) over sqrt(number of sensors), written as
    ``stator_rotation_deg``; with ``home`` it is 0."""
    import dataclasses

    base = WORKSHOP if nominal.uncertainty.exact else nominal.uncertainty
    cams = nominal.cameras
    f_px = float(np.mean([min(c.fx_px, c.fy_px) for c in cams]))
    gauge = (
        0.0
        if home_known
        else float(np.hypot(base.mount_rotation_deg, np.degrees(base.principal_point_px / f_px)) / np.sqrt(len(cams)))
    )
    c = np.asarray(cov, float)
    ok = np.isfinite(c).all(axis=1) & np.isfinite(c).all(axis=0)
    keep = [i for i in range(len(labels)) if ok[i]]
    c = c[np.ix_(keep, keep)]
    c = 0.5 * (c + c.T)
    unc = dataclasses.replace(
        base,
        exact=False,
        stator_rotation_deg=min(gauge, 30.0),
        parameters=tuple(labels[i] for i in keep),
        covariance=tuple(map(tuple, c)),
    )
    return unc, gauge
