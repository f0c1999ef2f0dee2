"""Exact ray-traced renderer: analytic sphere, grid evaluated in rotor coordinates.

Every sample ray of a pixel meets the analytic sphere (no tessellation); with a distorting lens
each sample's ray is the exact inverse of the lens model at the sample's position
(:meth:`gridvision.rig.camera.Camera.rays`), so distortion is applied exactly, per sample.  Because the sensor is
fixed on the stator and the sphere is rotation-invariant, the stator-frame hit points, ranges
and footprints of all samples are pose-independent and computed once per (camera, window);
a frame then costs one 3x3 rotation of the hit points into rotor coordinates and the grid
evaluation (:func:`gridvision.rig.pattern.reflectance`).  For a plain grid with box lines (the
presets) that is one compiled, vectorised float32 pass over the samples
(:func:`gridvision.core.kernels.grid_box_reflectance`: rotation, grid angles, prefiltered ink and
the pixel mean, without a temporary array per step); other grids go through numpy.
"""

from __future__ import annotations

import numpy as np

from ..core import kernels as _k
from ..rig import pattern
from ..rig.camera import Camera
from ..rig.spec import Rig
from ..rig.window import Window

__all__ = ["ExactRenderer", "sample_offsets"]


def sample_offsets(samples_per_pixel: int) -> np.ndarray:
    """``(n*n, 2)`` stratified (u, v) offsets of the samples within a pixel, in px."""
    n = int(round(np.sqrt(samples_per_pixel)))
    if n * n != samples_per_pixel:
        raise ValueError(f"samples_per_pixel must be a square (1, 4, 9, ...), got {samples_per_pixel}")
    o = (np.arange(n) + 0.5) / n - 0.5
    du, dv = np.meshgrid(o, o, indexing="xy")
    return np.stack([du.ravel(), dv.ravel()], axis=1)


class ExactRenderer:
    """Reflectance images of one camera's window.

    Parameters
    ----------
    rig : Rig
    camera : Camera
    window : Window, optional
        Rows/columns to render (inclusive); default the full frame.
    """

    def __init__(self, rig: Rig, camera: Camera, window: Window | None = None):
        self.rig = rig
        self.camera = camera
        self.window = (window or Window.full(camera.width_px, camera.height_px)).check_fits(
            camera.width_px, camera.height_px
        )
        self.table = pattern.line_table(rig.grid)
        spp = rig.render.samples_per_pixel
        off = sample_offsets(spp)
        h, w = self.window.shape
        vv, uu = np.mgrid[self.window.row0 : self.window.row1 + 1, self.window.col0 : self.window.col1 + 1]
        # sample order (h, w, spp): the pixel mean is a reshape and a mean over the last axis
        uv = np.stack([uu, vv], -1)[:, :, None, :] + off[None, None, :, :]
        p, rng_mm = camera.intersect_sphere(uv)
        hit = np.isfinite(rng_mm)
        self.shape = (h, w)
        self.spp = spp
        self.hit = hit.reshape(-1)
        self.all_hit = bool(self.hit.all())
        R1 = rig.radius_mm
        p_unit = np.where(hit[..., None], p / R1, 0.0).reshape(-1, 3)
        # footprint: sample solid angle (pixel / spp) times range^2 over the incidence cosine
        d = camera.rays(uv)
        solid = camera.pixel_solid_angle(uv) / spp
        normal = np.where(hit[..., None], p / R1, 0.0)
        cos_inc = np.clip(-np.einsum("...i,...i", d, normal), 1e-3, 1.0)
        area = solid * np.where(hit, rng_mm, 0.0) ** 2 / cos_inc
        foot = 0.5 * np.sqrt(area)
        self.p_unit_stator_T = np.ascontiguousarray(p_unit.T, dtype=np.float32)  # (3, N)
        self.footprint_mm = np.where(self.hit, foot.reshape(-1), 1.0).astype(np.float32)
        g = rig.grid
        # plain grid, box lines: one compiled pass per frame (rotation, grid angles, prefiltered
        # ink, pixel mean; _kernels.grid_box_reflectance); otherwise pattern.reflectance
        self._fast = self.table.uniform and g.texture_amplitude == 0 and g.defect_count == 0 and g.line_profile == "box"
        self._consts = (
            np.float32(R1),
            np.float32(self.table.alpha_half_width_mm[0]),
            np.float32(np.deg2rad(g.d_alpha_deg)),
            np.float32(np.deg2rad(g.d_beta_deg)),
            np.float32(g.background_reflectance),
            np.float32(g.line_reflectance - g.background_reflectance),
        )
        self._tmp = np.empty(1024 * spp, np.float32)
        self._hit_f32 = self.hit.astype(np.float32)
        self._defect_tree = None  # built on the first frame of a grid with print defects

    def crop(self, window: Window) -> ExactRenderer:
        """A renderer of a sub-window of this one's, sharing nothing mutable: its per-sample
        hit points and footprints are this renderer's, cut out (no ray is traced again, so a
        crop costs a copy of the window's samples; renders equal this renderer's cut out)."""
        w = window.check_fits(self.camera.width_px, self.camera.height_px)
        me = self.window
        if w.row0 < me.row0 or w.row1 > me.row1 or w.col0 < me.col0 or w.col1 > me.col1:
            raise ValueError(f"crop {w} does not lie within the renderer's window {me}")
        rows = slice(w.row0 - me.row0, w.row1 - me.row0 + 1)
        cols = slice(w.col0 - me.col0, w.col1 - me.col0 + 1)
        h0, w0 = self.shape

        def cut(a):  # (..., h0 * w0 * spp) -> (..., h * w * spp), C-contiguous
            lead = a.shape[:-1]
            return a.reshape(lead + (h0, w0, self.spp))[..., rows, cols, :].reshape(lead + (-1,)).copy()

        out = object.__new__(ExactRenderer)
        out.__dict__.update(self.__dict__)
        out.window = w
        out.shape = w.shape
        out.hit = cut(self.hit)
        out.all_hit = bool(out.hit.all())
        out.p_unit_stator_T = cut(self.p_unit_stator_T)
        out.footprint_mm = cut(self.footprint_mm)
        out._hit_f32 = cut(self._hit_f32)
        out._tmp = np.empty_like(self._tmp)
        out._defect_tree = None  # over the crop's own samples
        return out

    def reflectance(self, R_stator_from_rotor: np.ndarray) -> np.ndarray:
        """Mean reflectance per pixel, ``(h, w)`` float32, for one pose."""
        if self._fast:
            out = np.empty(self.shape[0] * self.shape[1], np.float32)
            _k.grid_box_reflectance(
                self.p_unit_stator_T,
                _k.as_matrix(R_stator_from_rotor),
                self.footprint_mm,
                self._hit_f32,
                *self._consts,
                self.spp,
                out,
                self._tmp,
            )
            return out.reshape(self.shape)
        R = np.asarray(R_stator_from_rotor, np.float32)
        u, v, w = R.T @ self.p_unit_stator_T
        near = self._nearest_defects(R_stator_from_rotor)
        rho = self._general_eval(u, v, w, None if near is None else (near[0], self._defect_blot[near[1]]))
        if not self.all_hit:
            rho = np.where(self.hit, rho, 0.0).astype(np.float32)
        return rho.reshape(self.shape + (self.spp,)).mean(axis=-1, dtype=np.float32)

    def _nearest_defects(self, R_stator_from_rotor) -> tuple[np.ndarray, np.ndarray] | None:
        """Each sample's nearest print defect within its radius, ``(hit, index)`` into
        :func:`gridvision.rig.pattern.defects` (``pattern.reflectance``'s ``nearest_defect`` is
        ``(hit, blot[index])``), None without defects.  The samples' stator points are fixed, so a
        k-d tree over them is built once, and each frame asks it only for the samples near the
        defects turned into the stator frame (the few the window sees), rather than searching
        every sample among all defects."""
        g = self.rig.grid
        if g.defect_count == 0:
            return None
        from scipy.spatial import cKDTree

        R1 = self.rig.radius_mm
        if self._defect_tree is None:
            self._defect_pts = self.p_unit_stator_T.T.astype(np.float64) * R1  # missed samples at 0: never near
            self._defect_tree = cKDTree(self._defect_pts)
            self._defect_c_rotor, self._defect_blot = pattern.defects(g, R1)
        c = self._defect_c_rotor @ np.asarray(R_stator_from_rotor, np.float64).T  # stator mm
        near = self._defect_tree.query_ball_point(c, r=g.defect_radius_mm)
        counts = np.fromiter((len(x) for x in near), int, len(near))
        hit = np.zeros(self.hit.size, bool)
        idx = np.zeros(self.hit.size, np.intp)
        if counts.sum():
            sample = np.concatenate([np.asarray(x, np.intp) for x in near if len(x)])
            defect = np.repeat(np.arange(len(near)), counts)
            d = np.linalg.norm(self._defect_pts[sample] - c[defect], axis=1)
            order = np.lexsort((d, sample))  # by sample, nearest first
            first = np.ones(len(order), bool)
            first[1:] = sample[order][1:] != sample[order][:-1]
            pick = order[first]
            hit[sample[pick]] = True
            idx[sample[pick]] = defect[pick]
        return hit, idx

    def _general_eval(self, u, v, w, nearest_defect=None):
        u64 = u.astype(np.float64)
        rho = np.hypot(v, w).astype(np.float64)
        alpha = np.arctan2(rho, u64)
        beta = np.mod(np.arctan2(w, v).astype(np.float64), 2 * np.pi)
        p = None
        if self.rig.grid.texture_amplitude > 0:
            p = np.stack([u, v, w], -1).astype(np.float64) * self.rig.radius_mm
        return pattern.reflectance(
            alpha,
            beta,
            self.footprint_mm.astype(np.float64),
            self.rig.grid,
            self.rig.radius_mm,
            self.table,
            p_rotor_mm=p,
            nearest_defect=nearest_defect,
        ).astype(np.float32)
