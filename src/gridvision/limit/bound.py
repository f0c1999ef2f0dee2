"""The physical limit of a rig: the Cramér-Rao lower bound (CRLB) of its orientation estimate.

Issue 20, part 1.  Whatever estimator turns a frame into a pose, if it is unbiased its
covariance is at least the inverse of the Fisher information that the pixels carry about the
rotation.  The information is taken from the image-formation model itself:

* the **expected image** mu(R) of every pixel, in DN: the exact renderer's pixel-integrated mean
  reflectance (:class:`gridvision.render.ExactRenderer`, its ``samples_per_pixel`` stratified
  samples, each prefiltered over its footprint) through the illumination of
  :class:`gridvision.render.ImageFormation` (gain map, vignetting, offset, specular spot), the
  rig's Gaussian defocus blur (``cv2.GaussianBlur``, borders reflected at the sensor's edge as
  the frames are rendered), times full scale plus the dark signal -- everything the ADC sees
  before noise and rounding (:class:`ExpectedImage`);
* its **derivative** with respect to a small rotation ``R = exp([theta]x) R0`` (rotation vector
  theta in the stator frame, rad: the frame in which :func:`gridvision.motion.evaluate.rotation_errors_deg`
  and the solvers' ``cov_stator_rad2`` are expressed), by central differences of the noiseless
  render with the step ``step_rad`` (see :data:`DEFAULT_STEP_RAD` for its choice);
* the **per-pixel variance** of the rig's noise model (:class:`gridvision.rig.NoiseSpec`), DN^2:
  photon shot noise ``mu / (e-/DN)`` when ``full_well_e > 0`` (Poisson in electrons, the dark
  signal included, as :class:`~gridvision.render.ImageFormation` draws it), read noise
  ``read_noise_dn^2``, and the ADC's rounding ``1/12`` DN^2.

Then, over the pixels of the readout window of each sensor s,

    F_s = sum_pixels  (d mu / d theta)^T (d mu / d theta) / var        (3 x 3, 1/rad^2)
    F   = sum_s F_s,          CRLB = F^-1                               (rad^2)

and the bound's RMS angle is ``sqrt(trace(CRLB))`` (:func:`rms_deg`): the RMS total rotation
error, sqrt E|theta_err|^2, of an efficient unbiased estimator.

**Assumptions** (what the bound is, and is not):

* Gaussian approximation: each pixel's DN is Gaussian with the mean mu and the variance above.
  For Poisson shot noise the information ``mu'^2 / var`` is then exact (the information a
  Poisson count carries); the extra term of a mean-dependent Gaussian variance,
  ``(var')^2 / (2 var^2)``, is dropped (it is Gaussian-model information that real photon
  counts do not carry).  Rounding is modelled as uniform noise of variance 1/12 DN^2: a fair
  approximation when the other noise is about 0.5 DN or more; for a noise-free rig the "bound"
  is only this rounding floor, not a strict bound.
* Pixels are independent (no correlated noise, no fixed-pattern noise); saturated pixels (mean
  within 0.5 DN of full scale) and pixels off the sphere carry no information and are dropped.
* Gain, offset, blur, camera geometry and the grid are **known** exactly: the bound is on the
  three rotation parameters alone (a calibrated rig, estimating nothing else).  Estimating
  gain/offset or blur as nuisance parameters can only raise it.
* Static pose: motion blur (``blur.exposure_s > 0``) is not modelled; the bound is at one pose.
* The estimator is unbiased and locally identified (the grid's identity known); a biased
  estimator (the pixel-phase bias of issue 20) can sit above the bound by its bias, and
  nothing here covers an estimate that confuses one grid line with another.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ..core.conventions import as_rotation_matrix, exp_so3
from ..render.expected import DEFAULT_STEP_RAD, QUANTISATION_VAR_DN2, ExpectedImage
from ..rig import Rig
from ..rig.window import Window

__all__ = [
    "ExpectedImage",
    "FisherInfo",
    "fisher_information",
    "crlb",
    "rms_deg",
    "crlb_rms_deg",
    "readout_windows",
    "inclined_pose",
    "ml_fit",
    "DEFAULT_STEP_RAD",
    "QUANTISATION_VAR_DN2",
]


def inclined_pose(inclination_deg: float, spin_deg: float = 0.0, azimuth_deg: float = 45.0) -> np.ndarray:
    """R_stator_from_rotor ``(3, 3)`` of a shaft inclined by ``inclination_deg`` from the rest
    shaft +X towards the stator direction ``(0, cos az, sin az)`` (``azimuth_deg`` from +Y
    towards +Z; 45 leans it between Q1 and Q2), spun by ``spin_deg`` about the shaft first."""
    inc, spin, az = (math.radians(float(x)) for x in (inclination_deg, spin_deg, azimuth_deg))
    toward = np.array([0.0, math.cos(az), math.sin(az)])
    axis = np.cross([1.0, 0.0, 0.0], toward)
    return exp_so3(axis * inc) @ exp_so3(np.array([spin, 0.0, 0.0]))


def readout_windows(rig: Rig, R_stator_from_rotor: np.ndarray, windows="quarter") -> dict[str, Window]:
    """The readout window of each sensor: ``"full"`` (the whole frame), ``"quarter"`` (the
    window the tracker reads when its prediction is ``R_stator_from_rotor``:
    :func:`gridvision.encoder.tracking.choose_window`), or a mapping sensor name -> Window (sensors not
    named: full frame)."""
    full = {c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras}
    if isinstance(windows, Mapping):
        unknown = set(windows) - set(full)
        if unknown:
            raise ValueError(
                f"window for unknown sensor {sorted(unknown)[0]!r} (rig {rig.name!r} has {', '.join(full)})"
            )
        return {
            n: windows.get(n, w).check_fits(rig.camera(n).width_px, rig.camera(n).height_px, f"sensor {n}: window")
            for n, w in full.items()
        }
    if windows == "full":
        return full
    if windows == "quarter":
        from ..encoder.tracking import choose_window

        R = as_rotation_matrix(R_stator_from_rotor, "R_stator_from_rotor")
        return {c.name: choose_window(rig, c, R, "quarter", full[c.name]) for c in rig.cameras}
    raise ValueError(f"windows {windows!r}: expected 'quarter', 'full' or a mapping sensor -> Window")


@dataclass(frozen=True)
class FisherInfo:
    """Fisher information of the rotation (1/rad^2, stator-frame rotation vector), joint and
    per sensor, with the windows it was taken over and the count of pixels used."""

    joint: np.ndarray
    per_sensor: dict = field(default_factory=dict)
    windows: dict = field(default_factory=dict)
    pixels: dict = field(default_factory=dict)

    def crlb(self, sensor: str | None = None) -> np.ndarray:
        """The bound ``(3, 3)`` rad^2: the inverse of the joint information, or of one
        sensor's (a singular information, a rotation the pixels do not see, gives inf)."""
        F = self.joint if sensor is None else self.per_sensor[sensor]
        try:
            C = np.linalg.inv(F)
        except np.linalg.LinAlgError:
            return np.full((3, 3), np.inf)
        if not np.all(np.isfinite(C)) or np.any(np.linalg.eigvalsh(0.5 * (C + C.T)) <= 0):
            return np.full((3, 3), np.inf)
        return C


def fisher_information(
    rig: Rig, R_stator_from_rotor: np.ndarray, windows="quarter", step_rad: float = DEFAULT_STEP_RAD
) -> FisherInfo:
    """Fisher information of the rotation at one pose (module docstring: model and
    assumptions).  ``windows``: ``"quarter"``, ``"full"`` or sensor -> Window
    (:func:`readout_windows`)."""
    R = as_rotation_matrix(R_stator_from_rotor, "R_stator_from_rotor")
    wins = readout_windows(rig, R, windows)
    model = ExpectedImage(rig, wins)
    mu = model.mean_dn(R)
    J = model.jacobian_dn(R, step_rad)
    var = model.variance_dn2(mu)
    use = model.usable(mu)
    per, npx = {}, {}
    for n in model.names:
        Jn = J[n][use[n]]
        per[n] = (Jn / var[n][use[n]][:, None]).T @ Jn
        npx[n] = int(use[n].sum())
    joint = sum(per.values())
    return FisherInfo(joint, per, wins, npx)


def crlb(
    rig: Rig,
    R_stator_from_rotor: np.ndarray,
    windows="quarter",
    step_rad: float = DEFAULT_STEP_RAD,
    sensor: str | None = None,
) -> np.ndarray:
    """Cramér-Rao lower bound ``(3, 3)`` rad^2 of the covariance of the rotation estimate at
    ``R_stator_from_rotor`` (rotation vector of the error ``R_est R_true^T`` in the stator
    frame), joint over the rig's sensors (or of one ``sensor``), over the readout ``windows``.
    See the module docstring for the model and its assumptions."""
    return fisher_information(rig, R_stator_from_rotor, windows, step_rad).crlb(sensor)


def ml_fit(
    model: ExpectedImage,
    frames: Mapping[str, np.ndarray],
    R_start: np.ndarray,
    iters: int = 5,
    step_rad: float = DEFAULT_STEP_RAD,
    tol_rad: float = 1e-10,
) -> np.ndarray:
    """Maximum-likelihood rotation of one frame set against the expected image (the estimator
    the bound is the limit of): Gauss-Newton on so(3), ``R <- exp([d]x) R``, minimising
    sum (DN - mu(R))^2 / var over the usable pixels of every sensor's window.  ``frames``:
    sensor -> the window's pixels as read (DN).  The weights are the variance at the start's
    mean (the variance's own dependence on R is second order).  Returns R_stator_from_rotor."""
    R = as_rotation_matrix(R_start, "R_start")
    mu = model.mean_dn(R)
    var, use = model.variance_dn2(mu), model.usable(mu)
    for _ in range(iters):
        J = model.jacobian_dn(R, step_rad)
        H, g = np.zeros((3, 3)), np.zeros(3)
        for n in model.names:
            if n not in frames:
                continue
            Jn, res = J[n][use[n]], (np.asarray(frames[n], float) - mu[n])[use[n]]
            Jw = Jn / var[n][use[n]][:, None]
            H += Jw.T @ Jn
            g += Jw.T @ res
        d = np.linalg.solve(H, g)
        R = exp_so3(d) @ R
        if float(np.linalg.norm(d)) < tol_rad:
            break
        mu = model.mean_dn(R)
    return R


def rms_deg(cov_rad2: np.ndarray) -> float:
    """RMS total rotation angle of a ``(3, 3)`` rad^2 covariance, deg: sqrt(trace)."""
    return math.degrees(math.sqrt(float(np.trace(np.asarray(cov_rad2, float)))))


def crlb_rms_deg(
    rig: Rig, R_stator_from_rotor: np.ndarray, windows="quarter", step_rad: float = DEFAULT_STEP_RAD
) -> float:
    """The bound's RMS angle (deg) at one pose: :func:`rms_deg` of :func:`crlb`."""
    return rms_deg(crlb(rig, R_stator_from_rotor, windows, step_rad))
