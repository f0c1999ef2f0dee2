"""Compiled inner loops of tracking and rendering (numba).

These replace chains of small numpy calls whose per-call overhead dominated the time: a frame
pair is tracked in a few hundred microseconds, where one numpy call costs one to five.  The
arithmetic is the same as described in :mod:`gridvision.encoder.extract` (profile sampling, bilinear
interpolation, ink centroid), :mod:`gridvision.encoder.solvers` (residuals, Jacobian, Gauss-Newton),
:mod:`gridvision.encoder.judge` (local scatter, protection levels), :mod:`gridvision.core.conventions`
(Rodrigues' formula, the rotation log, the geodesic angle, grid angles) and
:mod:`gridvision.render.exact` (the analytic grid's prefiltered ink); tests pin each kernel to
its numpy counterpart.

Compiled once and cached on disk (``cache=True``, in ``__pycache__`` or ``NUMBA_CACHE_DIR``);
:func:`gridvision.tools.warmup.warm_up` compiles every kernel for the argument types recovery and
rendering use, so that ``./run``'s install step (or ``gridvision warmup``) leaves no compile
for the user's first command.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def as_matrix(R) -> np.ndarray:
    """A rotation matrix ``(3, 3)`` as the kernels take it: writeable, C-contiguous float64 (a
    copy only when it is not one already; a read-only or strided array would make numba compile
    another specialisation in the user's command)."""
    if type(R) is np.ndarray and R.dtype == np.float64 and R.flags.c_contiguous and R.flags.writeable:
        return R
    return np.array(R, dtype=np.float64, order="C")


@njit(cache=True)
def fractions(img, scale):
    """The image (any real dtype) as float64 values of float32 fractions of full scale, img
    times ``scale`` (float32): each pixel exactly what :func:`gridvision.encoder.extract.normalise_image`
    makes of it.  (Its own kernel, so that :func:`measure_sites` is compiled once, whatever the
    frames' type.)"""
    h, w = img.shape
    out = np.empty((h, w))
    for i in range(h):
        for j in range(w):
            out[i, j] = np.float32(img[i, j]) * scale
    return out


@njit(cache=True)
def _bilinear(img, x, y):
    """Bilinear sample of ``img`` at (x, y), clamped to the image."""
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
    """Undistorted -> distorted normalised coordinates (gridvision.rig.camera.distort; code 1
    pinhole k1 k2 p1 p2 k3, 2 fisheye k1..k4, 0 none)."""
    if code == 0:
        return x, y
    r2 = x * x + y * y
    if code == 1:
        radial = 1.0 + r2 * (d[0] + r2 * (d[1] + r2 * d[4]))
        return (
            x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x),
            y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y,
        )
    r = np.sqrt(r2)
    if r < 1e-12:
        return x, y
    th = np.arctan(r)
    t2 = th * th
    sc = th * (1.0 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3])))) / r
    return x * sc, y * sc


@njit(cache=True, error_model="numpy")
def _fisheye_angle(rd, d, iterations):
    """The fisheye's incidence angle theta (rad) with theta (1 + k1 theta^2 + ... + k4 theta^8) = rd
    by Newton's method from min(rd, 1.5), at most ``iterations`` steps, fewer once the step is
    below 1e-15."""
    th = min(rd, 1.5)
    for _ in range(iterations):
        t2 = th * th
        f = th * (1.0 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3])))) - rd
        df = 1.0 + t2 * (3.0 * d[0] + t2 * (5.0 * d[1] + t2 * (7.0 * d[2] + t2 * 9.0 * d[3])))
        step = f / df
        th -= step
        if abs(step) < 1e-15:
            break
    return th


@njit(cache=True, error_model="numpy")
def _undistort(xd, yd, code, d, iterations=20):
    """Inverse of :func:`_distort` by Newton's method from the distorted point, at most
    ``iterations`` steps, fewer once the step is below 1e-15 (gridvision.rig.camera.undistort).
    A zero Jacobian gives inf / NaN (``error_model="numpy"``), never an exception."""
    if code == 0:
        return xd, yd
    if code == 2:
        rd = np.sqrt(xd * xd + yd * yd)
        if rd < 1e-12:
            return xd, yd
        sc = np.tan(_fisheye_angle(rd, d, iterations)) / rd
        return xd * sc, yd * sc
    x = xd
    y = yd
    for _ in range(iterations):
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
def _ray_sphere(u, v, cam, radius):
    """Near hit of the pixel ray through the (distorted) pixel (u, v) with the sphere: (x, y, z, ok)."""
    a0, a1 = _undistort((u - cam[14]) / cam[12], (v - cam[15]) / cam[13], int(cam[16]), cam[17:22])
    dx = cam[3] * a0 + cam[4] * a1 + cam[5]
    dy = cam[6] * a0 + cam[7] * a1 + cam[8]
    dz = cam[9] * a0 + cam[10] * a1 + cam[11]
    nd = np.sqrt(dx * dx + dy * dy + dz * dz)
    dx /= nd
    dy /= nd
    dz /= nd
    b = dx * cam[0] + dy * cam[1] + dz * cam[2]
    disc = b * b - (cam[0] * cam[0] + cam[1] * cam[1] + cam[2] * cam[2] - radius * radius)
    if disc < 0.0:
        return 0.0, 0.0, 0.0, False
    t = -b - np.sqrt(disc)
    return cam[0] + t * dx, cam[1] + t * dy, cam[2] + t * dz, True


@njit(cache=True)
def _near(centre, hw, half_len, step, m):
    """Profile samples k0 .. k1 - 1 that hold every s_k = -half_len + k step within hw of centre."""
    k0 = int(np.floor((centre - hw + half_len) / step)) - 1
    k1 = int(np.ceil((centre + hw + half_len) / step)) + 2
    return max(k0, 0), min(k1, m)


@njit(cache=True)
def measure_sites(frame, geom, cam, D, R, family, index, edge, frac):
    """Measure every site: project, sample across the line, take the ink centroid, turn the
    centre-line point into a sphere direction, and keep the sites that pass.

    Long on purpose: one compiled (numba) loop over the sites, so that a frame's few hundred
    sites cost no Python or call overhead each; :mod:`gridvision.encoder.extract` describes the
    same steps in numpy terms.

    frame : (h, w) float64 the readout window's pixels as fractions of full scale
    (:func:`fractions`).  geom : (row0, col0, row1, col1, radius_mm,
    half_len_px, line_px, min_contrast, faint_fraction).  cam : the camera vector
    (:func:`gridvision.encoder.extract.kernel_camera`: pinhole, R_stator_from_cam, intrinsics, lens
    code and coefficients, r2_limit): sites are projected through the distortion and measured
    points undistorted before meeting the sphere.  D : (2n, 3) rotor-frame unit directions of
    the n sites followed by those of a point a step along each site's line; R :
    R_stator_from_rotor; family, index, edge, frac : (n,) the sites' identities.

    Returns the kept sites' fields in :class:`gridvision.encoder.extract.LinePoints` order: uv (k, 2),
    family, index, edge, frac (k,), normal (k, 2), offset, contrast, area (k,), d_stator (k, 3),
    mm_per_px (k,): the sites whose centroid was found and whose contrast is above
    ``faint_fraction`` of the median of those.
    """
    row0, col0, row1, col1 = geom[0], geom[1], geom[2], geom[3]
    radius, half_len, line_px, min_contrast_abs, faint = geom[4], geom[5], geom[6], geom[7], geom[8]
    n = family.shape[0]
    # stator-frame site positions: p = D @ (R^T radius)
    Rr = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            Rr[a, b] = R[a, b] * radius
    uv = np.empty((n, 2))
    nrm = np.empty((n, 2))
    off = np.empty(n)
    con = np.empty(n)
    area = np.empty(n)
    d_st = np.empty((n, 3))
    mmpp = np.empty(n)
    keep = np.empty(n, np.int64)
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
    C0, C1, C2 = cam[0], cam[1], cam[2]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
        cam[3],
        cam[4],
        cam[5],
        cam[6],
        cam[7],
        cam[8],
        cam[9],
        cam[10],
        cam[11],
    )
    fx, fy, cx, cy = cam[12], cam[13], cam[14], cam[15]
    code = int(cam[16])
    dist = cam[17:22]
    r2_limit = cam[22]
    k_out = 0
    for i in range(n):
        # project site and along-line point (camera frame = (p - C) . columns of Rsc)
        P0 = D[i, 0] * Rr[0, 0] + D[i, 1] * Rr[0, 1] + D[i, 2] * Rr[0, 2]
        P1 = D[i, 0] * Rr[1, 0] + D[i, 1] * Rr[1, 1] + D[i, 2] * Rr[1, 2]
        P2 = D[i, 0] * Rr[2, 0] + D[i, 1] * Rr[2, 1] + D[i, 2] * Rr[2, 2]
        px = P0 - C0
        py = P1 - C1
        pz = P2 - C2
        zc = px * r02 + py * r12 + pz * r22
        if zc <= 0.0:
            continue
        facing = P0 * (-px) + P1 * (-py) + P2 * (-pz)
        if facing <= 0.0:
            continue
        xn = (px * r00 + py * r10 + pz * r20) / zc
        yn = (px * r01 + py * r11 + pz * r21) / zc
        if xn * xn + yn * yn > r2_limit:
            continue
        xn, yn = _distort(xn, yn, code, dist)
        u = fx * xn + cx
        v = fy * yn + cy
        j2 = n + i
        qx = D[j2, 0] * Rr[0, 0] + D[j2, 1] * Rr[0, 1] + D[j2, 2] * Rr[0, 2] - C0
        qy = D[j2, 0] * Rr[1, 0] + D[j2, 1] * Rr[1, 1] + D[j2, 2] * Rr[1, 2] - C1
        qz = D[j2, 0] * Rr[2, 0] + D[j2, 1] * Rr[2, 1] + D[j2, 2] * Rr[2, 2] - C2
        z2 = qx * r02 + qy * r12 + qz * r22
        xn, yn = _distort((qx * r00 + qy * r10 + qz * r20) / z2, (qx * r01 + qy * r11 + qz * r21) / z2, code, dist)
        u2 = fx * xn + cx
        v2 = fy * yn + cy
        tx = u2 - u
        ty = v2 - v
        tn = np.sqrt(tx * tx + ty * ty) + 1e-300
        nx = -ty / tn
        ny = tx / tn
        if (
            u - margin * abs(nx) < col0
            or u + margin * abs(nx) > col1
            or v - margin * abs(ny) < row0
            or v + margin * abs(ny) > row1
        ):
            continue
        for k in range(m):
            prof[k] = _bilinear(frame, u + s[k] * nx - col0, v + s[k] * ny - row0)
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
            # only samples within hw of the centre count (the range is widened by one sample
            # each side and the test kept, so the sums are those over the whole profile)
            k0, k1 = _near(centre, hw, half_len, step, m)
            for k in range(k0, k1):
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
        k0, k1 = _near(centre, hw, half_len, step, m)
        for k in range(k0, k1):
            if abs(s[k] - centre) <= hw and ink[k] > 0.0:
                a += ink[k]
        c = peak / bg
        if c < min_contrast_abs:
            continue
        mu = u + centre * nx
        mv = v + centre * ny
        x1, y1, z1, h1 = _ray_sphere(mu, mv, cam, radius)
        x2, y2, z2_, h2 = _ray_sphere(mu + nx, mv + ny, cam, radius)
        if not (h1 and h2):
            continue
        uv[k_out, 0] = mu
        uv[k_out, 1] = mv
        nrm[k_out, 0] = nx
        nrm[k_out, 1] = ny
        off[k_out] = centre
        con[k_out] = c
        area[k_out] = a * step / bg
        d_st[k_out, 0] = x1 / radius
        d_st[k_out, 1] = y1 / radius
        d_st[k_out, 2] = z1 / radius
        mmpp[k_out] = np.sqrt((x2 - x1) ** 2 + (y2 - y1) ** 2 + (z2_ - z1) ** 2)
        keep[k_out] = i
        k_out += 1
    # sites far fainter than the median (dust, shadow) are dropped
    cut = faint * np.median(con[:k_out]) if k_out > 0 else 0.0
    n_keep = 0
    for i in range(k_out):
        if con[i] > cut:
            n_keep += 1
    o_uv = np.empty((n_keep, 2))
    o_nrm = np.empty((n_keep, 2))
    o_off = np.empty(n_keep)
    o_con = np.empty(n_keep)
    o_area = np.empty(n_keep)
    o_d = np.empty((n_keep, 3))
    o_mm = np.empty(n_keep)
    o_fam = np.empty(n_keep, np.int64)
    o_idx = np.empty(n_keep, np.int64)
    o_edge = np.empty(n_keep, np.int64)
    o_frac = np.empty(n_keep)
    j = 0
    for i in range(k_out):
        if not con[i] > cut:
            continue
        o_uv[j, 0] = uv[i, 0]
        o_uv[j, 1] = uv[i, 1]
        o_nrm[j, 0] = nrm[i, 0]
        o_nrm[j, 1] = nrm[i, 1]
        o_off[j] = off[i]
        o_con[j] = con[i]
        o_area[j] = area[i]
        o_d[j, 0] = d_st[i, 0]
        o_d[j, 1] = d_st[i, 1]
        o_d[j, 2] = d_st[i, 2]
        o_mm[j] = mmpp[i]
        t = keep[i]
        o_fam[j] = family[t]
        o_idx[j] = index[t]
        o_edge[j] = edge[t]
        o_frac[j] = frac[t]
        j += 1
    return o_uv, o_fam, o_idx, o_edge, o_frac, o_nrm, o_off, o_con, o_area, o_d, o_mm


# --------------------------------------------------------------------------- the line-point fit


@njit(cache=True)
def _residual(R, d, i, fam, idx, mmpp, da, db, radius, J):
    """Residual (px) of point i under R and, in J, its Jacobian row before the px scale."""
    x = R[0, 0] * d[i, 0] + R[1, 0] * d[i, 1] + R[2, 0] * d[i, 2]
    y = R[0, 1] * d[i, 0] + R[1, 1] * d[i, 1] + R[2, 1] * d[i, 2]
    z = R[0, 2] * d[i, 0] + R[1, 2] * d[i, 1] + R[2, 2] * d[i, 2]
    rho = np.sqrt(y * y + z * z)
    rs = max(rho, 1e-9)
    if fam[i] == 0:
        res = np.arctan2(rho, x) - idx[i] * da
        J[0] = 0.0
        J[1] = z / rs
        J[2] = -y / rs
    else:
        e = np.arctan2(z, y) - idx[i] * db
        x2 = e + np.pi
        if x2 >= 0.0 and x2 < 2.0 * np.pi:  # the modulo's own value there, without fmod
            e = x2 - np.pi
        else:
            e = x2 % (2.0 * np.pi) - np.pi
        res = e * rho
        J[0] = -rho
        J[1] = x * y / rs
        J[2] = x * z / rs
    return res * (radius / mmpp[i])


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
        res = _residual(R, d, i, fam, idx, mmpp, da, db, radius, J)
        r[i] = res
        if not inl[i]:
            continue
        sc = radius / mmpp[i]
        a = abs(res)
        w = 1.0 if a <= huber else huber / a
        for p in range(3):
            jp = J[p] * sc
            g[p] += w * jp * res
            for q in range(3):
                H[p, q] += w * jp * J[q] * sc
    return r, H, g


@njit(cache=True)
def residuals(R, d, fam, idx, mmpp, da, db, radius):
    """Residuals r (px) of all points under R (:func:`normal_equations` without the sums)."""
    n = d.shape[0]
    r = np.empty(n)
    J = np.empty(3)
    for i in range(n):
        r[i] = _residual(R, d, i, fam, idx, mmpp, da, db, radius, J)
    return r


@njit(cache=True)
def solve3(A, b):
    """x = A^-1 b for a 3x3 A (Gaussian elimination with partial pivoting); (x, ok), ok False
    when a pivot is exactly zero (numpy.linalg.solve's LinAlgError)."""
    M = A.copy()
    x = b.copy()
    for c in range(3):
        p = c
        for r in range(c + 1, 3):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if M[p, c] == 0.0:
            return x, False
        if p != c:
            for k in range(3):
                t = M[c, k]
                M[c, k] = M[p, k]
                M[p, k] = t
            t = x[c]
            x[c] = x[p]
            x[p] = t
        for r in range(c + 1, 3):
            f = M[r, c] / M[c, c]
            for k in range(c, 3):
                M[r, k] -= f * M[c, k]
            x[r] -= f * x[c]
    for c in range(2, -1, -1):
        acc = x[c]
        for k in range(c + 1, 3):
            acc -= M[c, k] * x[k]
        x[c] = acc / M[c, c]
    return x, True


@njit(cache=True)
def _matmul3(A, B):
    C = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
    return C


@njit(cache=True)
def exp_so3(w):
    """Rodrigues' formula (gridvision.core.conventions.exp_so3): rotation matrix of a rotation
    vector (3,) rad."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    K = np.zeros((3, 3))
    K[0, 1] = -w[2]
    K[0, 2] = w[1]
    K[1, 0] = w[2]
    K[1, 2] = -w[0]
    K[2, 0] = -w[1]
    K[2, 1] = w[0]
    out = np.empty((3, 3))
    if th2 < 1e-24:
        for i in range(3):
            for j in range(3):
                out[i, j] = (1.0 if i == j else 0.0) + K[i, j]
        return out
    th = np.sqrt(th2)
    a = np.sin(th) / th
    b = (1.0 - np.cos(th)) / th2
    KK = _matmul3(K, K)
    for i in range(3):
        for j in range(3):
            out[i, j] = ((1.0 if i == j else 0.0) + a * K[i, j]) + b * KK[i, j]
    return out


@njit(cache=True)
def log_so3(R):
    """Rotation vector (3,) rad of a rotation matrix (gridvision.core.conventions.log_so3) and
    whether it is valid here (False within 1e-6 rad of pi, where the skew part vanishes and the
    caller falls back to scipy)."""
    v = np.empty(3)
    v[0] = R[2, 1] - R[1, 2]
    v[1] = R[0, 2] - R[2, 0]
    v[2] = R[1, 0] - R[0, 1]
    s = 0.5 * np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    th = np.arctan2(s, c)
    if th < 1e-12:
        return 0.5 * v, True
    if th > np.pi - 1e-6:
        return v, False
    return v * (th / (2.0 * s)), True


@njit(cache=True)
def extrapolate(R0, R1, t0, t1, t):
    """R(t) by constant angular velocity from R0 at t0 and R1 at t1 (stator-frame velocity
    log(R1 R0^T) / (t1 - t0)), and whether it could be computed here (the log's fall-back)."""
    w, ok = log_so3(_matmul3(R1, R0.T))
    if not ok:
        return R1.copy(), False
    return _matmul3(exp_so3(w / (t1 - t0) * (t - t1)), R1), True


@njit(cache=True)
def angle_between(Ra, Rb):
    """Geodesic angle (rad) between two rotations (gridvision.core.conventions.angle_between_rotations)."""
    Rr = _matmul3(Ra.T, Rb)
    s0 = Rr[2, 1] - Rr[1, 2]
    s1 = Rr[0, 2] - Rr[2, 0]
    s2 = Rr[1, 0] - Rr[0, 1]
    s = 0.5 * np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    c = 0.5 * (Rr[0, 0] + Rr[1, 1] + Rr[2, 2] - 1.0)
    return np.arctan2(s, c)


@njit(cache=True)
def grid_angles(q, R):
    """Rotor grid angles (alpha, beta) rad of the stator direction q at pose R
    (gridvision.core.conventions.rotor_alpha_beta_from_direction of q @ R)."""
    d0 = q[0] * R[0, 0] + q[1] * R[1, 0] + q[2] * R[2, 0]
    d1 = q[0] * R[0, 1] + q[1] * R[1, 1] + q[2] * R[2, 1]
    d2 = q[0] * R[0, 2] + q[1] * R[1, 2] + q[2] * R[2, 2]
    rho = np.hypot(d1, d2)
    return np.arctan2(rho, d0), np.arctan2(d2, d1) % (2.0 * np.pi)


@njit(cache=True)
def project_point(p0, p1, p2, cam):
    """Pixel (u, v) of a stator-frame point through the camera vector (Camera.project: NaN
    beyond the lens's r2_limit)."""
    x0 = p0 - cam[0]
    x1 = p1 - cam[1]
    x2 = p2 - cam[2]
    X = x0 * cam[3] + x1 * cam[6] + x2 * cam[9]
    Y = x0 * cam[4] + x1 * cam[7] + x2 * cam[10]
    Z = x0 * cam[5] + x1 * cam[8] + x2 * cam[11]
    x = X / Z
    y = Y / Z
    code = int(cam[16])
    if code != 0:
        if x * x + y * y > cam[22]:
            return np.nan, np.nan
        x, y = _distort(x, y, code, cam[17:22])
    return cam[12] * x + cam[14], cam[13] * y + cam[15]


@njit(cache=True)
def element_centre_px(q, R, da, db, radius, cam):
    """Pixel (u, v) of the centre of the grid element holding the direction q at pose R
    (gridvision.encoder.tracking.choose_window)."""
    a, b = grid_angles(q, R)
    ac = (np.floor(a / da) + 0.5) * da
    bc = (np.floor(b / db) + 0.5) * db
    sa = np.sin(ac)
    e0 = np.cos(ac)
    e1 = sa * np.cos(bc)
    e2 = sa * np.sin(bc)
    p0 = (R[0, 0] * e0 + R[0, 1] * e1 + R[0, 2] * e2) * radius
    p1 = (R[1, 0] * e0 + R[1, 1] * e1 + R[1, 2] * e2) * radius
    p2 = (R[2, 0] * e0 + R[2, 1] * e1 + R[2, 2] * e2) * radius
    return project_point(p0, p1, p2, cam)


@njit(cache=True)
def fit_rotation(R0, d, fam, idx, mmpp, da, db, radius, huber, outlier, iterations):
    """Gauss-Newton with Huber weights and a robust inlier update (gridvision.encoder.solvers.fit_rotation).

    Returns R, residuals (n,), inlier (n,), H (3, 3) unweighted over the inliers, the initial
    residuals (n,), iterations, converged, rms over the inliers, cov_stator (3, 3) (inf where
    the normal matrix is singular).
    """
    n = d.shape[0]
    R = R0.copy()
    inl = np.ones(n, np.bool_)
    converged = False
    its = 0
    r0 = np.empty(0)
    for it in range(1, iterations + 1):
        its = it
        r, H, g = normal_equations(R, d, fam, idx, mmpp, da, db, radius, huber, inl)
        if it == 1:
            r0 = r
        x, ok = solve3(H, g)
        if not ok:
            break
        omega = -x
        R = _matmul3(R, exp_so3(omega))
        if it >= 2:
            cnt = 0
            for i in range(n):
                if inl[i]:
                    cnt += 1
            if cnt > 0:
                a = np.empty(cnt)
                j = 0
                for i in range(n):
                    if inl[i]:
                        a[j] = abs(r[i])
                        j += 1
                mad = 4.0 * 1.4826 * np.median(a)
            else:
                mad = outlier
            lim = max(outlier, mad)
            for i in range(n):
                inl[i] = abs(r[i]) < lim
        if np.sqrt(omega[0] * omega[0] + omega[1] * omega[1] + omega[2] * omega[2]) < 1e-9:
            converged = True
            break
    # the final inliers and their unweighted normal matrix, in one pass over the points (the
    # residuals and Jacobian rows of normal_equations at R, summed over |r| < outlier in order)
    r = np.empty(n)
    H = np.zeros((3, 3))
    J = np.empty(3)
    n_in = 0
    ss = 0.0
    for i in range(n):
        res = _residual(R, d, i, fam, idx, mmpp, da, db, radius, J)
        r[i] = res
        inl[i] = abs(res) < outlier
        if not inl[i]:
            continue
        n_in += 1
        ss += res * res
        sc = radius / mmpp[i]
        for p in range(3):
            jp = J[p] * sc
            for q in range(3):
                H[p, q] += 1.0 * jp * J[q] * sc
    rms = np.sqrt(ss / n_in) if n_in else np.inf
    dof = max(n_in - 3, 1)
    cov = np.full((3, 3), np.inf)
    Hinv = np.empty((3, 3))
    good = True
    e = np.zeros(3)
    for c in range(3):
        e[:] = 0.0
        e[c] = 1.0
        col, ok = solve3(H, e)
        if not ok:
            good = False
            break
        for k in range(3):
            Hinv[k, c] = col[k]
    if good:
        cr = (ss / dof) * Hinv
        if np.all(np.isfinite(cr)):
            cov = _matmul3(_matmul3(R, cr), R.T)
    return R, r, inl, H, r0, its, converged, rms, cov


@njit(cache=True)
def percentile_moved(r, r0, inl, q):
    """The q-th percentile (linear, numpy's default) of |r - r0| over the inliers; inf if none."""
    cnt = 0
    for i in range(r.shape[0]):
        if inl[i]:
            cnt += 1
    if cnt == 0:
        return np.inf
    a = np.empty(cnt)
    j = 0
    for i in range(r.shape[0]):
        if inl[i]:
            a[j] = abs(r[i] - r0[i])
            j += 1
    return np.percentile(a, q)


@njit(cache=True)
def _protection(H, ss, n, k, b):
    if n < 4:
        return np.inf
    ev = np.linalg.eigvalsh(H)
    for i in range(3):
        if not np.isfinite(ev[i]):
            return np.inf
    if ev[0] <= 0.0:
        return np.inf
    lam = 1.0 / ev[0]
    s = np.sqrt(ss / (n - 3))
    return k * s * np.sqrt(lam) + b * np.sqrt(n * lam)


@njit(cache=True)
def protection(H, r, inl, k, b):
    """Protection level (rad) of a least-squares fit (gridvision.encoder.judge.protection_rad) from its
    unweighted normal matrix H and the residuals r of the points where ``inl``."""
    n = 0
    ss = 0.0
    for i in range(r.shape[0]):
        if inl[i]:
            n += 1
            ss += r[i] * r[i]
    return _protection(np.ascontiguousarray(H), ss, n, k, b)


@njit(cache=True)
def sensor_checks(R, d, fam, idx, mmpp, sensor, inl, n_sensors, da, db, radius, k, b):
    """Each sensor's own evidence against the joint fit R (gridvision.encoder.judge): per sensor s,
    over its inlier points, the normal equations (no Huber weights), the angle of one
    Gauss-Newton step ``|H_s^-1 g_s|`` (inf when singular or not finite), and the protection
    level of its points alone.  Returns (points (S,), disagreement rad (S,), protection rad (S,))."""
    H = np.zeros((n_sensors, 3, 3))
    g = np.zeros((n_sensors, 3))
    ss = np.zeros(n_sensors)
    cnt = np.zeros(n_sensors, np.int64)
    J = np.empty(3)
    for i in range(d.shape[0]):
        if not inl[i]:
            continue
        s = sensor[i]
        res = _residual(R, d, i, fam, idx, mmpp, da, db, radius, J)
        sc = radius / mmpp[i]
        cnt[s] += 1
        ss[s] += res * res
        for p in range(3):
            jp = J[p] * sc
            g[s, p] += jp * res
            for q in range(3):
                H[s, p, q] += jp * J[q] * sc
    dis = np.full(n_sensors, np.inf)
    pl = np.full(n_sensors, np.inf)
    for s in range(n_sensors):
        Hs = H[s].copy()
        x, ok = solve3(Hs, g[s].copy())
        if ok:
            v = np.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
            if np.isfinite(v):
                dis[s] = v
        pl[s] = _protection(Hs, ss[s], cnt[s], k, b)
    return cnt, dis, pl


# --------------------------------------------------------------------------- judge, features


@njit(cache=True)
def _copy_lines(o, s, dsrc, fsrc, isrc, msrc, esrc, rsrc, d, fam, idx, mm, sensor, edge, frac):
    for i in range(fsrc.shape[0]):
        d[o, 0] = dsrc[i, 0]
        d[o, 1] = dsrc[i, 1]
        d[o, 2] = dsrc[i, 2]
        fam[o] = fsrc[i]
        idx[o] = isrc[i]
        mm[o] = msrc[i]
        sensor[o] = s
        edge[o] = esrc[i]
        frac[o] = rsrc[i]
        o += 1
    return o


@njit(cache=True)
def stack_lines2(d1, f1, i1, m1, e1, r1, d2, f2, i2, m2, e2, r2):
    """The line points of two sensors stacked for the fit (gridvision.encoder.tracking.observations):
    each sensor's d_stator (n_s, 3), family, index, mm_per_px, edge, frac (n_s,) -> the stacked
    arrays and the sensor index (0, 1) of each point."""
    n = f1.shape[0] + f2.shape[0]
    d = np.empty((n, 3))
    fam = np.empty(n, np.int64)
    idx = np.empty(n, np.int64)
    mm = np.empty(n)
    sensor = np.empty(n, np.int64)
    edge = np.empty(n, np.int64)
    frac = np.empty(n)
    o = _copy_lines(0, 0, d1, f1, i1, m1, e1, r1, d, fam, idx, mm, sensor, edge, frac)
    _copy_lines(o, 1, d2, f2, i2, m2, e2, r2, d, fam, idx, mm, sensor, edge, frac)
    return d, fam, idx, mm, sensor, edge, frac


@njit(cache=True)
def edge_keys(sensor, family, index, edge):
    """Key of the grid edge each point lies on: ((sensor 2 + family) 1000 + index) 1000 + edge."""
    n = sensor.shape[0]
    out = np.empty(n, np.int64)
    for i in range(n):
        out[i] = ((sensor[i] * 2 + family[i]) * 1000 + index[i]) * 1000 + edge[i]
    return out


@njit(cache=True)
def edge_scatter(residuals_px, sensor, family, index, edge, frac, inlier, min_sites):
    """:func:`local_scatter` with the edges keyed by :func:`edge_keys`."""
    return local_scatter(residuals_px, edge_keys(sensor, family, index, edge), frac, inlier, min_sites)


@njit(cache=True)
def local_scatter(residuals_px, group, frac, inlier, min_sites):
    """Noise along each grid edge and the fit's residual over the same points
    (gridvision.encoder.judge.local_scatter_px): (scatter px, residual px, dof); NaN, NaN, 0 if no edge
    qualifies."""
    n = residuals_px.shape[0]
    keep = inlier.copy()
    scatter = np.nan
    resid = np.nan
    for _ in range(2):
        m_k = 0
        for i in range(n):
            if keep[i]:
                m_k += 1
        if m_k == 0:
            return np.nan, np.nan, 0
        r = np.empty(m_k)
        g = np.empty(m_k, np.int64)
        f = np.empty(m_k)
        pos = np.empty(m_k, np.int64)
        j = 0
        for i in range(n):
            if keep[i]:
                r[j] = residuals_px[i]
                g[j] = group[i]
                f[j] = frac[i]
                pos[j] = i
                j += 1
        order = np.argsort(g, kind="mergesort")
        inv = np.empty(m_k, np.int64)
        n_g = 0
        for t in range(m_k):
            if t > 0 and g[order[t]] != g[order[t - 1]]:
                n_g += 1
            inv[order[t]] = n_g
        n_g += 1
        S1 = np.zeros(n_g)
        St = np.zeros(n_g)
        Stt = np.zeros(n_g)
        Sr = np.zeros(n_g)
        Str = np.zeros(n_g)
        for t in range(m_k):
            c = inv[t]
            S1[c] += 1.0
            St[c] += f[t]
            Stt[c] += f[t] * f[t]
            Sr[c] += r[t]
            Str[c] += f[t] * r[t]
        ok = np.empty(n_g, np.bool_)
        A = np.zeros(n_g)
        B = np.zeros(n_g)
        for c in range(n_g):
            det = S1[c] * Stt[c] - St[c] ** 2
            ok[c] = (S1[c] >= min_sites) and (det > 1e-12)
            if ok[c]:
                A[c] = (Stt[c] * Sr[c] - St[c] * Str[c]) / det
                B[c] = (S1[c] * Str[c] - St[c] * Sr[c]) / det
        left = np.empty(m_k)
        n_use = 0
        for t in range(m_k):
            left[t] = r[t] - A[inv[t]] - B[inv[t]] * f[t]
            if ok[inv[t]]:
                n_use += 1
        if n_use == 0:
            return np.nan, np.nan, 0
        al = np.empty(n_use)
        j = 0
        for t in range(m_k):
            if ok[inv[t]]:
                al[j] = abs(left[t])
                j += 1
        sigma = 1.4826 * np.median(al) * np.sqrt(5.0 / 3.0) + 1e-3
        n_bad = 0
        for t in range(m_k):
            if ok[inv[t]] and abs(left[t]) > 4.0 * sigma:
                keep[pos[t]] = False
                n_bad += 1
        dof = 0.0
        for c in range(n_g):
            if ok[c]:
                dof += S1[c] - 2
        sl = 0.0
        sr = 0.0
        for t in range(m_k):
            if ok[inv[t]]:
                sl += left[t] ** 2
                sr += r[t] ** 2
        if dof > 0:
            scatter = np.sqrt(sl / dof)
            resid = np.sqrt(sr / n_use)
        if n_bad == 0:
            break
    if not dof > 0:
        return np.nan, np.nan, 0
    return scatter, resid, int(dof)


@njit(cache=True)
def sensor_counts(family, index, edge, frac, sensor, inlier, n_sensors, n_beta, min_sites):
    """Per sensor (sensor (n,) in 0 .. n_sensors - 1): its inlier points and :func:`count_nodes`
    of all its points."""
    nodes = np.zeros(n_sensors, np.int64)
    points = np.zeros(n_sensors, np.int64)
    for i in range(sensor.shape[0]):
        if inlier[i]:
            points[sensor[i]] += 1
    for s in range(n_sensors):
        m = sensor == s
        nodes[s] = count_nodes(family[m], index[m], edge[m], frac[m], n_beta, min_sites)
    return points, nodes


@njit(cache=True)
def count_nodes(family, index, edge, frac, n_beta, min_sites):
    """Nodes whose alpha- and beta-line were both measured on both sides of them with at least
    ``min_sites`` sites each (gridvision.encoder.extract.count_nodes)."""
    n = family.shape[0]
    if n == 0:
        return 0
    # node keys (k n_beta + j) 2 + family, counted densely from the smallest (even) key
    lo = 1 << 62
    hi = 0
    keys = np.empty(2 * n, np.int64)
    for s in range(2):
        for i in range(n):
            a = family[i] == 0
            k = index[i] if a else edge[i] + s
            jj = (edge[i] + s if a else index[i]) % n_beta
            key = (k * n_beta + jj) * 2 + family[i]
            keys[s * n + i] = key
            lo = min(lo, key)
            hi = max(hi, key)
    lo -= lo % 2
    size = hi - lo + 2
    cnt = np.zeros(size, np.int64)
    pos = np.zeros(size, np.bool_)
    neg = np.zeros(size, np.bool_)
    for s in range(2):
        for i in range(n):
            key = keys[s * n + i] - lo
            t = frac[i] - s
            cnt[key] += 1
            if t > 0:
                pos[key] = True
            if t < 0:
                neg[key] = True
    out = 0
    for node in range(size // 2):
        ka = 2 * node
        kb = 2 * node + 1
        if cnt[ka] >= min_sites and pos[ka] and neg[ka] and cnt[kb] >= min_sites and pos[kb] and neg[kb]:
            out += 1
    return out


@njit(cache=True)
def _linspace5(a, b):
    """numpy.linspace(a, b, 5)."""
    out = np.empty(5)
    step = (b - a) / 4.0
    for i in range(5):
        out[i] = i * step + a
    out[4] = b
    return out


@njit(cache=True)
def window_probes(row0, row1, col0, col1, cam, radius):
    """Unit stator directions (n, 3) of the sphere points seen by a 5 x 5 lattice of a window's
    pixels (rows and columns numpy.linspace(first, last, 5), row-major; rays that miss the sphere
    left out): gridvision.rig.camera.Camera.intersect_sphere through the camera vector."""
    rows = _linspace5(float(row0), float(row1))
    cols = _linspace5(float(col0), float(col1))
    out = np.empty((25, 3))
    n = 0
    for i in range(5):
        for j in range(5):
            x, y, z, hit = _ray_sphere(cols[j], rows[i], cam, radius)
            if hit:
                out[n, 0] = x / radius
                out[n, 1] = y / radius
                out[n, 2] = z / radius
                n += 1
    return out[:n]


@njit(cache=True)
def window_index_ranges(row0, row1, col0, col1, cam, radius, R, da, db, n_alpha, n_beta):
    """:func:`index_ranges` of the window's probe lattice (:func:`window_probes`); k_hi < k_lo
    when no probe ray meets the sphere."""
    d = window_probes(row0, row1, col0, col1, cam, radius)
    if d.shape[0] == 0:
        return 1, 0, 0, 0, False
    return index_ranges(d, R, da, db, n_alpha, n_beta)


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


# --------------------------------------------------------------------------- rendering

_F = np.float32


@njit(cache=True, error_model="numpy")
def _atan2f(y, x):
    """atan2 in float32 without branches (so that loops over it vectorise): Cephes' atanf
    polynomial after reduction to [0, tan(pi/8)], max error ~2e-7 rad, like numpy's float32
    arctan2; quadrant as numpy's, in (-pi, pi]."""
    ax = abs(x)
    ay = abs(y)
    big = ay > ax
    mx = ay if big else ax
    mn = ax if big else ay
    # t = mn / mx, and above tan(pi / 8) (t - 1) / (t + 1) = (mn - mx) / (mn + mx): one division
    hi = mn > _F(0.41421356237309503) * mx
    num = mn - mx if hi else mn
    den = mn + mx if hi else mx
    t = num / (den if den > _F(0.0) else _F(1.0))
    z = t * t
    a = (
        ((_F(8.05374449538e-2) * z - _F(1.38776856032e-1)) * z + _F(1.99777106478e-1)) * z - _F(3.33329491539e-1)
    ) * z * t + t
    a = a + _F(0.7853981633974483) if hi else a
    a = _F(1.5707963267948966) - a if big else a
    a = _F(3.141592653589793) - a if x < _F(0.0) else a
    return -a if y < _F(0.0) else a


@njit(cache=True, error_model="numpy", nogil=True)
def grid_box_reflectance(P, R, footprint, hit, radius, half_width, da, db, background, ink, spp, out, tmp):
    """Mean reflectance per pixel of a plain grid with box-profile lines
    (gridvision.render.exact's fast path: gridvision.rig.pattern.reflectance for a uniform line
    table, no texture or defects), float32 throughout.

    P : (3, n) float32 unit stator directions of the n = pixels x spp sample hits (samples of
    a pixel consecutive); R : R_stator_from_rotor; footprint : (n,) float32 half-width (mm) of
    each sample's prefilter box; hit : (n,) float32, 1 where the ray meets the sphere, 0 where
    it misses (reflectance 0); radius, half_width (mm), da, db (rad), background, ink (line minus
    background reflectance): float32.  Per sample: rotor direction (u, v, w) = R^T p, alpha = atan2(sqrt(v^2 +
    w^2), u), beta = atan2(w, v) (:func:`_atan2f`); the distance to the nearest line, min(|alpha - k d_alpha|,
    sin(alpha) |beta - j d_beta|) (rad), gives the ink coverage of the box over the line,
    min(max((hw + s) / 2s - d R / 2s, 0), hw / s, 1); out (pixels,) float32 = the mean of the
    pixel's samples.  ``tmp``: a float32 work buffer whose length is a multiple of spp.
    """
    n = P.shape[1]
    r00 = _F(R[0, 0])
    r01 = _F(R[0, 1])
    r02 = _F(R[0, 2])
    r10 = _F(R[1, 0])
    r11 = _F(R[1, 1])
    r12 = _F(R[1, 2])
    r20 = _F(R[2, 0])
    r21 = _F(R[2, 1])
    r22 = _F(R[2, 2])
    P0 = P[0]
    P1 = P[1]
    P2 = P[2]
    zero = _F(0.0)
    one = _F(1.0)
    two = _F(2.0)
    ch = tmp.shape[0]
    ida = one / da
    idb = one / db
    for c0 in range(0, n, ch):
        c1 = min(c0 + ch, n)
        for i in range(c0, c1):
            x0 = P0[i]
            x1 = P1[i]
            x2 = P2[i]
            u = r00 * x0 + r10 * x1 + r20 * x2
            v = r01 * x0 + r11 * x1 + r21 * x2
            w = r02 * x0 + r12 * x1 + r22 * x2
            rho = np.sqrt(v * v + w * w)
            a = _atan2f(rho, u)
            b = _atan2f(w, v)
            d_a = abs(a - np.rint(a * ida) * da)
            d_b = abs(b - np.rint(b * idb) * db) * rho
            d = d_a if d_a < d_b else d_b
            s = footprint[i]
            s2 = two * s
            c = (half_width + s) / s2 - d * (radius / s2)
            c = c if c > zero else zero
            cap = half_width / s
            cap = cap if cap < one else one
            c = c if c < cap else cap
            r = c * ink + background
            tmp[i - c0] = r * hit[i]
        if spp == 4:  # the default, unrolled: the same sums ((s0 + s1) + s2) + s3
            q0 = c0 // 4
            for q in range((c1 - c0) // 4):
                out[q0 + q] = (((tmp[4 * q] + tmp[4 * q + 1]) + tmp[4 * q + 2]) + tmp[4 * q + 3]) / _F(4.0)
        else:
            for q in range(c0 // spp, c1 // spp):
                acc = zero
                for t in range(spp):
                    acc += tmp[q * spp + t - c0]
                out[q] = acc / _F(spp)
    return out


@njit(cache=True, nogil=True)
def expose(refl, gain, offset, full_scale, dark_dn, out):
    """Digital numbers of a frame without blur or noise (gridvision.render.imaging): irradiance
    refl * gain + offset, times full scale plus the dark signal, rounded and clipped to
    0 .. full_scale, in float32 as numpy evaluates it; ``out`` (h, w) uint8 or uint16."""
    h, w = refl.shape
    fs = _F(full_scale)
    dk = _F(dark_dn)
    for i in range(h):
        for j in range(w):
            e = refl[i, j] * gain[i, j] + offset[i, j]
            dn = np.rint(e * fs + dk)
            dn = dn if dn > _F(0.0) else _F(0.0)
            dn = dn if dn < fs else fs
            out[i, j] = dn
    return out


@njit(cache=True)
def _ink_H(z, sigma):
    """E[max(z + sigma N, 0)^2] / 2 and its derivative E[max(z + sigma N, 0)] for a standard
    normal N (max(z, 0)^2 / 2 and max(z, 0) at sigma = 0): gridvision.encoder.linefit's _H, _Hp."""
    if sigma <= 0.0:
        m = z if z > 0.0 else 0.0
        return 0.5 * m * m, m
    r = z / sigma
    cdf = 0.5 * math.erfc(-r / math.sqrt(2.0))
    pdf = math.exp(-0.5 * r * r) / math.sqrt(2.0 * math.pi)
    return 0.5 * ((z * z + sigma * sigma) * cdf + z * sigma * pdf), z * cdf + sigma * pdf


@njit(cache=True)
def profile_ink(x, W, a, b, taps, weights, sigma):
    """The profile line fit's model pixel (gridvision.encoder.linefit): the ink fraction of
    pixels at ``x`` (n, M) px along each site's normal from a box line of width ``W`` (n, 1)
    px, the box convolved with the pixel aperture's projection (boxes of ``a``, ``b`` (n, 1)
    px: four kinks) and the blur (``taps`` (n, T) px with ``weights`` (T,), and a Gaussian of
    ``sigma`` px); with its derivatives with respect to x and W.  The same sums as linefit's
    numpy form, in one pass with no (n, M, T, 4) temporaries.  Returns (P, dP/dx, dP/dW)."""
    n, M = x.shape
    T = weights.shape[0]
    P = np.empty((n, M))
    dx = np.empty((n, M))
    dW = np.empty((n, M))
    sj = (1.0, -1.0, -1.0, 1.0)
    for i in range(n):
        ai = a[i, 0]
        bi = b[i, 0] if b[i, 0] > 0.02 else 0.02
        xj = (-(ai + bi) / 2, -(ai - bi) / 2, (ai - bi) / 2, (ai + bi) / 2)
        half = W[i, 0] / 2
        ab = ai * bi
        for m in range(M):
            sp = 0.0
            sx = 0.0
            sw = 0.0
            for t in range(T):
                base = x[i, m] - taps[i, t]
                for j in range(4):
                    c = weights[t] * sj[j]
                    z = base - xj[j]
                    Hp, hp = _ink_H(z + half, sigma)
                    Hm, hm = _ink_H(z - half, sigma)
                    sp += c * (Hp - Hm)
                    sx += c * (hp - hm)
                    sw += c * (hp + hm)
            P[i, m] = sp / ab
            dx[i, m] = sx / ab
            dW[i, m] = 0.5 * sw / ab
    return P, dx, dW


@njit(cache=True, error_model="numpy")
def undistort_points(xy_d, code, d, iterations):
    """:func:`gridvision.rig.camera.undistort` for ``(n, 2)`` distorted normalised points (code 1
    pinhole k1 k2 p1 p2 k3: :func:`_undistort`; 2 fisheye k1..k4: :func:`_fisheye_angle`).  A
    point where Newton did not converge, outside the model's monotone range, comes back NaN: a
    pinhole point that distorts back more than 1e-9 from where it came; a fisheye angle whose
    residual is over 1e-9 or that lies outside [0, pi/2)."""
    n = xy_d.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        xd = xy_d[i, 0]
        yd = xy_d[i, 1]
        good = True
        if code == 2:
            rd = math.sqrt(xd * xd + yd * yd)
            x, y = xd, yd
            if rd >= 1e-12:
                th = _fisheye_angle(rd, d, iterations)
                t2 = th * th
                res = th * (1.0 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3])))) - rd
                good = not (abs(res) > 1e-9 or th < 0 or th >= math.pi / 2)
                sc = math.tan(th) / rd
                x, y = xd * sc, yd * sc
        else:
            x, y = _undistort(xd, yd, code, d, iterations)
            bx, by = _distort(x, y, code, d)
            good = abs(bx - xd) < 1e-9 and abs(by - yd) < 1e-9
        out[i, 0] = x if good else np.nan
        out[i, 1] = y if good else np.nan
    return out
