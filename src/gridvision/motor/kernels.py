"""Compiled inner loops of the motor model (numba): pole-pair terms, the torque, and the
patent's FIG. 10 allocation for a batch of requests.

The arithmetic is the one :mod:`gridvision.motor` writes in numpy (and ``docs/motor.md``
derives); the numpy functions there are the readable reference and the tests hold the two
together.  The extreme eigenpairs of A_I come from a Householder tridiagonalisation, Sturm
bisection and inverse iteration, because LAPACK's general ``syevd`` costs ~30 us on a 15 x 15
matrix here and only one eigenpair per matrix is needed.  Compiled on first use and cached on
disk (``cache=True``); a division by zero gives inf / nan (``error_model="numpy"``), which the
checks after each step catch, never an exception.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
from numba import njit

MU0 = 4e-7 * math.pi

# failure codes (gridvision.motor.PATENT_REASONS)
OK, INFEASIBLE, DEPENDENT, NO_PAIR, NO_ROOT, NO_BACKSUB = 0, 1, 2, 3, 4, 5
#: Durand-Kerner sweeps at most (see _poly_roots)
DK_SWEEPS = 100
#: sign choices (of four per root) that go on to Newton, best residual in eq. 32c first
NEWTON_SIGNS = 4


@njit(cache=True, error_model="numpy")
def permeance(phi, model, prm, tx, ty, tm):
    """(P, dP/dphi) of one pair: model 0 overlap (prm = R, g, r1, r2, leak), 1 table (knots)."""
    if model == 0:
        R, g, r1, r2, leak = prm[0], prm[1], prm[2], prm[3], prm[4]
        d = R * phi
        lo = abs(r1 - r2)
        hi = r1 + r2
        if d <= lo:
            rm = min(r1, r2)
            return MU0 * math.pi * rm * rm / g + leak, 0.0
        if d >= hi:
            return leak, 0.0
        c1 = (d * d + r1 * r1 - r2 * r2) / (2.0 * d * r1)
        c2 = (d * d + r2 * r2 - r1 * r1) / (2.0 * d * r2)
        c1 = min(1.0, max(-1.0, c1))
        c2 = min(1.0, max(-1.0, c2))
        q = (-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2)
        q = math.sqrt(q) if q > 0.0 else 0.0
        area = r1 * r1 * math.acos(c1) + r2 * r2 * math.acos(c2) - 0.5 * q
        return MU0 * area / g + leak, -MU0 * R * (q / d) / g
    nk = tx.shape[0]
    if phi >= tx[nk - 1]:
        return ty[nk - 1], 0.0
    t = max(phi, 0.0)
    k = np.searchsorted(tx, t, side="right") - 1
    if k > nk - 2:
        k = nk - 2
    if k < 0:
        k = 0
    h = tx[k + 1] - tx[k]
    s = (t - tx[k]) / h
    s2 = s * s
    s3 = s2 * s
    P = (
        (2 * s3 - 3 * s2 + 1) * ty[k]
        + (s3 - 2 * s2 + s) * h * tm[k]
        + (-2 * s3 + 3 * s2) * ty[k + 1]
        + (s3 - s2) * h * tm[k + 1]
    )
    dP = (
        (6 * s2 - 6 * s) * ty[k]
        + (3 * s2 - 4 * s + 1) * h * tm[k]
        + (-6 * s2 + 6 * s) * ty[k + 1]
        + (3 * s2 - 2 * s) * h * tm[k + 1]
    ) / h
    return P, dP


@njit(cache=True, error_model="numpy")
def pair_sums(S, Rp, R, model, prm, tx, ty, tm, cos_cut, P_far, w, Pj):
    """Fill ``w (3, n_s)`` = sum_i dP/dphi(phi_ij) e_ij and ``Pj (n_s,)`` = sum_i P_ij for
    the orientation ``R``; pairs with cos phi below ``cos_cut`` have P = P_far, dP = 0."""
    ns = S.shape[0]
    nr = Rp.shape[0]
    for j in range(ns):
        w[0, j] = 0.0
        w[1, j] = 0.0
        w[2, j] = 0.0
        Pj[j] = 0.0
    for i in range(nr):
        cx = R[0, 0] * Rp[i, 0] + R[0, 1] * Rp[i, 1] + R[0, 2] * Rp[i, 2]
        cy = R[1, 0] * Rp[i, 0] + R[1, 1] * Rp[i, 1] + R[1, 2] * Rp[i, 2]
        cz = R[2, 0] * Rp[i, 0] + R[2, 1] * Rp[i, 1] + R[2, 2] * Rp[i, 2]
        for j in range(ns):
            sx, sy, sz = S[j, 0], S[j, 1], S[j, 2]
            c = sx * cx + sy * cy + sz * cz
            if c < cos_cut:
                Pj[j] += P_far
                continue
            ex = sy * cz - sz * cy
            ey = sz * cx - sx * cz
            ez = sx * cy - sy * cx
            sn = math.sqrt(ex * ex + ey * ey + ez * ez)
            phi = math.atan2(sn, c)
            P, dP = permeance(phi, model, prm, tx, ty, tm)
            Pj[j] += P
            if dP != 0.0 and sn > 1e-12:
                f = dP / sn
                w[0, j] += f * ex
                w[1, j] += f * ey
                w[2, j] += f * ez


@njit(cache=True, error_model="numpy")
def torque_batch(S, Rp, Rs, Us, model, prm, tx, ty, tm, cos_cut, P_far, out):
    """``out (N, 3)``: T = 1/2 sum_j (U_j - V)^2 w_j for orientations ``Rs (N, 3, 3)`` and mmfs
    ``Us (N, n_s)`` (the patent's direct sum, grouped by stator pole)."""
    ns = S.shape[0]
    w = np.empty((3, ns))
    Pj = np.empty(ns)
    for k in range(Rs.shape[0]):
        pair_sums(S, Rp, Rs[k], model, prm, tx, ty, tm, cos_cut, P_far, w, Pj)
        tot = 0.0
        V = 0.0
        for j in range(ns):
            tot += Pj[j]
            V += Pj[j] * Us[k, j]
        V = V / tot if tot > 0.0 else 0.0
        for a in range(3):
            out[k, a] = 0.0
        for j in range(ns):
            y = Us[k, j] - V
            for a in range(3):
                out[k, a] += 0.5 * y * y * w[a, j]


# --------------------------------------------------------------------------- eigen


@njit(cache=True, error_model="numpy")
def _tridiagonalise(A, diag, off, V):
    """Householder: A (n, n) symmetric, overwritten; T = Q^T A Q with Q = H_0 ... H_{n-3},
    H_k = I - 2 v_k v_k^T (v_k in V[k, k+1:], unit or zero; V's last row is scratch)."""
    n = A.shape[0]
    p = V[n - 1]
    for k in range(n - 2):
        nrm = 0.0
        for i in range(k + 1, n):
            nrm += A[i, k] * A[i, k]
        nrm = math.sqrt(nrm)
        for i in range(n):
            V[k, i] = 0.0
        if nrm == 0.0:
            off[k] = 0.0
            continue
        x0 = A[k + 1, k]
        alpha = -nrm if x0 >= 0 else nrm
        vn = 0.0
        for i in range(k + 1, n):
            V[k, i] = A[i, k]
        V[k, k + 1] -= alpha
        for i in range(k + 1, n):
            vn += V[k, i] * V[k, i]
        vn = math.sqrt(vn)
        if vn == 0.0:
            off[k] = A[k + 1, k]
            continue
        for i in range(k + 1, n):
            V[k, i] /= vn
        # p = A22 v, w = 2 p - 2 (v.p) v, A22 -= v w^T + w v^T
        vp = 0.0
        for i in range(k + 1, n):
            s = 0.0
            for j in range(k + 1, n):
                s += A[i, j] * V[k, j]
            p[i] = s
            vp += V[k, i] * s
        for i in range(k + 1, n):
            p[i] = 2.0 * p[i] - 2.0 * vp * V[k, i]
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                A[i, j] -= V[k, i] * p[j] + p[i] * V[k, j]
        off[k] = alpha
    for i in range(n):
        diag[i] = A[i, i]
    if n >= 2:
        off[n - 2] = A[n - 1, n - 2]


@njit(cache=True, error_model="numpy")
def _sturm_below(diag, off, x):
    """Number of eigenvalues of the tridiagonal matrix below x."""
    n = diag.shape[0]
    count = 0
    q = diag[0] - x
    if q < 0:
        count += 1
    for i in range(1, n):
        if q == 0.0:
            q = 1e-300
        q = diag[i] - x - off[i - 1] * off[i - 1] / q
        if q < 0:
            count += 1
    return count


@njit(cache=True, error_model="numpy")
def _tridiag_solve(diag, off, sigma, b, x, work):
    """Solve (T - sigma I) x = b, T symmetric tridiagonal, by elimination with partial pivoting
    (``work (5, n)`` scratch)."""
    n = diag.shape[0]
    d = work[0]
    u = work[1]
    u2 = work[2]
    lo = work[3]
    rhs = work[4]
    for i in range(n):
        d[i] = diag[i] - sigma
        u[i] = off[i] if i < n - 1 else 0.0
        u2[i] = 0.0
        lo[i] = off[i - 1] if i > 0 else 0.0
        rhs[i] = b[i]
    for i in range(n - 1):
        if abs(lo[i + 1]) > abs(d[i]):
            t = d[i]
            d[i] = lo[i + 1]
            lo[i + 1] = t
            t = u[i]
            u[i] = d[i + 1]
            d[i + 1] = t
            t = u2[i]
            u2[i] = u[i + 1]
            u[i + 1] = t
            t = rhs[i]
            rhs[i] = rhs[i + 1]
            rhs[i + 1] = t
        if d[i] == 0.0:
            d[i] = 1e-300
        m = lo[i + 1] / d[i]
        d[i + 1] -= m * u[i]
        u[i + 1] -= m * u2[i]
        rhs[i + 1] -= m * rhs[i]
    if d[n - 1] == 0.0:
        d[n - 1] = 1e-300
    x[n - 1] = rhs[n - 1] / d[n - 1]
    if n >= 2:
        x[n - 2] = (rhs[n - 2] - u[n - 2] * x[n - 1]) / d[n - 2]
    for i in range(n - 3, -1, -1):
        x[i] = (rhs[i] - u[i] * x[i + 1] - u2[i] * x[i + 2]) / d[i]


@njit(cache=True, error_model="numpy")
def extreme_eigenpair(A, want_max, u, work):
    """The largest (``want_max``) or smallest eigenvalue of symmetric ``A (n, n)`` (overwritten)
    and its unit eigenvector in ``u``; ``work (n + 9, n)`` scratch.  Householder to tridiagonal
    form, Sturm bisection to 1e-9 of the spectrum's scale, two steps of inverse iteration, back
    through the reflectors; the eigenvalue is the Rayleigh quotient of the result."""
    n = A.shape[0]
    V = work[:n]
    diag = work[n]
    off = work[n + 1]
    y = work[n + 2]
    x = work[n + 3]
    sw = work[n + 4 : n + 9]
    for i in range(n):
        off[i] = 0.0
    _tridiagonalise(A, diag, off, V)
    lo = diag[0]
    hi = diag[0]
    for i in range(n):
        r = 0.0
        if i > 0:
            r += abs(off[i - 1])
        if i < n - 1:
            r += abs(off[i])
        lo = min(lo, diag[i] - r)
        hi = max(hi, diag[i] + r)
    scale = max(abs(lo), abs(hi), 1e-300)
    lo -= 1e-12 * scale
    hi += 1e-12 * scale
    for _ in range(200):
        if hi - lo <= 1e-9 * scale:
            break
        mid = 0.5 * (lo + hi)
        c = _sturm_below(diag, off, mid)
        if want_max:
            if c == n:
                hi = mid
            else:
                lo = mid
        else:
            if c >= 1:
                hi = mid
            else:
                lo = mid
    # the shift sits outside the spectrum's end by the bisection's width, so inverse iteration
    # converges to the extreme eigenvector by a factor (width / gap) per step
    sigma = hi + 1e-9 * scale if want_max else lo - 1e-9 * scale
    for i in range(n):
        y[i] = 1.0 + 0.1 * i / n
    for _ in range(3):
        _tridiag_solve(diag, off, sigma, y, x, sw)
        nr = 0.0
        for i in range(n):
            nr += x[i] * x[i]
        nr = math.sqrt(nr)
        if nr == 0.0 or not math.isfinite(nr):
            break
        for i in range(n):
            y[i] = x[i] / nr
    # Rayleigh quotient on the tridiagonal
    lam = 0.0
    for i in range(n):
        r = diag[i] * y[i]
        if i > 0:
            r += off[i - 1] * y[i - 1]
        if i < n - 1:
            r += off[i] * y[i + 1]
        lam += y[i] * r
    for k in range(n - 3, -1, -1):
        s = 0.0
        for i in range(k + 1, n):
            s += V[k, i] * y[i]
        for i in range(k + 1, n):
            y[i] -= 2.0 * s * V[k, i]
    nr = 0.0
    for i in range(n):
        nr += y[i] * y[i]
    nr = math.sqrt(nr)
    for i in range(n):
        u[i] = y[i] / nr
    return lam


# --------------------------------------------------------------------------- small algebra


@njit(cache=True, error_model="numpy")
def _det3(M):
    return (
        M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
        - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
        + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0])
    )


@njit(cache=True, error_model="numpy")
def _inv3(M, out):
    d = _det3(M)
    if d == 0.0:
        return 0.0
    out[0, 0] = (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]) / d
    out[0, 1] = (M[0, 2] * M[2, 1] - M[0, 1] * M[2, 2]) / d
    out[0, 2] = (M[0, 1] * M[1, 2] - M[0, 2] * M[1, 1]) / d
    out[1, 0] = (M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]) / d
    out[1, 1] = (M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]) / d
    out[1, 2] = (M[0, 2] * M[1, 0] - M[0, 0] * M[1, 2]) / d
    out[2, 0] = (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]) / d
    out[2, 1] = (M[0, 1] * M[2, 0] - M[0, 0] * M[2, 1]) / d
    out[2, 2] = (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]) / d
    return d


@njit(cache=True, error_model="numpy")
def _cubic_real_roots(c2, c1, c0, out):
    """All three roots of w^3 + c2 w^2 + c1 w + c0 when they are real (returns 3), else 0."""
    q = (3.0 * c1 - c2 * c2) / 9.0
    r = (9.0 * c2 * c1 - 27.0 * c0 - 2.0 * c2 * c2 * c2) / 54.0
    disc = q * q * q + r * r
    scale = max(abs(q) ** 1.5, abs(r), 1e-300)
    if disc > 1e-10 * scale * scale:
        return 0
    if q >= 0.0:
        # triple root
        for k in range(3):
            out[k] = -c2 / 3.0
        return 3
    sq = math.sqrt(-q)
    arg = r / (sq * sq * sq)
    arg = min(1.0, max(-1.0, arg))
    th = math.acos(arg)
    for k in range(3):
        out[k] = 2.0 * sq * math.cos((th + 2.0 * math.pi * k) / 3.0) - c2 / 3.0
    return 3


@njit(cache=True, error_model="numpy")
def _null_vector(N, v):
    """A unit vector in the (near) null space of the 3x3 ``N``: the largest cross product of two
    of its rows."""
    best = -1.0
    for a in range(3):
        b = (a + 1) % 3
        x = N[a, 1] * N[b, 2] - N[a, 2] * N[b, 1]
        y = N[a, 2] * N[b, 0] - N[a, 0] * N[b, 2]
        z = N[a, 0] * N[b, 1] - N[a, 1] * N[b, 0]
        nn = x * x + y * y + z * z
        if nn > best:
            best = nn
            v[0], v[1], v[2] = x, y, z
    nr = math.sqrt(best) if best > 0 else 0.0
    if nr == 0.0:
        return False
    for k in range(3):
        v[k] /= nr
    return True


@njit(cache=True, error_model="numpy")
def _poly_roots(c, deg, roots):
    """Durand-Kerner roots of sum_k c[k] z^k (degree ``deg`` <= 4, c[deg] != 0) into ``roots``."""
    a = np.empty(deg + 1, np.complex128)
    for k in range(deg + 1):
        a[k] = c[k] / c[deg]
    rad = 1.0
    for k in range(deg):
        rad = max(rad, 1.0 + abs(a[k]))
    z = np.empty(deg, np.complex128)
    seed = complex(0.4, 0.9)
    for k in range(deg):
        z[k] = rad * seed**k
    # quadratic convergence for simple roots (~15 sweeps); a cluster of near-multiple roots (the
    # quartic's, see patent_solve) converges only linearly and to ~1e-4: the cap stops it there
    for _ in range(DK_SWEEPS):
        change = 0.0
        for k in range(deg):
            num = a[deg]
            for m in range(deg - 1, -1, -1):
                num = num * z[k] + a[m]
            den = complex(1.0, 0.0)
            for m in range(deg):
                if m != k:
                    den *= z[k] - z[m]
            if den == 0:
                den = complex(1e-300, 0.0)
            dz = num / den
            z[k] -= dz
            change = max(change, abs(dz) / (1.0 + abs(z[k])))
        if change < 1e-12:
            break
    for k in range(deg):
        roots[k] = z[k]


@njit(cache=True, error_model="numpy")
def _quartic_closed(c, roots):
    """The four roots of sum_k c[k] z^k (c[4] != 0) by Ferrari's method in complex arithmetic
    (the resolvent cubic by Cardano, its root of largest modulus), each polished by three
    Newton steps on the quartic.  Near-multiple roots come out to ~eps^(1/4), as from any method."""
    a = c[3] / c[4]
    b = c[2] / c[4]
    cc = c[1] / c[4]
    d = c[0] / c[4]
    # depressed: y^4 + p y^2 + q y + r, z = y - a / 4
    p = b - 3.0 * a * a / 8.0
    q = cc - a * b / 2.0 + a * a * a / 8.0
    r = d - a * cc / 4.0 + a * a * b / 16.0 - 3.0 * a**4 / 256.0
    # resolvent m^3 + p m^2 + (p^2/4 - r) m - q^2/8 = 0, m = w - p/3
    c1 = p * p / 4.0 - r
    P = complex(c1 - p * p / 3.0)
    Qc = complex(2.0 * p**3 / 27.0 - p * c1 / 3.0 - q * q / 8.0)
    disc = cmath.sqrt(Qc * Qc / 4.0 + P * P * P / 27.0)
    C = -Qc / 2.0 + disc
    if abs(C) < abs(-Qc / 2.0 - disc):
        C = -Qc / 2.0 - disc
    m_best = complex(0.0)
    if abs(C) > 0:
        C = cmath.exp(cmath.log(C) / 3.0)
        om = complex(-0.5, math.sqrt(3.0) / 2.0)
        for k in range(3):
            Ck = C * om**k
            m = Ck - P / (3.0 * Ck) - p / 3.0
            if abs(m) > abs(m_best):
                m_best = m
    else:
        m_best = complex(-p / 3.0)
    m = m_best
    if abs(m) == 0.0:
        # p = q = r = 0 (a quadruple root) or q = 0 with a zero resolvent: y^4 + p y^2 + r
        s1 = cmath.sqrt(complex(p * p / 4.0 - r))
        y2a = -p / 2.0 + s1
        y2b = -p / 2.0 - s1
        ys = (cmath.sqrt(y2a), -cmath.sqrt(y2a), cmath.sqrt(y2b), -cmath.sqrt(y2b))
    else:
        sm = cmath.sqrt(2.0 * m)
        t = q / (2.0 * sm)
        e1 = cmath.sqrt(sm * sm - 4.0 * (p / 2.0 + m + t))
        e2 = cmath.sqrt(sm * sm - 4.0 * (p / 2.0 + m - t))
        ys = ((sm + e1) / 2.0, (sm - e1) / 2.0, (-sm + e2) / 2.0, (-sm - e2) / 2.0)
    for k in range(4):
        z = ys[k] - a / 4.0
        for _ in range(3):
            f = (((z + a) * z + b) * z + cc) * z + d
            df = ((4.0 * z + 3.0 * a) * z + 2.0 * b) * z + cc
            if df == 0:
                break
            z -= f / df
        roots[k] = z


@njit(cache=True, error_model="numpy")
def _roots_rebuild(c, roots):
    """Whether prod (z - roots_k) matches the monic quartic c / c[4] to 1e-9 of its largest
    coefficient."""
    e = np.zeros(5, np.complex128)
    e[0] = 1.0
    for k in range(4):
        for m in range(k + 1, 0, -1):
            e[m] = e[m - 1] - roots[k] * e[m]
        e[0] = -roots[k] * e[0]
    scale = 0.0
    for k in range(5):
        scale = max(scale, abs(c[k] / c[4]))
    for k in range(5):
        if abs(e[k] - c[k] / c[4]) > 1e-9 * scale:
            return False
    return True


# --------------------------------------------------------------------------- FIG. 10


@njit(cache=True, error_model="numpy")
def _torque_eqs(B, x, t, f, J):
    """f_I = 1/2 x^T B_I x - t_I and J[I, :] = B_I x."""
    for I in range(3):
        s = 0.0
        for a in range(3):
            r = 0.0
            for b in range(3):
                r += B[I, a, b] * x[b]
            J[I, a] = r
            s += x[a] * r
        f[I] = 0.5 * s - t[I]


@njit(cache=True, error_model="numpy")
def _matvec(w, a, sw, x, out):
    """out = A x for A = diag(w) - w a^T - a w^T + sw a a^T (the structure of A_I), O(n)."""
    n = x.shape[0]
    ax = 0.0
    wx = 0.0
    for c in range(n):
        ax += a[c] * x[c]
        wx += w[c] * x[c]
    for c in range(n):
        out[c] = w[c] * x[c] - w[c] * ax - a[c] * wx + sw * a[c] * ax


@njit(cache=True, error_model="numpy")
def patent_solve(w, a, t, u, A, work):
    """FIG. 10 blocks 284-294 for one request on normalised input: ``w (3, n)`` (A_I's w_jI
    scaled to O(1)), ``a (n,)`` the flux-balance weights, ``t (3,)`` the unit torque; the
    currents into ``u (n,)``; ``A (n, n)`` and ``work (n + 9, n)`` scratch.  Returns the code.

    Long on purpose: one compiled (numba) body for the whole FIG. 10 sequence, whose scratch
    arrays and early exits stay in one frame; :func:`gridvision.motor.model` keeps the readable
    numpy version of each block."""
    n = w.shape[1]
    W = np.zeros((3, n))  # principal control vectors u_1..u_3 (rows)
    lam = np.zeros(3)
    sw = np.zeros(3)
    ui = np.empty(n)
    for I in range(3):
        s = 0.0
        for c in range(n):
            s += w[I, c]
        sw[I] = s
        for r in range(n):
            for c in range(n):
                val = -w[I, r] * a[c] - a[r] * w[I, c] + s * a[r] * a[c]
                if r == c:
                    val += w[I, r]
                A[r, c] = val
        lam[I] = extreme_eigenpair(A, t[I] >= 0.0, ui, work)
        for c in range(n):
            W[I, c] = ui[c]
        if (t[I] > 1e-12 and lam[I] <= 1e-12) or (t[I] < -1e-12 and lam[I] >= -1e-12):
            return INFEASIBLE
    # B_I[k, l] = u_k^T A_I u_l, K[k, l] = u_k^T u_l
    B = np.zeros((3, 3, 3))
    K = np.zeros((3, 3))
    Au = np.empty(n)
    for k in range(3):
        for m in range(3):
            s = 0.0
            for c in range(n):
                s += W[k, c] * W[m, c]
            K[k, m] = s
    for I in range(3):
        for m in range(3):
            _matvec(w[I], a, sw[I], W[m], Au)
            for k in range(3):
                s = 0.0
                for c in range(n):
                    s += W[k, c] * Au[c]
                B[I, k, m] = s
        for k in range(3):
            for m in range(k + 1, 3):
                s = 0.5 * (B[I, k, m] + B[I, m, k])
                B[I, k, m] = s
                B[I, m, k] = s
    if _det3(K) < 1e-10:
        return DEPENDENT
    # eq. 30-31: a pair (p, q) decoupled by one real congruence; the patent's (1, 2) first
    G = np.zeros((3, 3))
    Minv = np.zeros((3, 3))
    M = np.zeros((3, 3))
    Nm = np.zeros((3, 3))
    w3 = np.zeros(3)
    v = np.zeros(3)
    found = -1
    pp = np.array([0, 0, 1])
    qq = np.array([1, 2, 2])
    rr = np.array([2, 1, 0])
    for k in range(3):
        p, q = pp[k], qq[k]
        X = B[p]
        Y = B[q]
        dX = _det3(X)
        dY = _det3(Y)
        if abs(dX) >= abs(dY):
            if dX == 0.0:
                continue
            _inv3(X, Minv)
            Z = Y
        else:
            _inv3(Y, Minv)
            Z = X
        for a in range(3):
            for b in range(3):
                s = 0.0
                for c in range(3):
                    s += Minv[a, c] * Z[c, b]
                M[a, b] = s
        tr = M[0, 0] + M[1, 1] + M[2, 2]
        pm = (
            M[0, 0] * M[1, 1]
            - M[0, 1] * M[1, 0]
            + M[0, 0] * M[2, 2]
            - M[0, 2] * M[2, 0]
            + M[1, 1] * M[2, 2]
            - M[1, 2] * M[2, 1]
        )
        if _cubic_real_roots(-tr, pm, -_det3(M), w3) != 3:
            continue
        good = True
        for c in range(3):
            for a in range(3):
                for b in range(3):
                    Nm[a, b] = M[a, b] - (w3[c] if a == b else 0.0)
            if not _null_vector(Nm, v):
                good = False
                break
            for a in range(3):
                G[a, c] = v[a]
        if not good or abs(_det3(G)) < 1e-8:
            continue
        found = k
        break
    if found < 0:
        return NO_PAIR
    p, q, r = pp[found], qq[found], rr[found]
    D1 = np.zeros(3)
    D2 = np.zeros(3)
    Q = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            for c in range(3):
                for d in range(3):
                    s1 += G[c, a] * B[p, c, d] * G[d, b]
                    s2 += G[c, a] * B[q, c, d] * G[d, b]
                    s3 += G[c, a] * B[r, c, d] * G[d, b]
            if a == b:
                D1[a] = s1
                D2[a] = s2
            Q[a, b] = s3
    # scale each column of Gamma so that max(|D1_k|, |D2_k|) = 1 (the patent's Gamma^T B_1 Gamma
    # = I where B_1 is definite): the squares y_k^2 are then O(1)
    for c in range(3):
        sc = max(abs(D1[c]), abs(D2[c]))
        if sc < 1e-12:
            return NO_PAIR
        f_ = 1.0 / math.sqrt(sc)
        for a in range(3):
            G[a, c] *= f_
        D1[c] /= sc
        D2[c] /= sc
        for a in range(3):
            Q[a, c] *= f_
            Q[c, a] *= f_
    Tp, Tq, Tr = t[p], t[q], t[r]
    # eq. 32a-b -> eq. 33-34: two signed squares in terms of z, the pivot's square
    best_det = -1.0
    m = 0
    for c in range(3):
        i0 = 1 if c == 0 else 0
        j0 = 1 if c == 2 else 2
        dd = abs(D1[i0] * D2[j0] - D1[j0] * D2[i0])
        if dd > best_det:
            best_det = dd
            m = c
    i = 1 if m == 0 else 0
    j = 1 if m == 2 else 2
    det = D1[i] * D2[j] - D1[j] * D2[i]
    if det == 0.0:
        return NO_PAIR
    b1 = 2.0 * (D2[j] * Tp - D1[j] * Tq) / det
    b2 = (D1[j] * D2[m] - D2[j] * D1[m]) / det
    b3 = 2.0 * (D1[i] * Tq - D2[i] * Tp) / det
    b4 = (D2[i] * D1[m] - D1[i] * D2[m]) / det
    lo = 0.0
    hi = np.inf
    for c in range(2):
        c0 = b1 if c == 0 else b3
        c1 = b2 if c == 0 else b4
        if c1 > 0:
            lo = max(lo, -c0 / c1)
        elif c1 < 0:
            hi = min(hi, -c0 / c1)
        elif c0 < 0:
            lo = np.inf
    # eq. 35: alpha = y_i, beta = y_j, gamma = y_m; L = 2 T_r - q_ii p - q_jj r - q_mm z
    qii, qjj, qmm = Q[i, i], Q[j, j], Q[m, m]
    qij, qim, qjm = Q[i, j], Q[i, m], Q[j, m]
    L0 = 2.0 * Tr - qii * b1 - qjj * b3
    L1 = -qii * b2 - qjj * b4 - qmm
    E0 = 4.0 * qij * L0
    E1 = 8.0 * qim * qjm + 4.0 * qij * L1
    pr0, pr1, pr2 = b1 * b3, b1 * b4 + b2 * b3, b2 * b4
    F0 = L0 * L0 + 4.0 * qij * qij * pr0
    F1 = 2.0 * L0 * L1 + 4.0 * qij * qij * pr1 - 4.0 * (qim * qim * b1 + qjm * qjm * b3)
    F2 = L1 * L1 + 4.0 * qij * qij * pr2 - 4.0 * (qim * qim * b2 + qjm * qjm * b4)
    E20, E21, E22 = E0 * E0, 2.0 * E0 * E1, E1 * E1
    cq = np.empty(5)
    cq[0] = F0 * F0 - pr0 * E20
    cq[1] = 2.0 * F0 * F1 - (pr0 * E21 + pr1 * E20)
    cq[2] = F1 * F1 + 2.0 * F0 * F2 - (pr0 * E22 + pr1 * E21 + pr2 * E20)
    cq[3] = 2.0 * F1 * F2 - (pr1 * E22 + pr2 * E21)
    cq[4] = F2 * F2 - pr2 * E22
    # z -> zs * z' so that the coefficients balance (|c0| = |c4|), then the degree drops only
    # where a leading coefficient vanishes against the others
    zs = 1.0
    if cq[4] != 0.0 and cq[0] != 0.0:
        zs = (abs(cq[0]) / abs(cq[4])) ** 0.25
    cmax = 0.0
    for k in range(5):
        cq[k] *= zs**k
        cmax = max(cmax, abs(cq[k]))
    if cmax == 0.0:
        return NO_ROOT
    deg = 4
    while deg > 0 and abs(cq[deg]) <= 1e-14 * cmax:
        deg -= 1
    roots = np.zeros(4, np.complex128)
    nroots = deg
    if deg == 4:
        # Ferrari is fast but loses near-multiple roots (the double squaring makes clusters when
        # Q is nearly diagonal); where its roots do not rebuild the quartic, Durand-Kerner
        _quartic_closed(cq, roots)
        if not _roots_rebuild(cq, roots):
            _poly_roots(cq, deg, roots)
    elif deg > 0:
        _poly_roots(cq, deg, roots)
    for k in range(nroots):
        roots[k] *= zs
    span = (hi - lo) if math.isfinite(hi) else 0.0
    slack = 1e-2 * (abs(span) + abs(lo) + 1.0)
    best_e = np.inf
    xb = np.zeros(3)
    y = np.zeros(3)
    x = np.zeros(3)
    f = np.zeros(3)
    J = np.zeros((3, 3))
    Jinv = np.zeros((3, 3))
    any_root = False
    res4 = np.zeros(4)
    for k in range(nroots):
        z = roots[k].real
        if abs(roots[k].imag) > 1e-2 * (1.0 + abs(roots[k])) or not (lo - slack <= z <= hi + slack):
            continue
        any_root = True
        z = min(max(z, lo), hi)
        sa = math.sqrt(max(b1 + b2 * z, 0.0))
        sb = math.sqrt(max(b3 + b4 * z, 0.0))
        sg = math.sqrt(max(z, 0.0))
        # the sign choices ordered by their residual in eq. 32c; the best NEWTON_SIGNS go on to Newton
        for sgn in range(4):
            y[i] = sa if sgn < 2 else -sa
            y[j] = sb if sgn % 2 == 0 else -sb
            y[m] = sg
            r32 = -2.0 * Tr
            for a in range(3):
                for b in range(3):
                    r32 += y[a] * Q[a, b] * y[b]
            res4[sgn] = abs(r32)
        order = np.argsort(res4)
        for oi in range(NEWTON_SIGNS):
            sgn = order[oi]
            y[i] = sa if sgn < 2 else -sa
            y[j] = sb if sgn % 2 == 0 else -sb
            y[m] = sg
            for a in range(3):
                x[a] = G[a, 0] * y[0] + G[a, 1] * y[1] + G[a, 2] * y[2]
            # Newton on the unsquared equations 29a-c (the quartic's roots cluster)
            for _ in range(8):
                _torque_eqs(B, x, t, f, J)
                if abs(f[0]) + abs(f[1]) + abs(f[2]) < 1e-14:
                    break
                dj = _inv3(J, Jinv)
                if dj == 0.0 or not math.isfinite(dj):
                    break
                for a in range(3):
                    x[a] -= Jinv[a, 0] * f[0] + Jinv[a, 1] * f[1] + Jinv[a, 2] * f[2]
            _torque_eqs(B, x, t, f, J)
            if not math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]) <= 1e-10:
                continue
            e = 0.0
            for a in range(3):
                for b in range(3):
                    e += x[a] * K[a, b] * x[b]
            if e < best_e:
                best_e = e
                for a in range(3):
                    xb[a] = x[a]
    if not any_root:
        return NO_ROOT
    if not math.isfinite(best_e):
        return NO_BACKSUB
    for a in range(n):
        u[a] = xb[0] * W[0, a] + xb[1] * W[1, a] + xb[2] * W[2, a]
    return OK


@njit(cache=True, error_model="numpy")
def patent_batch(S, Rp, Rs, Ts, model, prm, tx, ty, tm, cos_cut, P_far, U, codes):
    """The patent's allocation for ``N`` requests: orientations ``Rs (N, 3, 3)``, torques
    ``Ts (N, 3)``; currents (before the U_max step) into ``U (N, n_s)``, codes into ``codes``."""
    ns = S.shape[0]
    w = np.empty((3, ns))
    Pj = np.empty(ns)
    a = np.empty(ns)
    A = np.empty((ns, ns))
    work = np.empty((ns + 9, ns))
    t = np.empty(3)
    u = np.empty(ns)
    for k in range(Rs.shape[0]):
        for c in range(ns):
            U[k, c] = 0.0
        nT = math.sqrt(Ts[k, 0] ** 2 + Ts[k, 1] ** 2 + Ts[k, 2] ** 2)
        if nT == 0.0:
            codes[k] = OK
            continue
        pair_sums(S, Rp, Rs[k], model, prm, tx, ty, tm, cos_cut, P_far, w, Pj)
        tot = 0.0
        for j in range(ns):
            tot += Pj[j]
        sA = 0.0
        for j in range(ns):
            a[j] = Pj[j] / tot if tot > 0 else 0.0
            for I in range(3):
                sA = max(sA, abs(w[I, j]))
        if sA == 0.0:
            codes[k] = INFEASIBLE
            continue
        for I in range(3):
            for j in range(ns):
                w[I, j] /= sA
            t[I] = Ts[k, I] / nT
        code = patent_solve(w, a, t, u, A, work)
        codes[k] = code
        if code == OK:
            sc = math.sqrt(nT / sA)
            for c in range(ns):
                U[k, c] = u[c] * sc
