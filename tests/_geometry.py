"""Independent reference computations for tests (no gridvision rendering code).

The pinhole here is re-derived from the rig's numbers (placement, focal length, pixel pitch),
not taken from ``gridvision.rig.Camera``; the node finder measures dark-line centres on an
image by intensity centroids across each line.
"""

import numpy as np
from scipy.ndimage import map_coordinates


def pinhole(rig, sensor):
    """(center_stator_mm, R_cam_from_stator, fx, fy, cx, cy) from the spec's numbers."""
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
    c = (rig.radius_mm + s.working_distance_mm) * q
    fx = s.focal_length_mm * 1000.0 / s.pixel_pitch_h_um
    fy = s.focal_length_mm * 1000.0 / s.pixel_pitch_v_um
    return c, np.stack([x, y, z]), fx, fy, (s.width_px - 1) / 2, (s.height_px - 1) / 2


def project(rig, sensor, R_stator_from_rotor, alpha, beta):
    """Project rotor grid points (alpha, beta arrays, rad) -> (uv (n,2), facing (n,) bool)."""
    c, Rc, fx, fy, cx, cy = pinhole(rig, sensor)
    d = np.stack([np.cos(alpha), np.sin(alpha) * np.cos(beta), np.sin(alpha) * np.sin(beta)], -1)
    p = rig.radius_mm * d @ np.asarray(R_stator_from_rotor).T
    pc = (p - c) @ Rc.T
    uv = np.stack([fx * pc[:, 0] / pc[:, 2] + cx, fy * pc[:, 1] / pc[:, 2] + cy], -1)
    facing = np.einsum("ij,ij->i", p, c - p) > 0
    return uv, facing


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
        if fam == "alpha":   # along the alpha-line: beta varies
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
        if (pts[..., 0].min() < 1 or pts[..., 1].min() < 1 or pts[..., 0].max() > w - 2
                or pts[..., 1].max() > h - 2):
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
    ok = (facing & (uv[:, 0] > margin_px) & (uv[:, 0] < sensor.width_px - 1 - margin_px)
          & (uv[:, 1] > margin_px) & (uv[:, 1] < sensor.height_px - 1 - margin_px))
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
