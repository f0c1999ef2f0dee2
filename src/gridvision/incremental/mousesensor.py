"""Optical-mouse sensor emulation (HDNS-2000 style): a small pixel array watching a randomly
textured sphere, displacement between frames by image registration, integer counts out.

Each sensor images the tangent patch of the sphere at its position r_k (paper eq. 5, in the
paper's stator frame) with ``pixels`` x ``pixels`` pixels of ``pixel_mm`` on the surface, its x
axis along the sensor frame's x ([cos th_k, 0, sin th_k]) and y along Y.  The texture is a
rotor-fixed random field (:func:`gridvision.rig.pattern.random_field`).  The shift of each frame
against a reference frame is measured by :func:`image_shift`, a hand-written iterative
Lucas-Kanade registration (translation only: least squares on the reference's gradients over
the interior pixels, ``cv2.remap`` bilinear resampling of the current frame at each step; not
phase correlation), converted to counts (the sensor's counts per mm) and output as integers
with the remainder carried (:func:`counts_from_images`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import conventions as cv
from ..rig.pattern import random_field
from .model import CountModel, IncrementalSpec

__all__ = ["MouseSensorSpec", "sensor_frames", "counts_from_images"]


@dataclass(frozen=True)
class MouseSensorSpec:
    """The emulated sensor's array and the rotor's random texture (lengths in mm on the surface)."""

    pixels: int = 16  # 16 x 16 array (HDNS-2000)
    pixel_mm: float = 0.06  # surface size of one pixel (60 um at 1:1 optics)
    texture_scale_mm: float = 0.6
    texture_waves: int = 64
    texture_seed: int = 7


def _patches(spec: IncrementalSpec, ms: MouseSensorSpec):
    R = spec.radius_mm
    th = np.deg2rad(spec.theta_deg)
    n = ms.pixels
    o = (np.arange(n) - (n - 1) / 2.0) * ms.pixel_mm
    uu, vv = np.meshgrid(o, o, indexing="xy")  # columns x, rows y
    out = []
    for k, t in enumerate((0.0, th)):
        r = np.array([-R * np.sin(t), spec.axis_offset_mm if k else 0.0, R * np.cos(t)])
        r *= R / np.linalg.norm(r)
        ex = np.array([np.cos(t), 0.0, np.sin(t)])
        ey = np.array([0.0, 1.0, 0.0])
        p = r + uu[..., None] * ex + vv[..., None] * ey
        out.append(p * (R / np.linalg.norm(p, axis=-1, keepdims=True)))
    return out


def sensor_frames(spec: IncrementalSpec, ms: MouseSensorSpec, R_stator_from_rotor: np.ndarray):
    """Images (n, 2, pixels, pixels) float32 of both sensors at each pose (patent frame in)."""
    P = cv.R_PAPER_FROM_PATENT
    Rp = P @ np.asarray(R_stator_from_rotor) @ P.T
    patches = _patches(spec, ms)
    out = np.empty((len(Rp), 2, ms.pixels, ms.pixels), np.float32)
    for k, p in enumerate(patches):
        pr = np.einsum("nji,abj->nabi", Rp, p)  # rotor coords R^T p
        out[:, k] = random_field(pr, ms.texture_scale_mm, ms.texture_seed, ms.texture_waves)
    return out


def image_shift(ref: np.ndarray, cur: np.ndarray, iterations: int = 6) -> np.ndarray:
    """Subpixel shift (dx, dy) in px of ``cur`` relative to ``ref`` (content moved by +d):
    iterative least-squares image registration (Lucas-Kanade, translation only) over the
    interior pixels, bilinear resampling of ``cur`` at each step (``cv2.remap``)."""
    import cv2

    ref = ref.astype(np.float32)
    cur = cur.astype(np.float32)
    gy, gx = np.gradient(ref)
    m = 2
    sl = (slice(m, -m), slice(m, -m))
    gx, gy = gx[sl].ravel(), gy[sl].ravel()
    A = np.array([[gx @ gx, gx @ gy], [gx @ gy, gy @ gy]], dtype=np.float64)
    h, w = ref.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    d = np.zeros(2)
    for _ in range(iterations):
        warped = cv2.remap(
            cur, xx + np.float32(d[0]), yy + np.float32(d[1]), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        )
        e = (warped - ref)[sl].ravel()
        step = -np.linalg.solve(A, np.array([gx @ e, gy @ e], dtype=np.float64))
        d += step
        if np.hypot(*step) < 1e-4:
            break
    return d


def counts_from_images(
    spec: IncrementalSpec,
    ms: MouseSensorSpec,
    frames: np.ndarray,
    t_s: np.ndarray,
    rebase_px: float = 1.0,
    progress: bool = False,
) -> CountModel:
    """Counts per frame from the images by image registration (:func:`image_shift`, the
    hand-written Lucas-Kanade), as the chip does by correlation.

    The image content moves with the surface; a surface displacement +d (mm) along the sensor
    x axis shifts the image by +d / pixel_mm columns.  Like a real sensor, each frame is
    compared with a reference frame that is kept until the shift exceeds ``rebase_px``, so the
    subpixel error of one comparison is not summed frame after frame; the displacement is then
    output as integer counts with the remainder carried.  ``progress``: a tqdm bar on stderr
    (both sensors' frames).
    """
    total = np.zeros((len(frames), 4))  # surface displacement since frame 0, mm
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        bar = tqdm(
            total=2 * (len(frames) - 1), desc="registration (S1, S2)", unit="frame", file=sys.stderr, disable=None
        )
    for k in range(2):
        ref = frames[0, k]
        base = np.zeros(2)
        for i in range(1, len(frames)):
            if bar is not None:
                bar.update(1)
            d = image_shift(ref, frames[i, k])
            pos = base + d
            total[i, 2 * k : 2 * k + 2] = pos * ms.pixel_mm
            if np.hypot(*d) > rebase_px:
                ref, base = frames[i, k], pos
    if bar is not None:
        bar.close()
    whole = np.floor(total * spec.counts_per_mm + 0.5)
    counts = np.diff(whole, axis=0).astype(np.int64)
    return CountModel(np.asarray(t_s)[1:], counts)
