"""Camera geometry of one mounted sensor: a pinhole with non-square pixels, OpenCV's lens
distortion, and a 6-DOF mounting pose on the stator (design notes sec. 3), placed by a
:class:`gridvision.rig.SensorSpec`.

Pixel convention (used by every module): ``uv_px = (u, v) = (column, row)``, **integer
coordinates at pixel centres**, origin at the centre of the top-left pixel.  Camera frame:
x right, y down, z forward (OpenCV).

Lens models (OpenCV's, so a ``cv2.calibrateCamera`` result drops in): a camera-frame point
(X, Y, Z) has normalised coordinates (x, y) = (X/Z, Y/Z); the lens moves them to (x_d, y_d)
(:func:`distort`) and ``u = fx x_d + cx``, ``v = fy y_d + cy``.  ``pinhole``: the
radial-tangential model with (k1, k2, p1, p2, k3); ``fisheye``: cv2.fisheye's equidistant model
with (k1, k2, k3, k4).  :func:`undistort` inverts it by Newton's method to machine precision (not
OpenCV's fixed five iterations, which leave ~1e-4 px at k1 = -0.15 in the corners).
"""

from __future__ import annotations

import numpy as np

from ..core.conventions import exp_so3

__all__ = ["Camera", "CameraModel", "check_view", "placement_direction", "distort", "undistort", "LENS_MODELS"]

LENS_MODELS = ("pinhole", "fisheye")


def _coeffs(lens: str, distortion) -> np.ndarray:
    """Distortion coefficients padded to 5 (pinhole: k1 k2 p1 p2 k3) or 4 (fisheye: k1..k4)."""
    n = 5 if lens == "pinhole" else 4
    d = np.zeros(n)
    d[: len(distortion)] = distortion
    return d


def distort(xy: np.ndarray, lens: str, coeffs) -> np.ndarray:
    """Undistorted normalised image coordinates ``(..., 2)`` -> distorted ones (OpenCV's model:
    ``cv2.projectPoints`` for pinhole, ``cv2.fisheye.projectPoints`` for fisheye)."""
    xy = np.asarray(xy, float)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    if lens == "pinhole":
        k1, k2, p1, p2, k3 = _coeffs(lens, coeffs)
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], -1)
    k1, k2, k3, k4 = _coeffs(lens, coeffs)
    r = np.sqrt(r2)
    th = np.arctan(r)
    t2 = th * th
    thd = th * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    scale = np.where(r > 1e-12, thd / np.where(r > 1e-12, r, 1.0), 1.0)
    return xy * scale[..., None]


def undistort(xy_d: np.ndarray, lens: str, coeffs, iterations: int = 20) -> np.ndarray:
    """Inverse of :func:`distort` ``(..., 2)`` by Newton's method from the distorted point (exact
    to ~1e-15 for any distortion whose map is monotone over the image), at most ``iterations``
    steps, fewer once a point's step is below 1e-15; compiled
    (:func:`gridvision.core.kernels.undistort_points`).  Points where Newton does not converge
    (outside the model's monotone range) come back NaN."""
    if lens not in LENS_MODELS:
        raise ValueError(f"lens {lens!r}: expected one of {', '.join(LENS_MODELS)}")
    xy_d = np.asarray(xy_d, float)
    if not np.any(coeffs):
        return xy_d.copy()
    from ..core import kernels as _k  # numba: imported by the first distorted lens, not with the package

    d = _coeffs(lens, coeffs)
    flat = np.ascontiguousarray(xy_d.reshape(-1, 2))
    out = _k.undistort_points(flat, 2 if lens == "fisheye" else 1, np.pad(d, (0, 5 - len(d))), int(iterations))
    return out.reshape(xy_d.shape)


def _distortion_jacobian_det(xy: np.ndarray, lens: str, coeffs, h: float = 1e-7) -> np.ndarray:
    """det d(x_d, y_d)/d(x, y) ``(...)``: the lens's local area magnification."""
    xy = np.asarray(xy, float)
    ex = np.array([h, 0.0])
    ey = np.array([0.0, h])
    jx = (distort(xy + ex, lens, coeffs) - distort(xy - ex, lens, coeffs)) / (2 * h)
    jy = (distort(xy + ey, lens, coeffs) - distort(xy - ey, lens, coeffs)) / (2 * h)
    return jx[..., 0] * jy[..., 1] - jx[..., 1] * jy[..., 0]


def _r2_limit(cam) -> float:
    """Squared undistorted radius beyond which a point is taken as outside the image: 1.5x the
    image border's radius, and never past where the lens's radial map stops increasing (where a
    polynomial model folds back).  Infinite for an ideal lens."""
    if not cam.distorted:
        return float("inf")
    r = np.linspace(0.0, 10.0, 20001)[1:]
    if cam.lens == "fisheye":
        r = r[np.arctan(r) < np.pi / 2 - 1e-6]
    rd = np.hypot(*np.moveaxis(distort(np.stack([r, np.zeros_like(r)], -1), cam.lens, cam.dist_coeffs), -1, 0))
    falls = np.nonzero(np.diff(rd) <= 0)[0]
    r_turn = r[falls[0]] if len(falls) else np.inf
    w, h = cam.width_px, cam.height_px
    border = np.concatenate(
        [np.stack([np.linspace(-0.5, w - 0.5, 64), np.full(64, y)], -1) for y in (-0.5, h - 0.5)]
        + [np.stack([np.full(64, x), np.linspace(-0.5, h - 0.5, 64)], -1) for x in (-0.5, w - 0.5)]
    )
    xy = np.stack([(border[:, 0] - cam.cx_px) / cam.fx_px, (border[:, 1] - cam.cy_px) / cam.fy_px], -1)
    und = undistort(xy, cam.lens, cam.dist_coeffs)
    if not np.all(np.isfinite(und)):
        raise ValueError(
            f"sensor {cam.spec.name}: the {cam.lens} distortion {list(cam.spec.distortion)} "
            f"folds back inside the image (not invertible there); check its coefficients"
        )
    r_border = float(np.sqrt((und * und).sum(-1).max()))
    return float(min(r_turn * 0.999, 1.5 * r_border) ** 2)


def _rotation_from_vector(rv: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(rv))
    if th < 1e-15:
        return np.eye(3)
    k = rv / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


class Camera:
    """One mounted sensor: pinhole, lens distortion and mounting pose (design notes sec. 3).

    Nominal placement: the pinhole sits at ``(R1 + working_distance) * q`` where q is the unit
    direction of the sensor's nominal optical centre on the sphere, with the optical axis z at
    the sphere centre.  For the XY-plane placement the image y axis (down) is -Z, so the image H
    axis runs along the XY-plane as the patent's method needs; XZ-placed sensors are the same
    frame turned 90 deg about X (y down = +Y, H along the XZ-plane).  The spec's
    ``mount_rotation_deg`` and ``mount_offset_mm`` then move the camera in its nominal frame (a
    real mounting error), so the axis need not pass through the centre; ``q_stator`` is where
    the optical axis meets the sphere (the optical centre Q of the patent's method).
    """

    def __init__(self, spec, radius_mm: float):
        self.spec = spec
        self.radius_mm = float(radius_mm)
        q = placement_direction(spec)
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
        R_nominal = np.stack([x, y, z], axis=1)
        self.R_stator_from_nominal_cam = R_nominal
        mount = _rotation_from_vector(np.deg2rad(np.asarray(spec.mount_rotation_deg, float)))
        self.R_stator_from_cam = R_nominal @ mount
        self.center_stator_mm = (radius_mm + spec.working_distance_mm) * q + R_nominal @ np.asarray(
            spec.mount_offset_mm, float
        )
        if spec.focal_px is not None:
            self.fx_px, self.fy_px = map(float, spec.focal_px)
        else:
            self.fx_px = spec.focal_length_mm / (spec.pixel_pitch_h_um * 1e-3)
            self.fy_px = spec.focal_length_mm / (spec.pixel_pitch_v_um * 1e-3)
        if spec.principal_point_px is None:
            self.cx_px = (spec.width_px - 1) / 2.0
            self.cy_px = (spec.height_px - 1) / 2.0
        else:
            self.cx_px, self.cy_px = map(float, spec.principal_point_px)
        self.width_px = spec.width_px
        self.height_px = spec.height_px
        self.lens = spec.lens
        self.dist_coeffs = _coeffs(spec.lens, spec.distortion)
        self.distorted = bool(np.any(self.dist_coeffs))
        d = np.linalg.norm(self.center_stator_mm)
        if d <= radius_mm:
            raise ValueError(f"sensor {spec.name}: pinhole inside the sphere")
        axis = self.R_stator_from_cam[:, 2]
        b = axis @ self.center_stator_mm
        disc = b * b - (d * d - radius_mm**2)
        if disc < 0 or b > 0:
            raise ValueError(
                f"sensor {spec.name}: the optical axis misses the sphere (mount_rotation_deg "
                f"{list(spec.mount_rotation_deg)}, mount_offset_mm {list(spec.mount_offset_mm)})"
            )
        hit = self.center_stator_mm + (-b - np.sqrt(disc)) * axis
        self.q_stator = hit / np.linalg.norm(hit)
        self.r2_limit = _r2_limit(self)

    @property
    def name(self) -> str:
        """The sensor's name (from its spec)."""
        return self.spec.name

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsics (pixel-centre convention)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def opencv_distortion(self) -> np.ndarray:
        """Distortion coefficients as OpenCV takes them (``distCoeffs`` of cv2.projectPoints for
        the pinhole lens, ``D`` of cv2.fisheye for the fisheye one)."""
        return self.dist_coeffs.copy()

    @property
    def kernel_lens(self) -> tuple[int, np.ndarray]:
        """(model code 0 none / 1 pinhole / 2 fisheye, coefficients (5,)) for compiled kernels."""
        code = 0 if not self.distorted else (1 if self.lens == "pinhole" else 2)
        d = np.zeros(5)
        d[: len(self.dist_coeffs)] = self.dist_coeffs
        return code, d

    def project(self, p_stator_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stator-frame points ``(..., 3)`` -> (distorted ``uv_px (..., 2)``, depth_mm ``(...)``)."""
        p_cam = (np.asarray(p_stator_mm, float) - self.center_stator_mm) @ self.R_stator_from_cam
        z = p_cam[..., 2]
        xy = p_cam[..., :2] / z[..., None]
        if self.distorted:
            # beyond the lens's monotone range the polynomial folds back into the image: no image
            far = (xy * xy).sum(-1) > self.r2_limit
            xy = distort(xy, self.lens, self.dist_coeffs)
            xy[far] = np.nan
        uv = np.stack([self.fx_px * xy[..., 0] + self.cx_px, self.fy_px * xy[..., 1] + self.cy_px], axis=-1)
        return uv, z

    def normalised(self, uv_px: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates ``(..., 2)`` (x, y = X/Z, Y/Z) of pixel positions."""
        uv = np.asarray(uv_px, float)
        xy = np.stack([(uv[..., 0] - self.cx_px) / self.fx_px, (uv[..., 1] - self.cy_px) / self.fy_px], -1)
        if self.distorted:
            xy = undistort(xy, self.lens, self.dist_coeffs)
        return xy

    def rays(self, uv_px: np.ndarray) -> np.ndarray:
        """Unit stator-frame ray directions ``(..., 3)`` through (distorted) pixel positions
        ``(..., 2)``: the lens is undone exactly (:func:`undistort`)."""
        xy = self.normalised(uv_px)
        d_cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], -1)
        d = d_cam @ self.R_stator_from_cam.T
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def pixel_solid_angle(self, uv_px: np.ndarray) -> np.ndarray:
        """Solid angle (sr) of one pixel at pixel positions ``(..., 2)``: cos^3 of the ray's angle
        to the axis over fx fy, divided by the lens's local area magnification."""
        xy = self.normalised(uv_px)
        cos_axis = 1.0 / np.sqrt(1.0 + (xy * xy).sum(-1))
        omega = cos_axis**3 / (self.fx_px * self.fy_px)
        if self.distorted:
            omega = omega / np.abs(_distortion_jacobian_det(xy, self.lens, self.dist_coeffs))
        return omega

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
        inside = np.isfinite(uv).all(-1) & (
            (uv[..., 0] >= -0.5)
            & (uv[..., 0] <= self.width_px - 0.5)
            & (uv[..., 1] >= -0.5)
            & (uv[..., 1] <= self.height_px - 0.5)
            & (z > 0)
        )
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
        raise ValueError(
            f"{name}: its image holds no part of the sphere (principal point "
            f"({cam.cx_px:g}, {cam.cy_px:g}) px on a {cam.width_px} x {cam.height_px} px image, "
            f"pinhole {s.working_distance_mm:g} mm from the surface): every frame would give "
            f"0 line points; check principal_point_px"
        )
    # scale where the view meets the sphere nearest the image centre, pixels per mm of surface
    d2 = (uv[..., 0] - (cam.width_px - 1) / 2) ** 2 + (uv[..., 1] - (cam.height_px - 1) / 2) ** 2
    k = np.unravel_index(np.argmin(np.where(hit, d2, np.inf)), d2.shape)
    range_mm = float(range_to_hit_mm[k])
    px_per_mm = min(cam.fx_px, cam.fy_px) / range_mm
    cell_mm = cam.radius_mm * np.deg2rad(min(grid.d_alpha_deg, grid.d_beta_deg))
    cell_px = cell_mm * px_per_mm
    if cell_px < 2.0:
        raise ValueError(
            f"{name}: a grid cell ({cell_mm:.3g} mm) is {cell_px:.2g} px across at "
            f"{range_mm:.4g} mm from the pinhole: lines closer than 2 px cannot be told apart, "
            f"so every frame would give 0 line points; move the sensor closer "
            f"(working_distance_mm = {s.working_distance_mm:g}) or use a longer lens"
        )
    field_mm = max(cam.width_px / cam.fx_px, cam.height_px / cam.fy_px) * range_mm
    if field_mm < 0.5 * cell_mm:
        raise ValueError(
            f"{name}: its field of view ({field_mm:.3g} mm across) is under half a grid "
            f"cell ({cell_mm:.3g} mm): most frames would hold no grid node; move the sensor "
            f"back (working_distance_mm = {s.working_distance_mm:g}) or use a shorter lens"
        )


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


class CameraModel:
    """The camera of one calibration parameter vector ``x`` (15: mounting rotation about the
    nominal camera axes, deg; mounting offset, mm; fx, fy, cx, cy, px; the lens's distortion
    coefficients), vectorised: the same model as :class:`Camera`, used by the bundle adjustment
    (:mod:`gridvision.calibrate.bundle`) and by the rig term of the protection level
    (:mod:`gridvision.encoder.protection`)."""

    def __init__(self, cam: Camera, x: np.ndarray):
        self.R = cam.R_stator_from_nominal_cam @ exp_so3(np.deg2rad(x[0:3]))
        q = cam.center_stator_mm - cam.R_stator_from_nominal_cam @ np.asarray(cam.spec.mount_offset_mm, float)
        self.C = q + cam.R_stator_from_nominal_cam @ x[3:6]
        self.fx, self.fy, self.cx, self.cy = x[6:10]
        self.lens = cam.lens
        self.dist = x[10:15] if cam.lens == "pinhole" else x[10:14]

    def sphere_points(self, uv: np.ndarray, radius_mm: float) -> np.ndarray:
        """Where the rays of pixels ``uv (n, 2)`` (px) meet the sphere of ``radius_mm``: (n, 3) stator mm."""
        xy = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy], -1)
        if np.any(self.dist):
            xy = undistort(xy, self.lens, self.dist)
        d = np.concatenate([xy, np.ones((len(xy), 1))], 1) @ self.R.T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        b = d @ self.C
        disc = b * b - (self.C @ self.C - radius_mm**2)
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        return self.C + t[:, None] * d
