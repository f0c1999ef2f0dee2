"""The VR spherical motor (US 5,319,577, FIG. 10, eq. 28-37, Appendix): pole layouts, permeance,
the co-energy torque against its quadratic form, both inverse methods, the clamp, the TOML and
the CLI's JSON (recomputed here with an independent double loop over poles)."""

import json
import math

import numpy as np
import pytest

from gridvision.cli import main
from gridvision.core import conventions as cv
from gridvision.core.config import ConfigError
from gridvision.motor import kernels as mk
from gridvision.motor import model as gm

# --------------------------------------------------------------------------- tolerances (reasons)
#: central difference of the co-energy over rotations of h = 1e-6 rad: truncation h^2 |W'''| is
#: ~1e-12 relative; P is only C1 at the pole faces' tangencies (dP/dphi ~ sqrt there), which a
#: random pose meets within h with probability ~1e-5; rounding eps |W| / h ~ 1e-10 relative
FD_TORQUE_REL = 1e-6
#: float64 sums over ~120 pole pairs, two ways (direct sum vs quadratic form)
SUM_REL = 1e-11
#: torque the patent's currents make vs the request (unclamped): the roots are Newton-polished to
#: |f| <= 1e-10 on the unit problem (measured <= 5e-11 relative over 20,000 requests)
PATENT_TORQUE_REL = 1e-9
#: the reference is polished onto the constraints to 1e-9 of |T| (measured ~1e-15 typically)
REFERENCE_TORQUE_REL = 1e-8
#: energy comparisons (patent >= reference >= dual bound): SLSQP's ftol 1e-14 and the dual's
#: BFGS gtol 1e-10 on O(1) scaled problems
ENERGY_REL = 1e-6
#: the exported table (every 0.05 deg, refined geometrically towards the pole faces' tangencies,
#: where dP/dphi has square-root ends) read back by linear interpolation: measured up to 1.5e-4
#: of |T| over 200 random poses and currents (9e-5 of the slope's peak)
JSON_TABLE_REL = 1e-3


@pytest.fixture(scope="module")
def motors():
    return {name: gm.load_motor(name) for name in gm.MOTOR_PRESETS}


def _random_rotations(rng, n, motor=None):
    """``n`` random rotations, inside ``motor``'s cone when given (uniform shaft on the cap,
    uniform spin)."""
    from scipy.spatial.transform import Rotation

    if motor is None:
        return Rotation.random(n, random_state=rng).as_matrix()
    out = []
    while len(out) < n:
        R = Rotation.random(4 * n, random_state=rng).as_matrix()
        out.extend(R[gm.in_cone(motor, R)])
    return np.array(out[:n])


def _requests(rng, motor, n, t_max):
    R = _random_rotations(rng, n, motor)
    T = rng.normal(size=(n, 3))
    T *= (rng.uniform(0.05, 1.0, size=(n, 1)) * t_max) / np.linalg.norm(T, axis=1, keepdims=True)
    return R, T


# --------------------------------------------------------------------------- independent physics


def _coenergy_loop(motor, R, U):
    """W = 1/2 sum_ij P(phi_ij) (U_j - V)^2 with V from the flux balance, written pole by pole."""
    S, Rp = motor.stator_poles, motor.rotor_poles
    P = np.zeros((len(S), len(Rp)))
    for j in range(len(S)):
        for i in range(len(Rp)):
            c = R @ Rp[i]
            phi = math.atan2(np.linalg.norm(np.cross(S[j], c)), float(S[j] @ c))
            P[j, i] = float(gm.permeance_H(motor, phi)[0])
    V = sum(P[j, i] * U[j] for j in range(len(S)) for i in range(len(Rp))) / P.sum()
    return 0.5 * sum(P[j, i] * (U[j] - V) ** 2 for j in range(len(S)) for i in range(len(Rp)))


def _torque_loop(S, Rp, R, U, perm):
    """The patent's T = 1/2 sum_i sum_j (U_j - V)^2 dP/dphi e_ij, e_ij = C_sj x C_ri / (R^2 sin phi),
    as a plain double loop; ``perm(phi) -> (P, dP)``."""
    P, dP, E = {}, {}, {}
    for j in range(len(S)):
        for i in range(len(Rp)):
            cs, cr = np.asarray(S[j], float), R @ np.asarray(Rp[i], float)
            cr_x = np.cross(cs, cr)
            sin, cos = np.linalg.norm(cr_x), float(cs @ cr)
            phi = math.atan2(sin, cos)
            P[j, i], dP[j, i] = perm(phi)
            E[j, i] = cr_x / sin if sin > 1e-12 else np.zeros(3)
    V = sum(P[k] * U[k[0]] for k in P) / sum(P.values())
    T = np.zeros(3)
    for (j, i), d in dP.items():
        T += 0.5 * (U[j] - V) ** 2 * d * E[j, i]
    return T


# --------------------------------------------------------------------------- layouts


@pytest.mark.parametrize(
    "name, count, neighbour_deg",
    [
        ("tetrahedron", 4, 109.4712),
        ("octahedron", 6, 90.0),
        ("cube", 8, 70.5288),
        ("icosahedron", 12, 63.4349),
        ("dodecahedron", 20, 41.8103),
    ],
)
def test_polyhedra_are_regular(name, count, neighbour_deg):
    v = gm.polyhedron_vertices(name)
    assert v.shape == (count, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    c = v @ v.T
    np.fill_diagonal(c, -2)
    nearest = np.degrees(np.arccos(c.max(axis=1)))
    np.testing.assert_allclose(nearest, neighbour_deg, atol=1e-3)  # every vertex alike


def test_presets_follow_the_patents_advice(motors):
    m = motors["dodeca-cube"]
    assert (m.n_stator, m.n_rotor) == (15, 8)  # 20 - the 5 around the opening; the cube
    assert (motors["dodeca-octa"].n_stator, motors["dodeca-octa"].n_rotor) == (16, 6)
    for m in motors.values():
        assert m.n_rotor < m.n_stator  # "less poles than the stator"
        ang = np.arccos(np.clip(m.stator_poles[:, 0], -1, 1))
        assert ang.min() - m.stator_pole_half_angle_rad >= m.opening_half_angle_rad - 1e-9
        assert (
            np.arccos(np.clip(m.rotor_poles[:, 0], -1, 1)).min() - m.rotor_pole_half_angle_rad
            >= m.shaft_half_angle_rad - 1e-9
        )
        for poles, rho in (
            (m.stator_poles, m.stator_pole_half_angle_rad),
            (m.rotor_poles, m.rotor_pole_half_angle_rad),
        ):
            c = poles @ poles.T
            np.fill_diagonal(c, -1)
            assert np.arccos(c.max()) >= 2 * rho - 1e-9  # faces do not overlap


def test_cone_is_the_shaft_inclination_from_x(motors):
    m = motors["dodeca-cube"]
    for deg in (0.0, 29.9, 30.1, 80.0):
        R = cv.matrix_from_rotvec(np.array([0.0, 0.0, math.radians(deg)]))  # tilt about Z
        assert math.degrees(float(gm.shaft_inclination_rad(R))) == pytest.approx(deg, abs=1e-9)
        assert bool(gm.in_cone(m, R)) == (deg <= 30.0)
    spin = cv.matrix_from_rotvec(np.array([2.0, 0.0, 0.0]))  # spin about the shaft
    assert float(gm.shaft_inclination_rad(spin)) == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- permeance


def test_overlap_permeance_against_a_pixel_count(motors):
    # the lens area of the two pole faces counted on a 2400 x 2400 grid (independent of the
    # closed form), times mu0 / g; the slope against a central difference of P
    m = motors["dodeca-cube"]
    R, g = m.radius_m, m.permeance.air_gap_mm * 1e-3
    r1, r2 = R * m.stator_pole_half_angle_rad, R * m.rotor_pole_half_angle_rad
    x = np.linspace(-r1, r1, 2400)
    X, Y = np.meshgrid(x, x)
    cell = (x[1] - x[0]) ** 2
    for phi in (0.0, 0.05, 0.2, 0.4, 0.6, 0.74, 0.76):
        d = R * phi
        count = np.count_nonzero((X**2 + Y**2 <= r1**2) & ((X - d) ** 2 + Y**2 <= r2**2)) * cell
        P, dP = gm.permeance_H(m, phi)
        assert float(P) == pytest.approx(gm.MU0_H_PER_M * count / g, rel=3e-3, abs=1e-12)
        h = 1e-7
        fd = (gm.permeance_H(m, phi + h)[0] - gm.permeance_H(m, max(phi - h, 0.0))[0]) / (phi + h - max(phi - h, 0.0))
        assert float(dP) == pytest.approx(float(fd), rel=1e-5, abs=1e-14)
    assert float(gm.permeance_H(m, 0.8)[0]) == 0.0  # beyond rho_s + rho_r = 43 deg
    # a rotor face (25 deg) wholly covers a stator face (18 deg) within 7 deg: no torque there
    assert float(gm.permeance_H(m, math.radians(6.9))[1]) == 0.0
    assert float(gm.permeance_H(m, math.radians(7.1))[1]) < 0.0


def _table_motor(**over):
    doc = {
        "motor": {
            "name": "t",
            "permeance": {
                "model": "table",
                "phi_deg": [0.0, 10.0, 20.0, 30.0, 40.0],
                "P_uH": [2.0, 1.8, 1.0, 0.3, 0.1],
            },
        }
    }
    doc["motor"]["permeance"].update(over)
    return gm.motor_from_mapping(doc, "test")


def test_table_permeance_passes_knots_and_is_flat_at_both_ends():
    m = _table_motor()
    phi = np.deg2rad([0.0, 10.0, 20.0, 30.0, 40.0])
    P, dP = gm.permeance_H(m, phi)
    np.testing.assert_allclose(P, np.array([2.0, 1.8, 1.0, 0.3, 0.1]) * 1e-6, rtol=1e-12)
    assert dP[0] == 0.0 and dP[-1] == 0.0  # even in phi at 0; constant beyond
    P_far, dP_far = gm.permeance_H(m, np.deg2rad([50.0, 170.0]))
    np.testing.assert_allclose(P_far, 0.1e-6)
    np.testing.assert_array_equal(dP_far, 0.0)
    x = np.linspace(0.01, 0.69, 300)
    h = 1e-7
    fd = (gm.permeance_H(m, x + h)[0] - gm.permeance_H(m, x - h)[0]) / (2 * h)
    np.testing.assert_allclose(gm.permeance_H(m, x)[1], fd, rtol=1e-5, atol=1e-12)
    assert np.all(np.diff(gm.permeance_H(m, x)[0]) <= 1e-18)  # monotone data, monotone curve


# --------------------------------------------------------------------------- torque model


@pytest.mark.parametrize("name", gm.MOTOR_PRESETS)
def test_quadratic_form_against_finite_difference_of_the_coenergy(motors, name):
    # T = +dW/dtheta at constant currents, theta a small rotation of the rotor about a stator
    # axis (R -> exp([theta]x) R); W computed pole by pole here (own flux balance), never A_I
    m = motors[name]
    rng = np.random.default_rng(11)
    h = 1e-6
    for R in _random_rotations(rng, 6):
        U = rng.normal(size=m.n_stator) * 800
        fd = np.array(
            [
                (_coenergy_loop(m, cv.exp_so3(h * e) @ R, U) - _coenergy_loop(m, cv.exp_so3(-h * e) @ R, U)) / (2 * h)
                for e in np.eye(3)
            ]
        )
        A = gm.torque_matrices(m, R)
        T_quad = 0.5 * np.einsum("a,Iab,b->I", U, A, U)
        scale = np.linalg.norm(fd)
        assert scale > 1e-3  # a pose with real torque
        np.testing.assert_allclose(T_quad, fd, atol=FD_TORQUE_REL * scale)
        np.testing.assert_allclose(A, np.swapaxes(A, -1, -2), atol=1e-18)


def test_the_sign_is_attraction(motors):
    # one rotor pole a little past a stator pole: the torque turns it back towards the pole
    m = motors["dodeca-cube"]
    j = 0
    axis = np.cross(m.stator_poles[j], [0.0, 0.0, 1.0])
    axis /= np.linalg.norm(axis)
    c0 = m.rotor_poles[0]
    R_align = cv.matrix_from_rotvec(_rotvec_between(c0, m.stator_poles[j]))
    R = cv.exp_so3(0.15 * axis) @ R_align  # the rotor pole 0.15 rad past stator pole j
    U = np.zeros(m.n_stator)
    U[j] = 1000.0
    T = gm.torque_Nm(m, R, U)
    assert float(T @ axis) < 0  # pulled back


def _rotvec_between(a, b):
    k = np.cross(a, b)
    s = np.linalg.norm(k)
    return k / s * math.atan2(s, float(a @ b))


def test_direct_sum_equals_quadratic_form_and_an_independent_loop(motors):
    rng = np.random.default_rng(12)
    for m in motors.values():
        R = _random_rotations(rng, 20)
        U = rng.normal(size=(20, m.n_stator)) * 600
        T = gm.torque_Nm(m, R, U)
        A = gm.torque_matrices(m, R)
        np.testing.assert_allclose(T, 0.5 * np.einsum("na,nIab,nb->nI", U, A, U), atol=SUM_REL * np.abs(T).max())
        for k in range(3):
            loop = _torque_loop(
                m.stator_poles,
                m.rotor_poles,
                R[k],
                U[k],
                lambda phi, m=m: tuple(float(x) for x in gm.permeance_H(m, phi)),
            )
            np.testing.assert_allclose(T[k], loop, atol=SUM_REL * np.abs(T).max())
        # the compiled kernel (the allocator's) agrees with the numpy reference
        out = np.zeros((20, 3))
        mk.torque_batch(*m._kernel_args[:2], np.ascontiguousarray(R), np.ascontiguousarray(U), *m._kernel_args[2:], out)
        np.testing.assert_allclose(out, T, atol=SUM_REL * np.abs(T).max())


def test_flux_balance_and_common_mode(motors):
    m = motors["dodeca-octa"]
    rng = np.random.default_rng(13)
    R = _random_rotations(rng, 5)
    U = rng.normal(size=(5, m.n_stator)) * 500
    a = gm.flux_balance_weights(m, R)
    np.testing.assert_allclose(a.sum(axis=-1), 1.0)
    P = gm.permeance_H(m, gm.pole_angles_rad(m, R))[0]
    V = np.einsum("ns,ns->n", a, U)
    flux = np.einsum("nsr,ns->n", P, U - V[:, None])  # sum_ij P_ij (U_j - V) = 0
    assert np.abs(flux).max() <= 1e-12 * np.abs(np.einsum("nsr,ns->n", P, np.abs(U))).max()
    # the same mmf added to every coil moves V with it: no torque changes (A_I 1 = 0)
    np.testing.assert_allclose(gm.torque_Nm(m, R, U + 321.0), gm.torque_Nm(m, R, U), atol=1e-12)
    np.testing.assert_allclose(gm.torque_matrices(m, R) @ np.ones(m.n_stator), 0.0, atol=1e-18)


# --------------------------------------------------------------------------- the Appendix


def test_appendix_theorem_single_constraint():
    rng = np.random.default_rng(14)
    for _ in range(20):
        X = rng.normal(size=(7, 7))
        A = X + X.T
        for T in (0.7, -0.4):
            u_hat, lam, u = gm.principal_control_vector(A, T)
            assert 0.5 * u @ A @ u == pytest.approx(T, rel=1e-12)
            assert 0.5 * u @ u == pytest.approx(T / lam, rel=1e-12)  # J* = T / lambda*
            # any other current that meets the constraint spends at least as much
            for _ in range(50):
                v = rng.normal(size=7)
                q = 0.5 * v @ A @ v
                if q * T > 0:
                    v *= math.sqrt(T / q)
                    assert 0.5 * v @ v >= 0.5 * u @ u * (1 - 1e-12)
    # a definite matrix cannot give the other sign: no solution (NaN), not a wrong one
    assert np.isnan(gm.principal_control_vector(np.eye(3), -1.0)[2]).all()
    assert not gm.principal_control_vector(np.eye(3), 0.0)[2].any()


def test_compiled_extreme_eigenpairs_match_lapack(motors):
    rng = np.random.default_rng(15)
    m = motors["dodeca-cube"]
    mats = list(gm.torque_matrices(m, _random_rotations(rng, 10)).reshape(-1, m.n_stator, m.n_stator))
    mats += [(lambda X: X + X.T)(rng.normal(size=(9, 9))) for _ in range(10)]
    for M in mats:
        M = M / np.abs(M).max()
        lam, vec = np.linalg.eigh(M)
        for want_max in (True, False):
            u = np.empty(len(M))
            got = mk.extreme_eigenpair(M.copy(), want_max, u, np.empty((len(M) + 9, len(M))))
            ref, v = (lam[-1], vec[:, -1]) if want_max else (lam[0], vec[:, 0])
            assert got == pytest.approx(ref, abs=1e-12)
            assert np.linalg.norm(M @ u - got * u) <= 1e-12
            if abs(lam[-1 if want_max else 0] - lam[-2 if want_max else 1]) > 1e-6:
                assert abs(abs(u @ v) - 1) <= 1e-10


# --------------------------------------------------------------------------- allocation


@pytest.mark.parametrize("name", gm.MOTOR_PRESETS)
def test_patent_allocation_makes_the_torque_when_it_finds_currents(motors, name):
    m = motors[name]
    rng = np.random.default_rng(16)
    R, T = _requests(rng, m, 400, 1.0)
    b = gm.allocate_many(m, R, T, method="patent")
    ok = b.ok & ~b.clamped
    # the printed method often finds no solution in the span of u1, u2, u3 (measured 52-60 % ok
    # on these requests, docs/motor.md); pinned so that a regression in the steps shows
    assert 0.45 <= b.ok.mean() <= 0.7
    err = np.linalg.norm(b.torque_Nm - T, axis=1) / np.linalg.norm(T, axis=1)
    assert err[ok].max() <= PATENT_TORQUE_REL
    assert not b.currents[~b.ok].any()  # a failure makes zero currents
    assert set(np.unique(b.code[~b.ok])) <= {1, 2, 3, 4, 5}
    a = b.item(int(np.flatnonzero(~b.ok)[0]))
    assert not a.ok and a.reason == gm.PATENT_REASONS[b.code[~b.ok][0]]
    # the compiled steps and the numpy transcription of them find the same least energy
    An, t, sc = gm._normalise(gm.torque_matrices(m, R), T)
    Un, code = gm._patent_unit(An, t)
    assert (code == b.code).mean() >= 0.99
    both = (code == 0) & (b.code == 0)
    e_np = 0.5 * ((Un * sc[:, None]) ** 2).sum(axis=1)
    np.testing.assert_allclose(b.energy[both & ~b.clamped], e_np[both & ~b.clamped], rtol=1e-8)


def test_patent_energy_against_reference_and_the_dual_bound(motors):
    # patent >= reference >= dual bound; the reference reaches the bound on most requests
    # (a certificate that it is the global minimum); the patent's excess is bounded by the
    # factor measured in benchmarks/motor_allocation.py (largest 6.1 over 300 requests)
    m = motors["dodeca-cube"]
    rng = np.random.default_rng(17)
    R, T = _requests(rng, m, 30, 0.8)
    p = gm.allocate_many(m, R, T, method="patent")
    r = gm.allocate_many(m, R, T, method="reference")
    A = gm.torque_matrices(m, R)
    assert r.ok.mean() >= 0.9
    certified = 0
    for k in np.flatnonzero(r.ok):
        lb = gm.energy_lower_bound(A[k], T[k])
        assert r.energy[k] >= lb * (1 - ENERGY_REL)
        certified += r.energy[k] <= lb * (1 + ENERGY_REL)
        assert np.linalg.norm(r.torque_Nm[k] - T[k]) <= REFERENCE_TORQUE_REL * np.linalg.norm(T[k])
        assert np.abs(r.currents[k]).max() <= m.current_limit_At * (1 + 1e-12)
        if p.ok[k] and not p.clamped[k]:
            assert p.energy[k] >= r.energy[k] * (1 - ENERGY_REL)
            assert p.energy[k] <= 8.0 * r.energy[k]
    assert certified >= 0.8 * r.ok.sum()


def test_clamp_clip_and_scale(motors):
    m = motors["dodeca-cube"]
    rng = np.random.default_rng(18)
    R, T = _requests(rng, m, 200, 4.0)  # large torques: many need > U_max
    clip = gm.allocate_many(m, R, T, method="patent", clamp="clip")
    scale = gm.allocate_many(m, R, T, method="patent", clamp="scale")
    U_max = m.current_limit_At
    over = clip.ok & (np.abs(clip.unclamped).max(axis=1) > U_max)
    assert over.sum() >= 10
    np.testing.assert_array_equal(clip.clamped, over)
    assert np.abs(clip.currents).max() <= U_max and np.abs(scale.currents).max() <= U_max * (1 + 1e-12)
    # clip: the currents within the limit are untouched, the others sit at +-U_max with their sign
    inside = np.abs(clip.unclamped) <= U_max
    np.testing.assert_array_equal(clip.currents[inside], clip.unclamped[inside])
    np.testing.assert_array_equal(clip.currents[~inside], np.sign(clip.unclamped[~inside]) * U_max)
    err = np.linalg.norm(clip.torque_Nm - T, axis=1) / np.linalg.norm(T, axis=1)
    assert err[over].min() > 1e-6  # the torque changed
    # scale: direction kept, magnitude times s^2, s = U_max / max|U|
    s = U_max / np.abs(scale.unclamped[over]).max(axis=1)
    np.testing.assert_allclose(scale.torque_Nm[over], T[over] * s[:, None] ** 2, rtol=1e-8, atol=1e-12)
    k = int(np.flatnonzero(over)[0])
    a = clip.item(k)
    assert a.clamped and a.ok and a.reason.startswith("clamped: |U_j| > U_max for poles ")
    # the reference respects the box by construction and never clamps
    r = gm.allocate(m, R[k], T[k], method="reference")
    assert not r.clamped and np.abs(r.currents).max() <= U_max * (1 + 1e-12)


def test_symmetric_poses_and_axis_torques_do_not_break_the_steps(motors):
    # the rest pose and quarter turns are symmetric (repeated eigenvalues, singular 3 x 3
    # systems, exact zeros): every request must come back as currents or a failure code, and
    # currents must make the torque
    for m in motors.values():
        Rs, Ts = [], []
        for rv in ([0, 0, 0], [math.pi / 2, 0, 0], [math.pi, 0, 0], [0, 0, 0.3], [0, 0.3, 0], [0.3, 0.2, 0.1]):
            for T in np.vstack([np.eye(3), -np.eye(3), [[1, 1, 0], [0, 1, -1], [1, 1, 1]]]):
                Rs.append(cv.matrix_from_rotvec(np.array(rv, float)))
                Ts.append(0.5 * T)
        b = gm.allocate_many(m, np.array(Rs), np.array(Ts))
        good = b.ok & ~b.clamped
        assert good.any()
        err = np.linalg.norm(b.torque_Nm - np.array(Ts), axis=1) / np.linalg.norm(Ts, axis=1)
        assert err[good].max() <= PATENT_TORQUE_REL
        assert np.all(np.isfinite(b.currents))


def test_zero_torque_and_single_allocate(motors):
    m = motors["dodeca-octa"]
    a = gm.allocate(m, np.eye(3), np.zeros(3))
    assert a.ok and not a.currents.any() and a.energy == 0.0
    R = cv.matrix_from_rotvec(np.array([0.1, 0.2, -0.05]))
    a = gm.allocate(m, R, [0.2, -0.1, 0.05], method="reference")
    assert a.ok and a.torque_error_Nm <= 1e-9 and a.method == "reference"
    with pytest.raises(ValueError, match="unknown method"):
        gm.allocate(m, R, [0.1, 0, 0], method="magic")
    with pytest.raises(ValueError, match="unknown clamp"):
        gm.allocate(m, R, [0.1, 0, 0], clamp="chop")


# --------------------------------------------------------------------------- TOML


def test_toml_round_trip(motors, tmp_path):
    explicit = gm.motor_from_mapping(
        {
            "motor": {
                "name": "explicit",
                "inertia_kg_m2": [4e-3, 1e-5, 0.0, 1e-5, 5e-3, 0.0, 0.0, 0.0, 5e-3],
                "stator": {
                    "polyhedron": "explicit",
                    "pole_half_angle_deg": 15.0,
                    "poles": [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]],
                },
                "rotor": {"polyhedron": "tetrahedron", "axis_on": "face", "spin_deg": 10.0},
            }
        },
        "test",
    )
    for m in [*motors.values(), explicit, _table_motor()]:
        p = tmp_path / f"{m.name}.toml"
        p.write_text(gm.motor_to_toml(m))
        back = gm.load_motor(p)
        assert back == m
        np.testing.assert_array_equal(back.stator_poles, m.stator_poles)
    assert explicit.inertia_rotor_kg_m2[0, 1] == 1e-5


@pytest.mark.parametrize(
    "doc, key, what",
    [
        ({"motor": {"stator": {"pole_count": 3}}}, "motor.stator", "unknown key 'pole_count'"),
        ({"motor": {"rotor": {"polyhedron": "sphere"}}}, "motor.rotor.polyhedron", "is not one of"),
        ({"motor": {"radius_mm": -5.0}}, "motor.radius_mm", "out of range"),
        ({"motor": {"current_limit_At": "lots"}}, "motor.current_limit_At", "expected a number"),
        ({"motor": {"inertia_kg_m2": [1e-3, 2e-3]}}, "inertia_kg_m2", "3 principal values or 9"),
        ({"motor": {"inertia_kg_m2": [1e-3, 1e-3, 5e-3]}}, "inertia_kg_m2", "triangle inequality"),
        (
            {"motor": {"stator": {"polyhedron": "explicit", "poles": [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0]]}}},
            "stator.poles[0]",
            "inside the stator opening",
        ),
        (
            {"motor": {"stator": {"polyhedron": "explicit", "poles": [[0.0, 1.0, 0.0], [0.0, 1.0, 0.1]]}}},
            "stator",
            "overlap",
        ),
        ({"motor": {"stator": {"poles": [[0.0, 1.0, 0.0]]}}}, "stator.poles", 'needs polyhedron = "explicit"'),
        ({"motor": {"stator": {"pole_half_angle_deg": 25.0}}}, "stator", "overlap"),
        (
            {"motor": {"permeance": {"model": "table", "phi_deg": [0.0, 20.0, 10.0], "P_uH": [1.0, 0.5, 0.2]}}},
            "permeance.phi_deg[2]",
            "must increase",
        ),
        (
            {"motor": {"permeance": {"model": "table", "phi_deg": [1.0, 20.0, 30.0], "P_uH": [1.0, 0.5, 0.2]}}},
            "permeance.phi_deg[0]",
            "starts at 0",
        ),
        (
            {"motor": {"permeance": {"model": "table", "phi_deg": [0.0, 20.0, 30.0], "P_uH": [1.0, -0.5, 0.2]}}},
            "permeance.P_uH[1]",
            "negative",
        ),
        ({"motor": {"permeance": {"phi_deg": [0.0, 20.0, 30.0]}}}, "permeance.phi_deg", "only with model"),
        ({"motor": {}, "stator": {}}, "[stator]", "unknown table"),
        ({"rig": {}}, "[rig]", "unknown table"),
        ({}, "no [motor] table", ""),
    ],
)
def test_bad_motor_input_names_the_key(doc, key, what):
    with pytest.raises(ConfigError) as e:
        gm.motor_from_mapping(doc, "m.toml")
    msg = str(e.value)
    assert msg.startswith("m.toml") and key in msg and what in msg


def test_unknown_preset_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="unknown motor preset 'nope'"):
        gm.motor_preset("nope")
    with pytest.raises(ConfigError, match="not found"):
        gm.load_motor(tmp_path / "absent.toml")


# --------------------------------------------------------------------------- CLI and its JSON


def _perm_from_table(model):
    phi, dP = np.asarray(model["permeance"]["phi_rad"]), np.asarray(model["permeance"]["dP_dphi_H_per_rad"])
    P = np.asarray(model["permeance"]["P_H"])
    return lambda x: (float(np.interp(x, phi, P)), float(np.interp(x, phi, dP)))


def _quat_matrix(w, x, y, z):
    """R from a unit quaternion (w, x, y, z), written out (Hamilton convention)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.mark.parametrize("name", gm.MOTOR_PRESETS)
def test_cli_export_and_allocate_recomputed_from_the_json(tmp_path, capsys, name):
    out = tmp_path / "m.json"
    assert main(["motor", "export", "--motor", name, "--out", str(out)]) == 0
    model = json.loads(out.read_text())
    assert model["format"] == "gridvision-motor/1" and model["name"] == name
    S, Rp = model["stator_poles_stator_frame"], model["rotor_poles_rotor_frame"]
    capsys.readouterr()
    rng = np.random.default_rng(19)
    checked = 0
    for q in [(1.0, 0.0, 0.0, 0.0)] + [tuple(v) for v in rng.normal(size=(6, 4)) * [4, 1, 1, 1]]:
        q = np.asarray(q) / np.linalg.norm(q)
        for method in ("patent", "reference"):
            T = rng.normal(size=3) * 0.3
            rc = main(
                [
                    "motor",
                    "allocate",
                    "--motor",
                    name,
                    "--orientation=" + ",".join(f"{v:.12f}" for v in q),
                    f"--torque={T[0]:.6f},{T[1]:.6f},{T[2]:.6f}",
                    "--method",
                    method,
                ]
            )
            res = json.loads(capsys.readouterr().out)
            assert rc == (0 if res["ok"] else 3)
            if not res["ok"]:
                continue
            R = _quat_matrix(*q)
            U = np.asarray(res["currents_At"])
            mine = _torque_loop(S, Rp, R, U, _perm_from_table(model))
            scale = np.linalg.norm(res["torque_Nm"])
            np.testing.assert_allclose(mine, res["torque_Nm"], atol=JSON_TABLE_REL * scale)
            assert res["energy_At2"] == pytest.approx(0.5 * U @ U, rel=1e-12)
            if not res["clamped"]:
                np.testing.assert_allclose(res["torque_Nm"], res["requested_torque_Nm"], atol=1e-8 * scale)
            checked += 1
    assert checked >= 8


def test_cli_refusals(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["motor", "export", "--out", str(out)]) == 0
    before = out.read_text()
    assert main(["motor", "export", "--motor", "dodeca-octa", "--out", str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err and out.read_text() == before
    assert main(["motor", "export", "--motor", "dodeca-octa", "--out", str(out), "--force"]) == 0
    assert json.loads(out.read_text())["name"] == "dodeca-octa"
    for args, msg in (
        (["--torque", "1,2"], "expected 3 finite numbers"),
        (["--torque", "1,2,nan"], "expected 3 finite numbers"),
        (["--torque", "1,0,0", "--orientation", "2,0,0,0"], "has norm 2"),
        (["--torque", "1,0,0", "--orientation", "1,0,0"], "expected 4 finite numbers"),
        (["--torque", "1,0,0", "--motor", "nope"], "nope"),
    ):
        assert main(["motor", "allocate", *args]) == 2
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err
    bad = tmp_path / "bad.toml"
    bad.write_text("[motor]\nradius_mm = 0.5\n")
    assert main(["motor", "allocate", "--motor", str(bad), "--torque", "1,0,0"]) == 2
    assert "motor.radius_mm" in capsys.readouterr().err


def test_clamp_scale_leaves_requests_within_the_limit_alone(motors):
    """issue 21: ``clamp="scale"`` scales only the requests beyond U_max, and each by its own
    factor U_max / max|U| (so the largest current sits exactly at U_max)."""
    m = motors["dodeca-cube"]
    rng = np.random.default_rng(18)
    R, T = _requests(rng, m, 200, 4.0)
    scale = gm.allocate_many(m, R, T, method="patent", clamp="scale")
    U_max = m.current_limit_At
    peak = np.abs(scale.unclamped).max(axis=1)
    over = scale.ok & (peak > U_max)
    within = scale.ok & (peak <= U_max)
    assert over.sum() >= 10 and within.sum() >= 10
    np.testing.assert_array_equal(scale.clamped, over)
    np.testing.assert_array_equal(scale.currents[within], scale.unclamped[within])
    np.testing.assert_allclose(scale.torque_Nm[within], T[within], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.abs(scale.currents[over]).max(axis=1), U_max, rtol=1e-12)
    np.testing.assert_allclose(scale.currents[over], scale.unclamped[over] * (U_max / peak[over])[:, None], rtol=1e-12)
    k = int(np.flatnonzero(within)[0])
    assert not scale.item(k).clamped and scale.item(k).reason == ""
