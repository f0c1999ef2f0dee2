"""Independent reference computations for tests (no gridvision rendering code).

The pinhole here is re-derived from the rig's numbers (placement, focal length, pixel pitch),
not taken from ``gridvision.rig.Camera``; the node finder measures dark-line centres on an
image by intensity centroids across each line.
"""

import numpy as np
from scipy.ndimage import map_coordinates


def pinhole(rig, sensor):
    """(center_stator_mm, R_cam_from_stator, fx, fy, cx, cy) from the spec's numbers, the mounting
    error applied with scipy's Rotation (rotation vector in the nominal camera frame)."""
    from scipy.spatial.transform import Rotation

    s = sensor
    a = np.deg2rad(s.angle_deg)
    if s.plane == "XY":
        q, down = np.array([np.cos(a), np.sin(a), 0.0]), np.array([0, 0, -1.0])
    elif s.plane == "XZ":
        q, down = np.array([np.cos(a), 0.0, np.sin(a)]), np.array([0, 1.0, 0])
    else:
        raise NotImplementedError
    z = -q
    y = down - down.dot(z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R_nom = np.stack([x, y, z], 1)  # columns: camera axes in the stator frame
    c = (rig.radius_mm + s.working_distance_mm) * q + R_nom @ np.asarray(s.mount_offset_mm, float)
    R_cam = R_nom @ Rotation.from_rotvec(np.asarray(s.mount_rotation_deg, float), degrees=True).as_matrix()
    if s.focal_px is not None:
        fx, fy = s.focal_px
    else:
        fx = s.focal_length_mm * 1000.0 / s.pixel_pitch_h_um
        fy = s.focal_length_mm * 1000.0 / s.pixel_pitch_v_um
    cx, cy = s.principal_point_px if s.principal_point_px is not None else ((s.width_px - 1) / 2, (s.height_px - 1) / 2)
    return c, R_cam.T, fx, fy, cx, cy


def project(rig, sensor, R_stator_from_rotor, alpha, beta):
    """Project rotor grid points (alpha, beta arrays, rad) -> (uv (n,2), facing (n,) bool); the lens
    through OpenCV's own cv2.projectPoints / cv2.fisheye.projectPoints."""
    import cv2

    c, Rc, fx, fy, cx, cy = pinhole(rig, sensor)
    d = np.stack([np.cos(alpha), np.sin(alpha) * np.cos(beta), np.sin(alpha) * np.sin(beta)], -1)
    p = rig.radius_mm * d @ np.asarray(R_stator_from_rotor).T
    pc = (p - c) @ Rc.T
    facing = np.einsum("ij,ij->i", p, c - p) > 0
    if not any(sensor.distortion):
        uv = np.stack([fx * pc[:, 0] / pc[:, 2] + cx, fy * pc[:, 1] / pc[:, 2] + cy], -1)
        return uv, facing
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    pts = np.ascontiguousarray(pc.reshape(-1, 1, 3))
    if sensor.lens == "fisheye":
        D = np.zeros(4)
        D[: len(sensor.distortion)] = sensor.distortion
        uv, _ = cv2.fisheye.projectPoints(pts, np.zeros(3), np.zeros(3), K, D)
    else:
        D = np.zeros(5)
        D[: len(sensor.distortion)] = sensor.distortion
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, D)
    return uv.reshape(-1, 2), facing & (pc[:, 2] > 0)


def measure_node(img, rig, sensor, R, alpha0, beta0, half_len_px=6.0):
    """Measured minus predicted node position (px, (2,)) or None if too close to the border.

    For each of the node's two lines, points at 0.25..0.45 of a cell from the node on both
    sides are projected; across the line at each point the image is sampled along the local
    normal and the dark-ink centroid gives the line's offset.  Offsets are fitted linearly in
    the along-line parameter and evaluated at the node; the two normal offsets give the node's
    displacement.
    """
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    bg = float(np.percentile(img, 90))
    h, w = img.shape
    rows, offs = [], []
    for fam in ("alpha", "beta"):
        ts = np.concatenate([-np.linspace(0.25, 0.45, 5), np.linspace(0.25, 0.45, 5)])
        if fam == "alpha":  # along the alpha-line: beta varies
            a, b = np.full_like(ts, alpha0), beta0 + ts * db
            a2, b2 = a, b + 1e-4
        else:
            a, b = alpha0 + ts * da, np.full_like(ts, beta0)
            a2, b2 = a + 1e-4, b
        uv, facing = project(rig, sensor, R, a, b)
        uv2, _ = project(rig, sensor, R, a2, b2)
        if not facing.all():
            return None
        tang = uv2 - uv
        tang /= np.linalg.norm(tang, axis=1, keepdims=True)
        nrm = np.stack([-tang[:, 1], tang[:, 0]], 1)
        s = np.linspace(-half_len_px, half_len_px, 121)
        pts = uv[:, None, :] + s[None, :, None] * nrm[:, None, :]
        if pts[..., 0].min() < 1 or pts[..., 1].min() < 1 or pts[..., 0].max() > w - 2 or pts[..., 1].max() > h - 2:
            return None
        prof = map_coordinates(img.astype(float), [pts[..., 1], pts[..., 0]], order=1)
        ink = np.clip(bg - prof, 0, None)
        off = (ink * s).sum(1) / ink.sum(1)
        # offset is linear in the along-line parameter near the node
        coef = np.polyfit(ts, off, 1)
        rows.append(nrm[len(ts) // 2 - 1] * 0.5 + nrm[len(ts) // 2] * 0.5)
        offs.append(coef[1])
    return np.linalg.solve(np.array(rows), np.array(offs))


def visible_nodes(rig, sensor, R, margin_px=25):
    """Grid nodes (alpha, beta) that project inside the image with a margin, facing the camera."""
    g = rig.grid
    ka = np.arange(1, g.n_alpha_lines + 1)
    jb = np.arange(g.n_beta_lines)
    A, B = np.meshgrid(np.deg2rad(ka * g.d_alpha_deg), np.deg2rad(jb * g.d_beta_deg), indexing="ij")
    A, B = A.ravel(), B.ravel()
    uv, facing = project(rig, sensor, R, A, B)
    ok = (
        facing
        & (uv[:, 0] > margin_px)
        & (uv[:, 0] < sensor.width_px - 1 - margin_px)
        & (uv[:, 1] > margin_px)
        & (uv[:, 1] < sensor.height_px - 1 - margin_px)
    )
    return A[ok], B[ok]


def node_errors(rig, backend, poses):
    """Measured minus projected positions ``(n, 2)`` px of all measurable nodes, all sensors."""
    from gridvision.render import RigRenderer

    r = RigRenderer(rig, backend)
    errs = []
    try:
        for R in poses:
            refl = r.reflectance(R)
            for s in rig.sensors:
                for a, b in zip(*visible_nodes(rig, s, R)):
                    e = measure_node(refl[s.name], rig, s, R, a, b)
                    if e is not None:
                        errs.append(e)
    finally:
        r.close()
    return np.array(errs)
