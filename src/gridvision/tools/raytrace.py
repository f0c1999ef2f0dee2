"""An independent renderer: a brute-force supersampled ray tracer of the grid sphere (issue 20,
goal 3), to check gridvision's own renderer and to give the tracker frames it did not model.

Written from the specification (the rig file's fields, ``docs/conventions.md``, the design
notes' camera model, ``docs/guide/pattern.md``), not from :mod:`gridvision.render`:

* **Pixel -> ray.** ``n x n`` point samples on a uniform lattice over each square pixel
  ``[u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]`` (pixel centres at integer coordinates,
  conventions.md), through the pinhole ``x = (u - cx) / fx``, ``y = (v - cy) / fy`` and the
  inverse of the rig's lens model (OpenCV's radial-tangential ``pinhole`` or cv2.fisheye's
  equidistant model, design notes sec. 8), inverted here by fixed-point iteration
  (:func:`undistort_normalised`), then turned into the stator frame by the camera's mounting.
* **Ray -> sphere.** The near root of ``|C + t d| = R1`` (:func:`hit_sphere`); rays that miss
  give reflectance 0.
* **Sphere -> grid.** The hit point is taken into the rotor frame (``p_rotor = R^T p_stator``
  for ``R = R_stator_from_rotor``); it is ink when its geodesic distance on the sphere to the
  nearest alpha-line (a small circle about +u: ``R1 |alpha - k d_alpha|``) or to the nearest
  beta-line (a meridian half great circle: ``R1 asin |p . n_j|``, ``n_j`` the meridian plane's
  normal) is at most half the printed line width (:func:`ink_mask`).
* **Pixel integration.** The box average of the point samples: no analytic prefilter.  That is
  the point: gridvision's exact renderer averages a few stratified samples, each prefiltered
  over its own footprint; this one averages ``n^2`` (default 256) unfiltered point samples,
  a different pixel model whose edges are staircases of ``1 / n`` px.

What it takes from gridvision: numbers only -- the rig's fields and, from each
:class:`gridvision.rig.Camera`, its mounting pose (``R_stator_from_cam``, ``center_stator_mm``),
focal lengths, principal point and padded distortion coefficients (``tests/tools/test_raytrace.py``
checks the pose numbers of the presets against conventions.md).  It does not import
:mod:`gridvision.render` for the geometry, :mod:`gridvision.core.kernels`,
:mod:`gridvision.rig.pattern` or :mod:`gridvision.rig.camera`'s ray and projection functions.
Only the photometric step of :meth:`RayTracer.frames` (reflectance -> DN: gain, vignetting,
offset, blur, noise, rounding, clipping) hands the traced reflectance to
:class:`gridvision.render.ImageFormation` (imported there, lazily), so that the frames have
gridvision's image formation and only the geometry and pixel integration differ.

Supported: the plain grid of the presets (``patent-dual``, ``patent-single``): box line
profile, no line coding, no surface texture, no print defects; any lens, mounting, window,
illumination and noise.  Anything else is refused with a ValueError naming it.

>>> import numpy as np
>>> from gridvision.rig import preset
>>> from gridvision.tools.raytrace import RayTracer
>>> tracer = RayTracer(preset("patent-dual"))          # 16 x 16 samples per pixel
>>> refl = tracer.reflectance(np.eye(3))              # {"Q1": (165, 192) float64, "Q2": ...}
>>> frames = tracer.frames(np.eye(3), frame_index=0)  # {"Q1": (165, 192) uint8, ...}

:func:`write_recording` renders a trajectory into a folder in ``gridvision render``'s layout
(``benchmarks/independent_render.py`` uses it), so ``gridvision recover`` reads it.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .. import io as gio
from ..core.version import __version__
from ..rig import Rig, rig_to_toml
from ..rig.uncertainty import EXACT
from ..rig.window import Window

__all__ = [
    "DEFAULT_SAMPLES",
    "RayTracer",
    "unsupported_features",
    "distort_normalised",
    "undistort_normalised",
    "hit_sphere",
    "ink_mask",
    "write_recording",
]

#: samples per pixel side: 16 x 16 = 256 point samples, a coverage step of 1/256 of a pixel
#: area, 1/16 px along an axis-aligned edge
DEFAULT_SAMPLES = 16

#: point samples evaluated at once (bounds the memory: ~20 float64 temporaries of this size)
CHUNK_SAMPLES = 1 << 20

#: backend name written into dataset.json
BACKEND = "raytrace"


def unsupported_features(rig: Rig) -> list[str]:
    """What of ``rig`` this tracer does not draw (empty: all of it)."""
    g = rig.grid
    out = []
    if g.coding.kind != "none":
        out.append(f"line coding [grid.coding] kind = {g.coding.kind!r}")
    if g.line_profile != "box":
        out.append(f"line_profile = {g.line_profile!r} (only 'box')")
    if g.texture_amplitude > 0:
        out.append(f"surface texture (texture_amplitude = {g.texture_amplitude:g})")
    if g.defect_count > 0:
        out.append(f"print defects (defect_count = {g.defect_count})")
    return out


# --------------------------------------------------------------------------- the lens


def distort_normalised(xy: np.ndarray, lens: str, k: np.ndarray) -> np.ndarray:
    """Ideal normalised coordinates ``(..., 2)`` (X/Z, Y/Z) -> the lens's distorted ones.

    ``pinhole``: ``k = (k1, k2, p1, p2, k3)``, x'' = x (1 + k1 r^2 + k2 r^4 + k3 r^6) +
    2 p1 x y + p2 (r^2 + 2 x^2), y'' = y (...) + p1 (r^2 + 2 y^2) + 2 p2 x y (design notes
    sec. 8).  ``fisheye``: ``k = (k1, k2, k3, k4)``, theta = atan r, theta_d = theta (1 + k1
    theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), scaled along the radius to theta_d.
    """
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    if lens == "pinhole":
        k1, k2, p1, p2, k3 = (float(c) for c in k[:5])
        radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        return np.stack(
            [
                x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
            ],
            -1,
        )
    if lens == "fisheye":
        k1, k2, k3, k4 = (float(c) for c in k[:4])
        r = np.sqrt(r2)
        th = np.arctan(r)
        t2 = th * th
        th_d = th * (1.0 + k1 * t2 + k2 * t2**2 + k3 * t2**3 + k4 * t2**4)
        safe = np.where(r > 0, r, 1.0)
        return xy * np.where(r > 0, th_d / safe, 1.0)[..., None]
    raise ValueError(f"lens {lens!r}: the tracer knows 'pinhole' and 'fisheye'")


def _largest(a: np.ndarray) -> float:
    """The largest finite |a| (0 when none is finite)."""
    a = np.abs(a)
    return float(np.max(a, where=np.isfinite(a), initial=0.0))


def undistort_normalised(xy_d: np.ndarray, lens: str, k: np.ndarray, iterations: int = 200) -> np.ndarray:
    """Inverse of :func:`distort_normalised` ``(..., 2)`` by fixed-point iteration:
    ``x <- (x_d - tangential(x)) / radial(x)`` (pinhole), ``theta <- theta_d / (1 + k1 theta^2
    + ...)`` (fisheye), until the step is below 1e-15.  Points that the forward map does not
    take back to ``xy_d`` within 1e-12 come back NaN (the lens folds back there)."""
    xy_d = np.asarray(xy_d, float)
    if not np.any(k):
        return xy_d.copy()
    if lens == "fisheye":
        k1, k2, k3, k4 = (float(c) for c in k[:4])
        th_d = np.hypot(xy_d[..., 0], xy_d[..., 1])
        th = th_d.copy()
        for _ in range(iterations):
            t2 = th * th
            th_new = th_d / (1.0 + k1 * t2 + k2 * t2**2 + k3 * t2**3 + k4 * t2**4)
            done = _largest(th_new - th) <= 1e-15
            th = th_new
            if done:
                break
        safe = np.where(th_d > 0, th_d, 1.0)
        out = xy_d * np.where(th_d > 0, np.tan(np.clip(th, 0.0, 1.5)) / safe, 1.0)[..., None]
    else:
        k1, k2, p1, p2, k3 = (float(c) for c in k[:5])
        x, y = xy_d[..., 0].copy(), xy_d[..., 1].copy()
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
            tx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            ty = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x_new, y_new = (xy_d[..., 0] - tx) / radial, (xy_d[..., 1] - ty) / radial
            done = _largest(np.abs(x_new - x) + np.abs(y_new - y)) <= 1e-15
            x, y = x_new, y_new
            if done:
                break
        out = np.stack([x, y], -1)
    bad = ~(np.abs(distort_normalised(out, lens, k) - xy_d).max(axis=-1) < 1e-12)
    out[bad] = np.nan
    return out


# --------------------------------------------------------------------------- one sensor


@dataclass(frozen=True)
class _View:
    """The numbers of one sensor that the tracer uses (mm, px, rad)."""

    name: str
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    lens: str
    coeffs: np.ndarray
    R_stator_from_cam: np.ndarray
    C_stator_mm: np.ndarray

    @classmethod
    def of(cls, camera) -> _View:
        return cls(
            camera.name,
            int(camera.width_px),
            int(camera.height_px),
            float(camera.fx_px),
            float(camera.fy_px),
            float(camera.cx_px),
            float(camera.cy_px),
            camera.lens,
            np.array(camera.dist_coeffs, float),
            np.array(camera.R_stator_from_cam, float),
            np.array(camera.center_stator_mm, float),
        )

    def rays(self, uv_px: np.ndarray) -> np.ndarray:
        """Unit stator-frame directions ``(..., 3)`` of the rays through pixel positions
        ``(..., 2)`` (distorted image coordinates); NaN where the lens cannot be inverted."""
        xy_d = np.stack([(uv_px[..., 0] - self.cx_px) / self.fx_px, (uv_px[..., 1] - self.cy_px) / self.fy_px], -1)
        xy = undistort_normalised(xy_d, self.lens, self.coeffs)
        d_cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], -1)
        d_cam /= np.linalg.norm(d_cam, axis=-1, keepdims=True)
        return d_cam @ self.R_stator_from_cam.T

    def project(self, p_stator_mm: np.ndarray) -> np.ndarray:
        """Stator points ``(..., 3)`` -> pixel positions ``(..., 2)`` (through the lens)."""
        p_cam = (np.asarray(p_stator_mm, float) - self.C_stator_mm) @ self.R_stator_from_cam
        xy = distort_normalised(p_cam[..., :2] / p_cam[..., 2:3], self.lens, self.coeffs)
        return np.stack([self.fx_px * xy[..., 0] + self.cx_px, self.fy_px * xy[..., 1] + self.cy_px], -1)


def hit_sphere(C_mm: np.ndarray, d: np.ndarray, radius_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Near intersection of rays ``C + t d`` (``d (..., 3)`` unit) with the sphere of
    ``radius_mm`` about the origin -> (points ``(..., 3)`` mm, hit ``(...)`` bool); points of
    rays that miss are 0."""
    b = d @ C_mm
    disc = b * b - (C_mm @ C_mm - radius_mm * radius_mm)
    hit = (disc >= 0) & np.isfinite(disc)
    t = -b - np.sqrt(np.where(hit, disc, 0.0))
    hit &= t > 0
    p = C_mm + t[..., None] * d
    p[~hit] = 0.0
    return p, hit


def ink_mask(p_rotor_unit: np.ndarray, grid, radius_mm: float) -> np.ndarray:
    """Whether rotor-frame unit vectors ``(..., 3)`` lie on a printed line of the plain grid
    ``grid`` (a :class:`gridvision.rig.GridSpec`): within half the line width, as a distance
    on the sphere of ``radius_mm``, of an alpha-line (k d_alpha, 0 < k d_alpha < 180 deg) or
    a beta-line (meridian j d_beta)."""
    u, v, w = p_rotor_unit[..., 0], p_rotor_unit[..., 1], p_rotor_unit[..., 2]
    half = 0.5 * grid.line_width_mm / radius_mm  # rad of arc
    da = np.deg2rad(grid.d_alpha_deg)
    db = np.deg2rad(grid.d_beta_deg)
    n_alpha = int(np.floor((180.0 - 1e-9) / grid.d_alpha_deg))  # lines strictly inside (0, 180)
    s = np.hypot(v, w)
    alpha = np.arctan2(s, u)
    k = np.clip(np.rint(alpha / da), 1, n_alpha)
    on = np.abs(alpha - k * da) <= half
    beta = np.arctan2(w, v)
    bj = np.rint(beta / db) * db  # the nearest meridian (within d_beta / 2 < 90 deg: its own half)
    # distance to the meridian's great circle: asin |p . n_j|, n_j = (0, -sin bj, cos bj)
    on |= np.abs(w * np.cos(bj) - v * np.sin(bj)) <= np.sin(half)
    return on


# --------------------------------------------------------------------------- the tracer


class RayTracer:
    """Supersampled reflectance (and DN frames) of every sensor of ``rig``.

    Parameters
    ----------
    rig : Rig
        Its grid must be plain (:func:`unsupported_features`; ValueError otherwise).
    samples : int
        Point samples per pixel side (``samples**2`` per pixel), default 16.
    windows : mapping of sensor name -> Window, optional
        Rows/columns to render (inclusive, full-frame indices); sensors not named: full frame.
    """

    def __init__(self, rig: Rig, samples: int = DEFAULT_SAMPLES, windows: Mapping[str, Window] | None = None):
        bad = unsupported_features(rig)
        if bad:
            raise ValueError(f"rig {rig.name!r}: the independent ray tracer does not draw {'; '.join(bad)}")
        if isinstance(samples, bool) or int(samples) != samples or samples < 1:
            raise ValueError(f"samples = {samples!r}: expected a whole number >= 1 (per pixel side)")
        self.rig = rig
        self.samples = int(samples)
        self.views = [_View.of(c) for c in rig.cameras]
        windows = dict(windows or {})
        unknown = set(windows) - {v.name for v in self.views}
        if unknown:
            raise ValueError(f"window for unknown sensor {sorted(unknown)[0]!r}")
        self.windows = {
            v.name: windows.get(v.name, Window.full(v.width_px, v.height_px)).check_fits(v.width_px, v.height_px)
            for v in self.views
        }
        n = self.samples
        self._offsets = (np.arange(n) + 0.5) / n - 0.5  # px, uniform over [-0.5, 0.5]

    def view(self, name: str) -> _View:
        """The numbers of sensor ``name``."""
        for v in self.views:
            if v.name == name:
                return v
        raise KeyError(f"no sensor named {name!r}")

    def project(self, name: str, p_stator_mm: np.ndarray) -> np.ndarray:
        """Stator points ``(..., 3)`` -> pixel positions ``(..., 2)`` in sensor ``name``."""
        return self.view(name).project(p_stator_mm)

    def reflectance(self, R_stator_from_rotor: np.ndarray) -> dict[str, np.ndarray]:
        """Mean reflectance ``{sensor: (h, w) float64}`` of each window at one pose ``(3, 3)``,
        or the average over several ``(n, 3, 3)`` (an exposure: motion blur)."""
        Rs = np.asarray(R_stator_from_rotor, float).reshape(-1, 3, 3)
        return {v.name: sum(self._trace(v, R) for R in Rs) / len(Rs) for v in self.views}

    def _trace(self, view: _View, R: np.ndarray) -> np.ndarray:
        g = self.rig.grid
        R1 = self.rig.radius_mm
        win = self.windows[view.name]
        h, w = win.shape
        n2 = self.samples**2
        ou, ov = np.meshgrid(self._offsets, self._offsets)
        ou, ov = ou.ravel(), ov.ravel()
        cols = np.arange(win.col0, win.col1 + 1, dtype=float)
        out = np.empty((h, w))
        rows_per_chunk = max(1, CHUNK_SAMPLES // (w * n2))
        for r0 in range(0, h, rows_per_chunk):
            rows = np.arange(win.row0 + r0, win.row0 + min(h, r0 + rows_per_chunk), dtype=float)
            # (rows, columns, samples) sample positions in pixel coordinates
            uu = cols[None, :, None] + ou[None, None, :]
            vv = rows[:, None, None] + ov[None, None, :]
            uv = np.stack(np.broadcast_arrays(uu, vv), -1)
            p_stator, hit = hit_sphere(view.C_stator_mm, view.rays(uv), R1)
            p_rotor = p_stator @ R / R1  # R^T p, row-wise
            ink = ink_mask(p_rotor, g, R1)
            rho = np.where(ink, g.line_reflectance, g.background_reflectance) * hit
            out[r0 : r0 + len(rows)] = rho.mean(axis=-1)
        return out

    def frames(self, R_stator_from_rotor: np.ndarray, frame_index: int = 0) -> dict[str, np.ndarray]:
        """Digital frames ``{sensor: (h, w) uint8|uint16}`` at a pose (or exposure poses):
        the traced reflectance through gridvision's image formation
        (:class:`gridvision.render.ImageFormation`: gain, vignetting, offset, defocus, noise,
        rounding), noise seeded per (frame, sensor) as ``[noise] seed`` documents."""
        from ..render.imaging import ImageFormation

        refl = self.reflectance(R_stator_from_rotor)
        out = {}
        for s, cam in enumerate(self.rig.cameras):
            rng = np.random.default_rng(np.random.SeedSequence([self.rig.noise.seed, frame_index, s]))
            form = ImageFormation(self.rig, cam, self.windows[cam.name])
            out[cam.name] = form(refl[cam.name].astype(np.float32), rng)
        return out


def write_recording(
    rig: Rig,
    trajectory,
    out_dir: str | Path,
    *,
    samples: int = DEFAULT_SAMPLES,
    force: bool = False,
    command: str = "",
    progress=None,
) -> Path:
    """Trace every frame of ``trajectory`` (a :class:`gridvision.motion.trajectory.Trajectory`)
    into ``out_dir`` in ``gridvision render``'s layout: ``<sensor>/NNNNNN.png``, ``truth.csv``,
    ``rig.toml`` (with exact uncertainty: it is the frames' truth), ``schema.md`` and
    ``dataset.json`` (``backend`` ``"raytrace"``).  Built under a hidden name and renamed into
    place when complete (:func:`gridvision.io.staged_directory`).  ``progress``: called with
    the number of frames done after each frame.  Returns the folder."""
    t0 = time.perf_counter()
    tracer = RayTracer(rig, samples)
    names = [v.name for v in tracer.views]
    n = len(trajectory)
    with gio.staged_directory(out_dir, force=force) as tmp:
        for name in names:
            (tmp / name).mkdir()
        for i in range(n):
            poses = trajectory.exposure_poses(i, rig.blur.exposure_s, rig.blur.motion_samples)
            for name, img in tracer.frames(poses, frame_index=i).items():
                gio.write_frame(gio.frame_path(tmp, name, i), img)
            if progress is not None:
                progress(i + 1)
        gio.write_truth(tmp / "truth.csv", trajectory.t_s, trajectory.R_stator_from_rotor, trajectory.label)
        gio.atomic_write_text(tmp / "rig.toml", rig_to_toml(dataclasses.replace(rig, uncertainty=EXACT)))
        gio.atomic_write_text(tmp / "schema.md", resources.files("gridvision").joinpath("schema.md").read_text())
        rate = float(f"{1.0 / np.median(np.diff(trajectory.t_s)):.9g}") if n > 1 else None
        meta = {
            "format": gio.DATASET_FORMAT,
            "gridvision_version": __version__,
            "rig": rig.name,
            "backend": BACKEND,
            "samples_per_pixel": tracer.samples**2,
            "frames": n,
            "frame_rate_hz": rate,
            "command": command,
            "seconds": round(time.perf_counter() - t0, 3),
            "sensors": [
                {
                    "name": v.name,
                    "width_px": v.width_px,
                    "height_px": v.height_px,
                    "bit_depth": rig.camera(v.name).spec.bit_depth,
                    "window": str(Window.full(v.width_px, v.height_px)),
                    "frame_pattern": f"{v.name}/{{frame:06d}}.png",
                }
                for v in tracer.views
            ],
        }
        gio.atomic_write_text(tmp / "dataset.json", json.dumps(meta, indent=2, allow_nan=False) + "\n")
    return Path(out_dir)
