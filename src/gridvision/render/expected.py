"""The expected image of a rig's readout windows: what the ADC sees before noise and rounding,
its derivative on so(3) and its noise variance -- the image-formation model that the Cramér-Rao
bound (:mod:`gridvision.limit`) is taken from and that the photometric refinement
(:mod:`gridvision.encoder.refine`) fits to the frames.

The expected DN of a pixel is the exact renderer's pixel-integrated mean reflectance
(:class:`~gridvision.render.exact.ExactRenderer`, its stratified samples each prefiltered over
its footprint) through :class:`~gridvision.render.imaging.ImageFormation`'s gain map and
additive map, the rig's Gaussian defocus (``cv2.GaussianBlur``, borders reflected at the
sensor's edge as the frames are rendered), times full scale plus the dark signal.  The noise
variance is shot noise ``mu / (e-/DN)`` (when ``full_well_e > 0``), read noise squared and the
rounding's 1/12 DN^2.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ..core.conventions import exp_so3
from ..rig.spec import Rig
from ..rig.window import Window
from .exact import ExactRenderer
from .imaging import ImageFormation

__all__ = ["ExpectedImage", "SensorModels", "DEFAULT_STEP_RAD", "QUANTISATION_VAR_DN2"]

#: variance of the ADC's rounding to whole DN (uniform over one DN), DN^2
QUANTISATION_VAR_DN2 = 1.0 / 12.0

#: Central-difference step on so(3), rad.  At the presets' optics a rotation of 1 rad moves the
#: image by about R1 * f / d = 50 mm * 582 px / 60 mm ~ 490 px, so 2e-5 rad moves lines by
#: ~0.01 px.  The rendered pixel response to a moving edge is piecewise linear with kinks where
#: one of the pixel's stratified samples starts or ends its (prefiltered) ramp; with 4 samples
#: per pixel these kinks are ~1e-5 to 1e-4 rad apart, and a step of 1e-4 rad or more averages
#: the derivative over them (measured: the information of the presets' quarter window falls by
#: 10 % from h = 5e-5 to 2e-4 at 4 samples, 1.5 % at 16).  2e-5 rad is the local derivative of
#: the model as rendered (the information changes by under 0.5 % between 1e-5 and 5e-5 rad at
#: the rest pose; ``tests/limit/test_limit.py`` checks 2 % at another pose), and still far
#: above the float32 rounding of the renderer (sample positions to ~1e-7 rad: a relative
#: error of the per-pixel derivative ~0.5 %, random from pixel to pixel, so of ~1e-5 in the
#: summed information).
DEFAULT_STEP_RAD = 2e-5


class SensorModels:
    """Full-frame renderer and image formation of every sensor of a rig, built once, that
    :class:`ExpectedImage` cuts its windows out of (a tracker's window moves with the pose; its
    rays need not be traced again for every frame)."""

    def __init__(self, rig: Rig):
        self.rig = rig
        self._full = {
            c.name: (
                ExactRenderer(rig, c, Window.full(c.width_px, c.height_px)),
                ImageFormation(rig, c, Window.full(c.width_px, c.height_px)),
            )
            for c in rig.cameras
        }

    def crop(self, sensor: str, window: Window) -> tuple[ExactRenderer, ImageFormation]:
        """The renderer and image formation of one sensor's ``window``."""
        geom, form = self._full[sensor]
        return geom.crop(window), form.crop(window)


class ExpectedImage:
    """The noiseless expected image of every sensor's readout window, its derivative on so(3)
    and its noise variance (the model behind :func:`gridvision.limit.fisher_information` and the
    photometric refinement, :mod:`gridvision.encoder.refine`).

    Each window is rendered with a margin for the blur (``ceil(4 sigma) + 2`` px, clipped to the
    sensor, so the blurred window equals that window cut out of a blurred full frame), then
    cropped.  All images are float64 DN, ``(h, w)`` of the readout window.

    Parameters
    ----------
    rig : Rig
    windows : mapping sensor name -> Window
        The readout windows (:func:`gridvision.limit.readout_windows`).
    sensors : SensorModels, optional
        Full-frame models of the rig's sensors to cut the windows out of (no ray traced again:
        about 1 ms instead of 35 ms for two quarter windows); built here when not given.  Its
        rig must be ``rig``.
    """

    def __init__(self, rig: Rig, windows: Mapping[str, Window], sensors: SensorModels | None = None):
        self.rig = rig
        self.windows = dict(windows)
        sigma = rig.blur.defocus_sigma_px
        margin = int(math.ceil(4.0 * sigma)) + 2 if sigma > 0 else 0
        self._parts = []
        for cam in rig.cameras:
            if cam.name not in self.windows:
                continue
            w = self.windows[cam.name]
            big = Window(
                max(w.row0 - margin, 0),
                min(w.row1 + margin, cam.height_px - 1),
                max(w.col0 - margin, 0),
                min(w.col1 + margin, cam.width_px - 1),
            )
            crop = (slice(w.row0 - big.row0, w.row1 - big.row0 + 1), slice(w.col0 - big.col0, w.col1 - big.col0 + 1))
            if sensors is not None:
                if sensors.rig is not rig:
                    raise ValueError("ExpectedImage: the SensorModels were built for another rig")
                geom, form = sensors.crop(cam.name, big)
            else:
                geom, form = ExactRenderer(rig, cam, big), ImageFormation(rig, cam, big)
            self._parts.append((cam.name, geom, form, crop))
        self.full_scale = {p[0]: p[2].full_scale for p in self._parts}

    @property
    def names(self) -> list[str]:
        """Sensor names, in the rig's order."""
        return [p[0] for p in self._parts]

    def _blur(self, img: np.ndarray) -> np.ndarray:
        sigma = self.rig.blur.defocus_sigma_px
        if sigma <= 0:
            return img
        import cv2

        return cv2.GaussianBlur(img, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT)

    def mean_dn(self, R_stator_from_rotor: np.ndarray) -> dict[str, np.ndarray]:
        """Expected DN of every pixel (before noise and rounding), float64 ``(h, w)`` per sensor."""
        R = np.asarray(R_stator_from_rotor, float)
        out = {}
        for name, geom, form, crop in self._parts:
            irr = form.irradiance(geom.reflectance(R)).astype(np.float64)
            out[name] = self._blur(irr)[crop] * form.full_scale + self.rig.noise.dark_dn
        return out

    def jacobian_dn(self, R_stator_from_rotor: np.ndarray, step_rad: float = DEFAULT_STEP_RAD) -> dict[str, np.ndarray]:
        """d mu / d theta, float64 ``(h, w, 3)`` DN/rad per sensor, for ``R = exp([theta]x) R0``
        (stator-frame rotation vector theta): central differences of the noiseless render with
        ``step_rad``.  Gain and blur are linear, so the difference is taken in reflectance
        (float32 renders, differenced in float64) and then scaled and blurred."""
        if not step_rad > 0:
            raise ValueError(f"step_rad = {step_rad!r}: must be > 0")
        R = np.asarray(R_stator_from_rotor, float)
        out = {}
        for name, geom, form, crop in self._parts:
            cols = []
            for k in range(3):
                e = np.zeros(3)
                e[k] = step_rad
                d = (
                    geom.reflectance(exp_so3(e) @ R).astype(np.float64)
                    - geom.reflectance(exp_so3(-e) @ R).astype(np.float64)
                ) / (2.0 * step_rad)
                cols.append(self._blur(d * form.gain_map)[crop] * form.full_scale)
            out[name] = np.stack(cols, axis=-1)
        return out

    def variance_dn2(self, mean_dn: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Per-pixel noise variance, DN^2: shot noise ``mu / (e-/DN)`` (when ``full_well_e`` >
        0), read noise squared, rounding 1/12."""
        nz = self.rig.noise
        out = {}
        for name, _, form, _ in self._parts:
            v = np.full(mean_dn[name].shape, nz.read_noise_dn**2 + QUANTISATION_VAR_DN2)
            if nz.full_well_e > 0:
                v = v + np.clip(mean_dn[name], 0.0, None) / (nz.full_well_e / form.full_scale)
            out[name] = v
        return out

    def usable(self, mean_dn: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Pixels that carry information: on the sphere and not saturated (mean below full
        scale - 0.5 DN), bool ``(h, w)`` per sensor."""
        out = {}
        for name, geom, form, crop in self._parts:
            hit = geom.hit.reshape(geom.shape + (geom.spp,)).all(axis=-1)[crop]
            out[name] = hit & (mean_dn[name] < form.full_scale - 0.5)
        return out
