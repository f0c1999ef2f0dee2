"""pyrender backend: the grid sphere as a textured trimesh UV sphere, rendered offscreen.

Headless through OSMesa on a CPU machine (``PYOPENGL_PLATFORM=osmesa``, Debian ``libosmesa6``)
and EGL where a GPU render node is present (``/dev/dri/renderD*`` or ``/dev/nvidia0``); an
explicit ``PYOPENGL_PLATFORM`` wins.  Scene options (``[render]``): Lambertian lighting from a
point light at the camera, a shaft along +u, the cover shell's opening around P.  The camera is a
pyrender ``IntrinsicsCamera`` matching the CCD; pyrender cameras use OpenGL axes (x right, y up,
z backward), so the camera pose is ``R_stator_from_cam @ R_GL_FROM_CV``
(:data:`gridvision.core.conventions.R_GL_FROM_CV`).  OpenGL puts pixel centres at i + 0.5 where
gridvision puts them at i, hence the half-pixel shift of the principal point.

The texture is parameterised by the grid angles: t = 1 - alpha / pi (rows, alpha 0 at the top
of the image array, which pyrender flips on upload) and s = beta / (period * d_beta), repeated
(``GL_REPEAT``) every ``period`` beta cells, where the period is that of the line coding
(1 cell for a plain grid).  This keeps texels small (about 0.02 deg) without a huge texture.
Accuracy is bounded by the tessellation (chord error R (1 - cos(pi / N))), by bilinear
texture sampling and by 8-bit texels; the exact backend is the reference.
"""

from __future__ import annotations

import os

import numpy as np

from ..core.conventions import R_GL_FROM_CV
from ..rig import pattern
from ..rig.camera import Camera
from ..rig.spec import Rig
from ..rig.window import Window
from .exact import sample_offsets

__all__ = ["MeshRenderer", "grid_sphere_mesh", "grid_texture"]

MAX_TEXTURE_PX = 8192


def _ensure_platform():
    """Pick the headless OpenGL platform once per process, unless the user set one."""
    if "PYOPENGL_PLATFORM" not in os.environ:
        import glob

        gpu = glob.glob("/dev/dri/renderD*") or os.path.exists("/dev/nvidia0")
        os.environ["PYOPENGL_PLATFORM"] = "egl" if gpu else "osmesa"


def _srgb_from_linear(x: np.ndarray) -> np.ndarray:
    """sRGB encoding, the inverse of pyrender's srgb_to_linear in its lit shader."""
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.clip(x, 0, None), 1 / 2.4) - 0.055)


def grid_texture(rig: Rig) -> tuple[np.ndarray, int]:
    """Texture ``(H, W)`` float32 reflectance and its beta period in cells.

    Rows: alpha from 0 (row 0) to pi; columns: ``period`` beta cells.  Each texel is prefiltered
    over its own alpha extent.
    """
    g = rig.grid
    table = pattern.line_table(g)
    if np.ptp(table.beta_reflectance) == 0 and np.ptp(table.beta_half_width_mm) == 0:
        period = 1
    elif g.coding.kind == "coarse_fine" and g.n_beta_lines % g.coding.every == 0:
        period = g.coding.every
    else:
        period = g.n_beta_lines
    h = MAX_TEXTURE_PX
    d_tex = np.pi / h
    per_cell = max(4, min(int(np.ceil(np.deg2rad(g.d_beta_deg) / d_tex)), MAX_TEXTURE_PX // period))
    w = per_cell * period
    a = ((np.arange(h) + 0.5) * d_tex)[:, None]
    b = ((np.arange(w) + 0.5) * (period * np.deg2rad(g.d_beta_deg) / w))[None, :]
    A, B = np.broadcast_arrays(a, b)
    foot = np.float64(0.5 * d_tex * rig.radius_mm)
    tex = pattern.reflectance(A, B, foot, g, rig.radius_mm, table)
    if rig.render.mesh_opening_deg > 0:
        tex = np.where(A < np.deg2rad(rig.render.mesh_opening_deg), 0.0, tex)
    return tex.astype(np.float32), period


def grid_sphere_mesh(rig: Rig, segments: int, period: int):
    """UV sphere in rotor coordinates with its poles on +-u, ``(positions, texcoords, faces)``.

    ``segments`` meridians (the seam is duplicated so texture coordinates do not wrap) and
    ``segments // 2`` rings.
    """
    from ..core.conventions import direction_from_rotor_alpha_beta

    n_a, n_b = segments // 2, segments
    a = np.linspace(0.0, np.pi, n_a + 1)
    b = np.linspace(0.0, 2 * np.pi, n_b + 1)
    A, B = np.meshgrid(a, b, indexing="ij")
    pos = direction_from_rotor_alpha_beta(A, B).reshape(-1, 3) * rig.radius_mm
    cells_total = rig.grid.n_beta_lines / period
    uv = np.stack([B.ravel() / (2 * np.pi) * cells_total, 1.0 - A.ravel() / np.pi], axis=1)
    i, j = np.meshgrid(np.arange(n_a), np.arange(n_b), indexing="ij")
    v00 = (i * (n_b + 1) + j).ravel()
    v01, v10 = v00 + 1, v00 + (n_b + 1)
    v11 = v10 + 1
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    # outward winding: (v10 - v00) x (v11 - v00) must point away from the centre
    p = pos[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = np.einsum("ij,ij->i", n, p.mean(axis=1)) < 0
    faces[flip] = faces[flip][:, ::-1]
    area = np.linalg.norm(n, axis=1)
    return pos.astype(np.float32), uv.astype(np.float32), faces[area > 1e-12]


def _lens_maps(camera: Camera, window: Window, n: int, m: int):
    """cv2.remap maps from the window's n x n samples per pixel (distorted image) to a pinhole
    render at m samples per pixel, and that render's extent (u0, v0, width, height) in pinhole
    pixels.  Each sample's ray is the lens model's exact inverse (Camera.normalised); what is
    interpolated is the m-times supersampled pinhole render (bilinear), not a pixel-rate image."""
    h, w = window.shape
    o = (np.arange(n) + 0.5) / n - 0.5
    us = (window.col0 + np.arange(w)[:, None] + o[None, :]).ravel()
    vs = (window.row0 + np.arange(h)[:, None] + o[None, :]).ravel()
    uu, vv = np.meshgrid(us, vs)
    xy = camera.normalised(np.stack([uu, vv], -1))
    up = camera.fx_px * xy[..., 0] + camera.cx_px
    vp = camera.fy_px * xy[..., 1] + camera.cy_px
    u0 = np.floor(np.nanmin(up)) - 2.0
    v0 = np.floor(np.nanmin(vp)) - 2.0
    gw = int(np.ceil(np.nanmax(up) - u0)) + 3
    gh = int(np.ceil(np.nanmax(vp) - v0)) + 3
    # pinhole pixel u_p sits at render index (u_p - u0 + 0.5) m - 0.5
    map_x = ((up - u0 + 0.5) * m - 0.5).astype(np.float32)
    map_y = ((vp - v0 + 0.5) * m - 0.5).astype(np.float32)
    return (np.nan_to_num(map_x, nan=-10.0), np.nan_to_num(map_y, nan=-10.0)), (u0, v0, gw, gh)


class MeshRenderer:
    """Reflectance images of one camera's window through pyrender (same interface as
    :class:`gridvision.render.exact.ExactRenderer`)."""

    def __init__(self, rig: Rig, camera: Camera, window: Window | None = None):
        _ensure_platform()
        import pyrender
        from pyrender.constants import GLTF

        self.rig = rig
        self.camera = camera
        self.window = (window or Window.full(camera.width_px, camera.height_px)).check_fits(
            camera.width_px, camera.height_px
        )
        self.n = int(round(np.sqrt(rig.render.samples_per_pixel)))
        sample_offsets(rig.render.samples_per_pixel)  # validates the square
        h, w = self.window.shape
        tex, period = grid_texture(rig)
        pos, uv, faces = grid_sphere_mesh(rig, rig.render.mesh_segments, period)
        lit = rig.render.mesh_lighting == "lit"
        # the lit shader decodes sRGB textures to linear; the flat one samples them as they are
        tex8 = _srgb_from_linear(tex) if lit else tex
        rgb = np.repeat(np.clip(np.rint(tex8 * 255.0), 0, 255).astype(np.uint8)[..., None], 3, -1)
        sampler = pyrender.Sampler(
            magFilter=GLTF.LINEAR, minFilter=GLTF.LINEAR_MIPMAP_LINEAR, wrapS=GLTF.REPEAT, wrapT=GLTF.CLAMP_TO_EDGE
        )
        texture = pyrender.Texture(source=rgb, source_channels="RGB", sampler=sampler)
        material = pyrender.MetallicRoughnessMaterial(
            baseColorFactor=[1.0, 1.0, 1.0, 1.0], baseColorTexture=texture, metallicFactor=0.0, roughnessFactor=1.0
        )
        normals = pos / np.linalg.norm(pos, axis=1, keepdims=True)
        prim = pyrender.Primitive(
            positions=pos, normals=normals, texcoord_0=uv, indices=faces.astype(np.uint32), material=material
        )
        ambient = [0.0, 0.0, 0.0] if lit else [1.0, 1.0, 1.0]
        self.scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 1.0], ambient_light=ambient)
        self.sphere_node = self.scene.add(pyrender.Mesh([prim]), pose=np.eye(4))
        if rig.render.mesh_shaft_radius_mm > 0:
            import trimesh

            L = rig.render.mesh_shaft_length_mm
            shaft = trimesh.creation.cylinder(
                radius=rig.render.mesh_shaft_radius_mm, height=L + rig.radius_mm, sections=64
            )
            # trimesh cylinders run along z, centred: move to u in [0, R1 + L]
            T_u = np.array([[0, 0, 1, (L + rig.radius_mm) / 2], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1.0]])
            shaft.apply_transform(T_u)
            black = pyrender.MetallicRoughnessMaterial(
                baseColorFactor=[0.02, 0.02, 0.02, 1.0], metallicFactor=0.0, roughnessFactor=1.0
            )
            self.shaft_node = self.scene.add(
                pyrender.Mesh.from_trimesh(shaft, material=black), parent_node=self.sphere_node
            )
        n = self.n
        # the GL camera is a pinhole: render its image at n x n samples per pixel over the
        # window (u0, v0: pinhole pixel of the render's first sample row and column); with a
        # distorting lens, over the undistorted footprint of the window at twice that density,
        # then resampled at each sample's undistorted place (_lens_maps)
        self._maps = None
        m = n
        u0, v0, gw, gh = float(self.window.col0), float(self.window.row0), w, h
        if camera.distorted:
            m = 2 * n
            self._maps, (u0, v0, gw, gh) = _lens_maps(camera, self.window, n, m)
        cam = pyrender.IntrinsicsCamera(
            fx=camera.fx_px * m,
            fy=camera.fy_px * m,
            cx=(camera.cx_px - u0 + 0.5) * m,
            cy=(camera.cy_px - v0 + 0.5) * m,
            znear=max(1e-3, camera.spec.working_distance_mm * 0.5),
            zfar=camera.spec.working_distance_mm + 3.0 * rig.radius_mm,
        )
        T = np.eye(4)
        T[:3, :3] = camera.R_stator_from_cam @ R_GL_FROM_CV
        T[:3, 3] = camera.center_stator_mm
        self.scene.add(cam, pose=T)
        self._flags = pyrender.RenderFlags.FLAT
        self._scale = 1.0
        if lit:
            # pyrender's point light falls off as intensity / d^2 and its Lambertian BRDF is
            # albedo / pi: pi d^2 at the working distance makes the optical centre ~ albedo
            d = camera.spec.working_distance_mm
            self.scene.add(pyrender.PointLight(color=np.ones(3), intensity=np.pi * d * d), pose=T)
            self._flags = pyrender.RenderFlags.NONE
        self.renderer = pyrender.OffscreenRenderer(gw * m, gh * m)
        if lit:
            self._scale = self._calibrate()
        self.shape = (h, w)

    def reflectance(self, R_stator_from_rotor: np.ndarray) -> np.ndarray:
        """Mean reflectance per pixel, ``(h, w)`` float32 (0 where the sphere is not seen)."""
        T = np.eye(4)
        T[:3, :3] = np.asarray(R_stator_from_rotor, float)
        self.scene.set_pose(self.sphere_node, T)
        color = self.renderer.render(self.scene, flags=self._flags)[0]
        g = color[..., 0].astype(np.float32) / np.float32(255.0)
        if self.rig.render.mesh_lighting == "lit":
            # the lit shader writes pow(linear, 1 / 2.2); undo it, then scale so that a surface
            # facing the camera at the optical centre matches its flat reflectance
            g = np.power(g, np.float32(2.2)) * np.float32(self._scale)
        if self._maps is not None:
            import cv2

            g = cv2.remap(
                g, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0
            )
        h, w = self.shape
        return g.reshape(h, self.n, w, self.n).mean(axis=(1, 3), dtype=np.float32)

    def _calibrate(self) -> float:
        """Scale of the lit render: flat reflectance over lit radiance on background pixels
        around the image centre at the rest pose (one reference render per renderer)."""
        import pyrender

        T = np.eye(4)
        self.scene.set_pose(self.sphere_node, T)
        lit = self.renderer.render(self.scene, flags=self._flags)[0][..., 0] / 255.0
        flat = self.renderer.render(self.scene, flags=pyrender.RenderFlags.FLAT)[0][..., 0] / 255.0
        lin = np.power(lit, 2.2)
        h, w = lit.shape
        c = (slice(h // 2 - h // 8, h // 2 + h // 8), slice(w // 2 - w // 8, w // 2 + w // 8))
        # the flat render of an sRGB-encoded texture: decode it to reflectance
        refl = np.where(flat <= 0.04045, flat / 12.92, ((flat + 0.055) / 1.055) ** 2.4)
        mask = refl[c] > 0.5
        return float(np.median(refl[c][mask]) / np.median(lin[c][mask])) if mask.any() else 1.0

    def close(self):
        """Release the offscreen OpenGL context."""
        if self.renderer is not None:
            self.renderer.delete()
            self.renderer = None
