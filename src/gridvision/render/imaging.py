"""Image formation shared by both backends: illumination, blur, noise, quantisation.

Order (a CCD's physics): reflectance -> irradiance (gain, vignetting, offset, specular spot)
-> defocus blur -> electrons (shot noise, dark signal) -> read noise -> ADC (round, clip to
0 .. 2**bits - 1).  Values in between are fractions of full scale.
"""

from __future__ import annotations

import numpy as np

from ..core import kernels as _k
from ..rig.camera import Camera
from ..rig.spec import Rig
from ..rig.window import Window

__all__ = ["ImageFormation", "frame_rng"]


def frame_rng(noise_seed: int, frame_index: int, sensor_index: int) -> np.random.Generator:
    """The noise generator of one frame of one sensor: reproducible in any process order."""
    return np.random.default_rng(np.random.SeedSequence([noise_seed, frame_index, sensor_index]))


class ImageFormation:
    """Turns mean reflectance per pixel into digital numbers for one camera window."""

    def __init__(self, rig: Rig, camera: Camera, window: Window):
        self.rig = rig
        self.camera = camera
        self.window = window
        il = rig.illumination
        vv, uu = np.mgrid[window.row0 : window.row1 + 1, window.col0 : window.col1 + 1].astype(np.float32)
        gain = np.full(window.shape, il.gain, np.float32)
        if il.vignetting > 0:
            r2 = (uu - camera.cx_px) ** 2 + (vv - camera.cy_px) ** 2
            r2max = (
                max(camera.cx_px, camera.width_px - 1 - camera.cx_px) ** 2
                + max(camera.cy_px, camera.height_px - 1 - camera.cy_px) ** 2
            )
            gain *= (1.0 - il.vignetting * r2 / r2max).astype(np.float32)
        self.gain_map = gain
        add = np.full(window.shape, il.offset, np.float32)
        if il.spot_amplitude > 0:
            su, sv = il.spot_center_px
            add += (il.spot_amplitude * np.exp(-((uu - su) ** 2 + (vv - sv) ** 2) / (2 * il.spot_sigma_px**2))).astype(
                np.float32
            )
        self.add_map = add
        self.full_scale = float(2**camera.spec.bit_depth - 1)
        self.dtype = np.uint8 if camera.spec.bit_depth == 8 else np.uint16

    def crop(self, window: Window) -> ImageFormation:
        """The image formation of a sub-window of this one's (its gain and additive maps cut
        out: equal to ``ImageFormation(rig, camera, window)``)."""
        me = self.window
        if window.row0 < me.row0 or window.row1 > me.row1 or window.col0 < me.col0 or window.col1 > me.col1:
            raise ValueError(f"crop {window} does not lie within the image formation's window {me}")
        rows = slice(window.row0 - me.row0, window.row1 - me.row0 + 1)
        cols = slice(window.col0 - me.col0, window.col1 - me.col0 + 1)
        out = object.__new__(ImageFormation)
        out.__dict__.update(self.__dict__)
        out.window = window
        out.gain_map = self.gain_map[rows, cols].copy()
        out.add_map = self.add_map[rows, cols].copy()
        return out

    def irradiance(self, reflectance: np.ndarray) -> np.ndarray:
        """Fraction of full scale before blur and noise, ``(h, w)`` float32."""
        return reflectance * self.gain_map + self.add_map

    def __call__(self, reflectance: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """Digital frame ``(h, w)`` (uint8 for 8-bit sensors, else uint16 raw DN)."""
        nz = self.rig.noise
        blur = self.rig.blur.defocus_sigma_px
        if (
            blur <= 0
            and nz.full_well_e <= 0
            and nz.read_noise_dn <= 0
            and reflectance.dtype == np.float32
            and reflectance.shape == self.gain_map.shape
        ):
            # no blur, no noise: the same float32 arithmetic in one compiled pass
            return _k.expose(
                np.ascontiguousarray(reflectance),
                self.gain_map,
                self.add_map,
                self.full_scale,
                float(nz.dark_dn),
                np.empty(reflectance.shape, self.dtype),
            )
        e = self.irradiance(reflectance)
        if blur > 0:
            import cv2

            e = cv2.GaussianBlur(e, (0, 0), sigmaX=blur, sigmaY=blur, borderType=cv2.BORDER_REFLECT)
        dn = e * self.full_scale + nz.dark_dn
        noisy = nz.full_well_e > 0 or nz.read_noise_dn > 0
        if noisy and rng is None:
            raise ValueError("noise is enabled: pass a numpy Generator")
        if nz.full_well_e > 0:
            e_per_dn = nz.full_well_e / self.full_scale
            electrons = np.clip(dn, 0, None) * e_per_dn
            dn = rng.poisson(electrons).astype(np.float32) / np.float32(e_per_dn)
        if nz.read_noise_dn > 0:
            dn = dn + rng.normal(0.0, nz.read_noise_dn, size=dn.shape).astype(np.float32)
        return np.clip(np.rint(dn), 0, self.full_scale).astype(self.dtype)
