"""Camera geometry of one mounted sensor: a pinhole with non-square pixels whose optical axis
passes through the sphere centre (design notes sec. 3), placed by a
:class:`gridvision.rig.SensorSpec`.

Pixel convention (used by every module): ``uv_px = (u, v) = (column, row)``, **integer
coordinates at pixel centres**, origin at the centre of the top-left pixel.  Camera frame:
x right, y down, z forward (OpenCV).
"""

from __future__ import annotations

import numpy as np

__all__ = ["Camera", "check_view", "placement_direction"]


class Camera:
    """Pinhole model of one mounted sensor (design notes sec. 3).

    The pinhole sits at ``center_stator_mm = (R1 + working_distance) * q`` where q is the unit
    direction of the optical centre Q on the sphere; the optical axis z points at the sphere
    centre.  For the XY-plane placement the image y axis (down) is -Z, so the image H axis runs
    along the XY-plane as the patent's method needs; XZ-placed sensors are the same frame
    turned 90 deg about X (y down = +Y, H along the XZ-plane).
    """

    def __init__(self, spec, radius_mm: float):
        self.spec = spec
        self.radius_mm = float(radius_mm)
        q = placement_direction(spec)
        self.q_stator = q
        self.center_stator_mm = (radius_mm + spec.working_distance_mm) * q
        z = -q
        if spec.plane == "XY":
            down = np.array([0.0, 0.0, -1.0])
        elif spec.plane == "XZ":
            down = np.array([0.0, 1.0, 0.0])
        else:
            down = np.array([0.0, 0.0, -1.0]) if abs(q[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
        y = down - (down @ z) * z
        y /= np.linalg.norm(y)
        x = np.cross(y, z)
        r = np.deg2rad(spec.roll_deg)
        x, y = np.cos(r) * x + np.sin(r) * y, -np.sin(r) * x + np.cos(r) * y
        self.R_stator_from_cam = np.stack([x, y, z], axis=1)
        self.fx_px = spec.focal_length_mm / (spec.pixel_pitch_h_um * 1e-3)
        self.fy_px = spec.focal_length_mm / (spec.pixel_pitch_v_um * 1e-3)
        if spec.principal_point_px is None:
            self.cx_px = (spec.width_px - 1) / 2.0
            self.cy_px = (spec.height_px - 1) / 2.0
        else:
            self.cx_px, self.cy_px = map(float, spec.principal_point_px)
        self.width_px = spec.width_px
        self.height_px = spec.height_px
        d = np.linalg.norm(self.center_stator_mm)
        if d <= radius_mm:
            raise ValueError(f"sensor {spec.name}: pinhole inside the sphere")

    @property
    def name(self) -> str:
        """The sensor's name (from its spec)."""
        return self.spec.name

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsics (pixel-centre convention)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px],
                         [0.0, 0.0, 1.0]])

    def project(self, p_stator_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stator-frame points ``(..., 3)`` -> (``uv_px (..., 2)``, depth_mm ``(...)``)."""
        p_cam = (np.asarray(p_stator_mm, float) - self.center_stator_mm) @ self.R_stator_from_cam
        z = p_cam[..., 2]
        uv = np.stack([self.fx_px * p_cam[..., 0] / z + self.cx_px,
                       self.fy_px * p_cam[..., 1] / z + self.cy_px], axis=-1)
        return uv, z

    def rays(self, uv_px: np.ndarray) -> np.ndarray:
        """Unit stator-frame ray directions ``(..., 3)`` through pixel positions ``(..., 2)``."""
        uv = np.asarray(uv_px, float)
        d_cam = np.stack([(uv[..., 0] - self.cx_px) / self.fx_px,
                          (uv[..., 1] - self.cy_px) / self.fy_px, np.ones(uv.shape[:-1])], -1)
        d = d_cam @ self.R_stator_from_cam.T
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def intersect_sphere(self, uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Near hit of pixel rays with the sphere -> (``p_stator_mm (..., 3)``, range_mm).

        Rays that miss give NaN.
        """
        d = self.rays(uv_px)
        c = self.center_stator_mm
        b = d @ c
        disc = b * b - (c @ c - self.radius_mm**2)
        t = -b - np.sqrt(np.where(disc >= 0, disc, np.nan))
        return c + t[..., None] * d, t

    def visible(self, p_stator_mm: np.ndarray) -> np.ndarray:
        """True where a sphere point faces the pinhole and projects inside the image."""
        p = np.asarray(p_stator_mm, float)
        facing = np.einsum("...i,...i", p, self.center_stator_mm - p) > 0
        uv, z = self.project(p)
        inside = ((uv[..., 0] >= -0.5) & (uv[..., 0] <= self.width_px - 0.5)
                  & (uv[..., 1] >= -0.5) & (uv[..., 1] <= self.height_px - 0.5) & (z > 0))
        return facing & inside


def check_view(cam: Camera, grid) -> None:
    """Refuse a sensor that could never measure the grid: its image holds no part of the sphere,
    the grid's lines are closer than 2 px (unresolvable), or its field is under half a grid cell
    across (most frames would hold no node).  The message names the sensor and the figures."""
    s = cam.spec
    name = f"sensor {s.name}"
    u = np.linspace(-0.5, cam.width_px - 0.5, 17)
    v = np.linspace(-0.5, cam.height_px - 0.5, 17)
    uv = np.stack(np.meshgrid(u, v), -1)
    _, range_to_hit_mm = cam.intersect_sphere(uv)
    hit = np.isfinite(range_to_hit_mm)
    if not hit.any():
        raise ValueError(f"{name}: its image holds no part of the sphere (principal point "
                         f"({cam.cx_px:g}, {cam.cy_px:g}) px on a {cam.width_px} x {cam.height_px} px image, "
                         f"pinhole {s.working_distance_mm:g} mm from the surface): every frame would give "
                         f"0 line points; check principal_point_px")
    # scale where the view meets the sphere nearest the image centre, pixels per mm of surface
    d2 = (uv[..., 0] - (cam.width_px - 1) / 2) ** 2 + (uv[..., 1] - (cam.height_px - 1) / 2) ** 2
    k = np.unravel_index(np.argmin(np.where(hit, d2, np.inf)), d2.shape)
    range_mm = float(range_to_hit_mm[k])
    px_per_mm = min(cam.fx_px, cam.fy_px) / range_mm
    cell_mm = cam.radius_mm * np.deg2rad(min(grid.d_alpha_deg, grid.d_beta_deg))
    cell_px = cell_mm * px_per_mm
    if cell_px < 2.0:
        raise ValueError(f"{name}: a grid cell ({cell_mm:.3g} mm) is {cell_px:.2g} px across at "
                         f"{range_mm:.4g} mm from the pinhole: lines closer than 2 px cannot be told apart, "
                         f"so every frame would give 0 line points; move the sensor closer "
                         f"(working_distance_mm = {s.working_distance_mm:g}) or use a longer lens")
    field_mm = max(cam.width_px / cam.fx_px, cam.height_px / cam.fy_px) * range_mm
    if field_mm < 0.5 * cell_mm:
        raise ValueError(f"{name}: its field of view ({field_mm:.3g} mm across) is under half a grid "
                         f"cell ({cell_mm:.3g} mm): most frames would hold no grid node; move the sensor "
                         f"back (working_distance_mm = {s.working_distance_mm:g}) or use a shorter lens")


def placement_direction(spec) -> np.ndarray:
    """Unit stator direction ``(3,)`` of a sensor's optical centre Q from its spec (plane and
    angle, deg, or an explicit direction)."""
    a = np.deg2rad(spec.angle_deg)
    if spec.plane == "XY":
        q = np.array([np.cos(a), np.sin(a), 0.0])
    elif spec.plane == "XZ":
        q = np.array([np.cos(a), 0.0, np.sin(a)])
    else:
        q = np.asarray(spec.direction, float)
    return q / np.linalg.norm(q)
