"""Compiled inner loops of tracking (numba): per-site line measurement and the normal equations
of the line-point fit.

These replace chains of small numpy calls whose per-call overhead dominated the tracking time;
the arithmetic is the same as described in :mod:`gridvision.extract` (profile sampling,
bilinear interpolation, ink centroid) and :mod:`gridvision.solvers` (residuals and Jacobian).
Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def _bilinear(img, x, y):
    h, w = img.shape
    if x < 0.0:
        x = 0.0
    if y < 0.0:
        y = 0.0
    if x > w - 1.0:
        x = w - 1.0
    if y > h - 1.0:
        y = h - 1.0
    x0 = int(x)
    y0 = int(y)
    x1 = min(x0 + 1, w - 1)
    y1 = min(y0 + 1, h - 1)
    fx = x - x0
    fy = y - y0
    a = img[y0, x0] * (1.0 - fx) + img[y0, x1] * fx
    b = img[y1, x0] * (1.0 - fx) + img[y1, x1] * fx
    return a * (1.0 - fy) + b * fy


@njit(cache=True)
def _distort(x, y, code, d):
    """Undistorted -> distorted normalised coordinates (gridvision.camera.distort; code 1
    pinhole k1 k2 p1 p2 k3, 2 fisheye k1..k4, 0 none)."""
    if code == 0:
        return x, y
    r2 = x * x + y * y
    if code == 1:
        radial = 1.0 + r2 * (d[0] + r2 * (d[1] + r2 * d[4]))
        return (x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x),
                y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y)
    r = np.sqrt(r2)
    if r < 1e-12:
        return x, y
    th = np.arctan(r)
    t2 = th * th
    sc = th * (1.0 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3])))) / r
    return x * sc, y * sc


@njit(cache=True)
def _undistort(xd, yd, code, d):
    """Inverse of :func:`_distort` by Newton's method (gridvision.camera.undistort)."""
    if code == 0:
        return xd, yd
    if code == 2:
        rd = np.sqrt(xd * xd + yd * yd)
        if rd < 1e-12:
            return xd, yd
        th = min(rd, 1.5)
        for _ in range(20):
            t2 = th * th
            f = th * (1.0 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3])))) - rd
            df = 1.0 + t2 * (3.0 * d[0] + t2 * (5.0 * d[1] + t2 * (7.0 * d[2] + t2 * 9.0 * d[3])))
            th -= f / df
        sc = np.tan(th) / rd
        return xd * sc, yd * sc
    x = xd
    y = yd
    for _ in range(20):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (d[0] + r2 * (d[1] + r2 * d[4]))
        dr = d[0] + r2 * (2.0 * d[1] + 3.0 * d[4] * r2)
        fx = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x) - xd
        fy = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y - yd
        a = radial + 2.0 * x * x * dr + 2.0 * d[2] * y + 6.0 * d[3] * x
        b = 2.0 * x * y * dr + 2.0 * d[2] * x + 2.0 * d[3] * y
        c = radial + 2.0 * y * y * dr + 6.0 * d[2] * y + 2.0 * d[3] * x
        det = a * c - b * b
        dx = (c * fx - b * fy) / det
        dy = (a * fy - b * fx) / det
        x -= dx
        y -= dy
        if abs(dx) + abs(dy) < 1e-15:
            break
    return x, y


@njit(cache=True)
def _ray_sphere(u, v, C, Rsc, fx, fy, cx, cy, radius, code, dist):
    """Near hit of the pixel ray through the (distorted) pixel (u, v) with the sphere: (x, y, z, ok)."""
    a0, a1 = _undistort((u - cx) / fx, (v - cy) / fy, code, dist)
    dx = Rsc[0, 0] * a0 + Rsc[0, 1] * a1 + Rsc[0, 2]
    dy = Rsc[1, 0] * a0 + Rsc[1, 1] * a1 + Rsc[1, 2]
    dz = Rsc[2, 0] * a0 + Rsc[2, 1] * a1 + Rsc[2, 2]
    nd = np.sqrt(dx * dx + dy * dy + dz * dz)
    dx /= nd
    dy /= nd
    dz /= nd
    b = dx * C[0] + dy * C[1] + dz * C[2]
    disc = b * b - (C[0] * C[0] + C[1] * C[1] + C[2] * C[2] - radius * radius)
    if disc < 0.0:
        return 0.0, 0.0, 0.0, False
    t = -b - np.sqrt(disc)
    return C[0] + t * dx, C[1] + t * dy, C[2] + t * dz, True


@njit(cache=True)
def measure_sites(img, row0, col0, row1, col1, P, P2, C, Rsc, fx, fy, cx, cy, code, dist, r2_limit, radius,
                  half_len, line_px, min_contrast_abs):
    """Measure every site: project, sample across the line, take the ink centroid, and turn the
    centre-line point into a sphere direction.

    P, P2 : (n, 3) stator-frame sites and points a step along their lines (mm).
    code, dist, r2_limit : the lens (gridvision.camera.Camera.kernel_lens, .r2_limit): sites are
    projected through the distortion and measured points undistorted before meeting the sphere.
    Returns uv (n, 2), normal (n, 2), offset (n,), contrast (n,), area (n,), d_stator (n, 3),
    mm_per_px (n,), ok (n,) bool.
    """
    n = P.shape[0]
    uv = np.zeros((n, 2))
    nrm = np.zeros((n, 2))
    off = np.zeros(n)
    con = np.zeros(n)
    area = np.zeros(n)
    d_st = np.zeros((n, 3))
    mmpp = np.zeros(n)
    ok = np.zeros(n, dtype=np.bool_)
    step = 0.25
    m = int(2.0 * half_len / step) + 1
    s = np.empty(m)
    for i in range(m):
        s[i] = -half_len + i * step
    prof = np.empty(m)
    ink = np.empty(m)
    sm = np.empty(m)
    q = max(1, min(m, 8))
    hw = 0.5 * line_px + 2.0
    margin = half_len + 1.0
    for i in range(n):
        # project site and along-line point (camera frame = (p - C) . columns of Rsc)
        px = P[i, 0] - C[0]
        py = P[i, 1] - C[1]
        pz = P[i, 2] - C[2]
        zc = px * Rsc[0, 2] + py * Rsc[1, 2] + pz * Rsc[2, 2]
        if zc <= 0.0:
            continue
        facing = P[i, 0] * (-px) + P[i, 1] * (-py) + P[i, 2] * (-pz)
        if facing <= 0.0:
            continue
        xn = (px * Rsc[0, 0] + py * Rsc[1, 0] + pz * Rsc[2, 0]) / zc
        yn = (px * Rsc[0, 1] + py * Rsc[1, 1] + pz * Rsc[2, 1]) / zc
        if xn * xn + yn * yn > r2_limit:
            continue
        xn, yn = _distort(xn, yn, code, dist)
        u = fx * xn + cx
        v = fy * yn + cy
        qx = P2[i, 0] - C[0]
        qy = P2[i, 1] - C[1]
        qz = P2[i, 2] - C[2]
        z2 = qx * Rsc[0, 2] + qy * Rsc[1, 2] + qz * Rsc[2, 2]
        xn, yn = _distort((qx * Rsc[0, 0] + qy * Rsc[1, 0] + qz * Rsc[2, 0]) / z2,
                          (qx * Rsc[0, 1] + qy * Rsc[1, 1] + qz * Rsc[2, 1]) / z2, code, dist)
        u2 = fx * xn + cx
        v2 = fy * yn + cy
        tx = u2 - u
        ty = v2 - v
        tn = np.sqrt(tx * tx + ty * ty) + 1e-300
        nx = -ty / tn
        ny = tx / tn
        if (u - margin * abs(nx) < col0 or u + margin * abs(nx) > col1
                or v - margin * abs(ny) < row0 or v + margin * abs(ny) > row1):
            continue
        for k in range(m):
            prof[k] = _bilinear(img, u + s[k] * nx - col0, v + s[k] * ny - row0)
        # local background: the brightest level of the profile smoothed over q samples
        acc = 0.0
        for k in range(q):
            acc += prof[k]
        bg = acc
        for k in range(q, m):
            acc += prof[k] - prof[k - q]
            if acc > bg:
                bg = acc
        bg /= q
        if bg >= 0.985 or bg <= 1e-6:
            continue
        for k in range(m):
            ink[k] = bg - prof[k]
        sm[0] = ink[0]
        sm[m - 1] = ink[m - 1]
        for k in range(1, m - 1):
            sm[k] = 0.25 * ink[k - 1] + 0.5 * ink[k] + 0.25 * ink[k + 1]
        kp = 0
        for k in range(1, m):
            if sm[k] > sm[kp]:
                kp = k
        peak = sm[kp]
        if peak <= 0.0:
            continue
        centre = s[kp]
        tot = 0.0
        for _ in range(2):
            tot = 0.0
            acc = 0.0
            thr = 0.2 * peak
            for k in range(m):
                if abs(s[k] - centre) <= hw:
                    wk = ink[k] - thr
                    if wk > 0.0:
                        tot += wk
                        acc += wk * s[k]
            if tot > 0.0:
                centre = acc / tot
        if tot <= 0.0 or abs(centre) >= half_len - 0.5 * hw:
            continue
        a = 0.0
        for k in range(m):
            if abs(s[k] - centre) <= hw and ink[k] > 0.0:
                a += ink[k]
        c = peak / bg
        if c < min_contrast_abs:
            continue
        mu = u + centre * nx
        mv = v + centre * ny
        x1, y1, z1, h1 = _ray_sphere(mu, mv, C, Rsc, fx, fy, cx, cy, radius, code, dist)
        x2, y2, z2_, h2 = _ray_sphere(mu + nx, mv + ny, C, Rsc, fx, fy, cx, cy, radius, code, dist)
        if not (h1 and h2):
            continue
        uv[i, 0] = mu
        uv[i, 1] = mv
        nrm[i, 0] = nx
        nrm[i, 1] = ny
        off[i] = centre
        con[i] = c
        area[i] = a * step / bg
        d_st[i, 0] = x1 / radius
        d_st[i, 1] = y1 / radius
        d_st[i, 2] = z1 / radius
        mmpp[i] = np.sqrt((x2 - x1) ** 2 + (y2 - y1) ** 2 + (z2_ - z1) ** 2)
        ok[i] = True
    return uv, nrm, off, con, area, d_st, mmpp, ok


@njit(cache=True)
def normal_equations(R, d, fam, idx, mmpp, da, db, radius, huber, inl):
    """Residuals r (px) of all points, and H = J^T W J, g = J^T W r over the inliers with Huber
    weights, for a rotor-frame right perturbation R <- R exp([omega])."""
    n = d.shape[0]
    r = np.empty(n)
    H = np.zeros((3, 3))
    g = np.zeros(3)
    J = np.empty(3)
    for i in range(n):
        # rotor-frame unit vector p = R^T d
        x = R[0, 0] * d[i, 0] + R[1, 0] * d[i, 1] + R[2, 0] * d[i, 2]
        y = R[0, 1] * d[i, 0] + R[1, 1] * d[i, 1] + R[2, 1] * d[i, 2]
        z = R[0, 2] * d[i, 0] + R[1, 2] * d[i, 1] + R[2, 2] * d[i, 2]
        rho = np.sqrt(y * y + z * z)
        rs = max(rho, 1e-9)
        sc = radius / mmpp[i]
        if fam[i] == 0:
            res = np.arctan2(rho, x) - idx[i] * da
            J[0] = 0.0
            J[1] = z / rs
            J[2] = -y / rs
        else:
            e = np.arctan2(z, y) - idx[i] * db
            e = (e + np.pi) % (2.0 * np.pi) - np.pi
            res = e * rho
            J[0] = -rho
            J[1] = x * y / rs
            J[2] = x * z / rs
        res *= sc
        r[i] = res
        if not inl[i]:
            continue
        a = abs(res)
        w = 1.0 if a <= huber else huber / a
        for p in range(3):
            jp = J[p] * sc
            g[p] += w * jp * res
            for q in range(3):
                H[p, q] += w * jp * J[q] * sc
    return r, H, g


@njit(cache=True)
def index_ranges(d, R, da, db, n_alpha, n_beta):
    """Line index ranges seen by probe directions d (n, 3) at pose R: (k_lo, k_hi, j_lo, j_hi,
    pole) with j unwrapped (may be negative or >= n_beta); pole True when a pole is in view
    (then every beta-line may appear)."""
    n = d.shape[0]
    a_min, a_max = 10.0, -10.0
    b_ref = 0.0
    rel_min, rel_max = 10.0, -10.0
    for i in range(n):
        x = R[0, 0] * d[i, 0] + R[1, 0] * d[i, 1] + R[2, 0] * d[i, 2]
        y = R[0, 1] * d[i, 0] + R[1, 1] * d[i, 1] + R[2, 1] * d[i, 2]
        z = R[0, 2] * d[i, 0] + R[1, 2] * d[i, 1] + R[2, 2] * d[i, 2]
        a = np.arctan2(np.sqrt(y * y + z * z), x)
        b = np.arctan2(z, y)
        if i == 0:
            b_ref = b
        rel = (b - b_ref + np.pi) % (2.0 * np.pi) - np.pi
        a_min = min(a_min, a)
        a_max = max(a_max, a)
        rel_min = min(rel_min, rel)
        rel_max = max(rel_max, rel)
    k_lo = max(1, int(np.floor(a_min / da)) - 1)
    k_hi = min(n_alpha, int(np.ceil(a_max / da)) + 1)
    pole = a_min < 2.0 * da or a_max > np.pi - 2.0 * da
    j_lo = int(np.floor((b_ref + rel_min) / db)) - 1
    j_hi = int(np.ceil((b_ref + rel_max) / db)) + 1
    return k_lo, k_hi, j_lo, j_hi, pole
