"""Solvers against forward models: Wahba, the line-point fit, the patent's closed forms."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.core import conventions as cv
from gridvision.encoder import solvers
from gridvision.motion.trajectory import random_cone
from gridvision.rig.spec import GridSpec

from tolerances import FIT_STD_DEG


def test_wahba_recovers_rotation():
    rng = np.random.default_rng(0)
    R = Rotation.random(random_state=1).as_matrix()
    pr = rng.normal(size=(20, 3))
    ps = pr @ R.T + rng.normal(scale=1e-6, size=(20, 3))
    assert cv.angle_between_rotations(solvers.wahba(ps, pr), R) < 1e-5


def synthetic_lines(R, grid, n=200, rng=None):
    """Directions on grid lines near the equator (no images): the fit's forward model."""
    rng = rng or np.random.default_rng(2)
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    fam = rng.integers(0, 2, n)
    k = rng.integers(14, 22, n)
    j = rng.integers(0, 72, n)
    a = np.where(fam == 0, k * da, rng.uniform(14, 22, n) * da)
    b = np.where(fam == 1, j * db, rng.uniform(0, 72, n) * db)
    idx = np.where(fam == 0, k, j)
    d_rotor = cv.direction_from_rotor_alpha_beta(a, b)
    return solvers.LineObservations(d_rotor @ R.T, fam, idx, np.full(n, 0.1), np.zeros(n, int))


def test_fit_rotation_converges_from_a_perturbed_start():
    g = GridSpec()
    for R in random_cone(5, 45, seed=3).R_stator_from_rotor:
        obs = synthetic_lines(R, g)
        R0 = cv.matrix_from_rotvec(np.deg2rad([0.8, -0.5, 0.6])) @ R
        fit = solvers.fit_rotation(R0, obs, g, 50.0)
        assert fit.converged and cv.angle_between_rotations(fit.R_stator_from_rotor, R) < 1e-8
        assert fit.residual_px < 1e-5


def test_fit_rotation_rejects_outliers_and_reports_covariance():
    g = GridSpec()
    R = random_cone(1, 30, seed=4).R_stator_from_rotor[0]
    rng = np.random.default_rng(5)
    obs = synthetic_lines(R, g, 300, rng)
    # noise of 0.05 px (0.005 mm at 0.1 mm/px) on the directions, and 10 gross outliers
    d = obs.d_stator + rng.normal(scale=0.005 / 50 / np.sqrt(2), size=obs.d_stator.shape)
    d[:10] = cv.direction_from_rotor_alpha_beta(np.full(10, 1.6), np.full(10, 0.01)) @ R.T
    obs = solvers.LineObservations(
        d / np.linalg.norm(d, axis=1, keepdims=True), obs.family, obs.index, obs.mm_per_px, obs.sensor
    )
    fit = solvers.fit_rotation(R, obs, g, 50.0)
    assert fit.inlier[:10].sum() <= 2 and fit.inlier[10:].mean() > 0.98
    err = cv.angle_between_rotations(fit.R_stator_from_rotor, R)
    std = np.sqrt(np.trace(fit.cov_stator_rad2))
    assert err < 5 * std and std < np.deg2rad(FIT_STD_DEG)


@pytest.mark.parametrize("A_Q_deg", [(90.0, 90.0), (70.0, 70.0), (80.0, 100.0)])
def test_patent_shaft_dual_forward_inverse(A_Q_deg):
    A1, A2 = np.deg2rad(A_Q_deg)
    q1 = np.array([np.cos(A1), np.sin(A1), 0.0])
    q2 = np.array([np.cos(A2), 0.0, np.sin(A2)])
    for R in random_cone(50, 40, seed=6).R_stator_from_rotor:
        u = R[:, 0]
        a1, a2 = np.arccos(q1 @ u), np.arccos(q2 @ u)  # eq. 20-21 forward
        got, n_feas = solvers.patent_shaft_dual(a1, a2, A1, A2, np.deg2rad(45))
        assert n_feas >= 1 and np.allclose(got, u, atol=1e-9)


def test_patent_eq24_as_printed_for_equal_angles():
    # eq. 24 with A_Q1 = A_Q2 (erratum: eq. 24c's "cos^2 Q1" is cos^2 A_Q1), written here as
    # printed, gives the roots of the solver's quadratic: the solver's cos A is the feasible
    # printed root, and it counts the feasible printed roots
    A, max_incl = np.deg2rad(70.0), np.deg2rad(45.0)
    for R in random_cone(20, 40, seed=7).R_stator_from_rotor:
        u = R[:, 0]
        ca1 = np.array([np.cos(A), np.sin(A), 0]) @ u
        ca2 = np.array([np.cos(A), 0, np.sin(A)]) @ u
        M = np.cos(A) * (ca1 + ca2)
        N = (1 + np.cos(A) ** 2) * (ca1**2 + ca2**2 - np.sin(A) ** 2)
        roots = (M + np.array([1, -1]) * np.sqrt(M * M - N)) / (1 + np.cos(A) ** 2)
        assert np.min(np.abs(roots - u[0])) < 1e-9
        got, n_feas = solvers.patent_shaft_dual(np.arccos(ca1), np.arccos(ca2), A, A, max_incl)
        feasible = roots[roots >= np.cos(max_incl) - 1e-9]
        assert n_feas == len(feasible) >= 1
        assert np.isclose(got[0], feasible.max(), atol=1e-9)
        # cos Phi, cos Theta from eq. 22-23 with that root
        assert np.allclose(got[1:], (np.array([ca1, ca2]) - np.cos(A) * got[0]) / np.sin(A), atol=1e-9)


def test_patent_centre_angles_and_spin_forward_inverse():
    g = GridSpec()
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    q = np.array([0.0, 1.0, 0.0])
    for R in random_cone(40, 40, seed=8).R_stator_from_rotor:
        aQ, bQ = cv.rotor_alpha_beta_from_direction(q @ R)
        k, j = int(aQ // da), int(bQ // db)
        b1 = cv.direction_from_rotor_alpha_beta(k * da, j * db) @ R.T
        b3 = cv.direction_from_rotor_alpha_beta((k + 1) * da, j * db) @ R.T
        xi1, xi3 = np.arccos(b1 @ q), np.arccos(b3 @ q)
        a_got, b_got = solvers.patent_alpha_beta_of_centre(k * da, (k + 1) * da, xi1, xi3, j * db, side=-1.0)
        assert np.isclose(a_got, aQ, atol=1e-7) and np.isclose(np.angle(np.exp(1j * (b_got - bQ))), 0, atol=1e-6)
        spin = solvers.patent_spin(R[:, 0], q, bQ)
        assert np.isclose(np.angle(np.exp(1j * (spin - cv.patent_angles_from_matrix(R)[3]))), 0, atol=1e-9)
        assert cv.angle_between_rotations(solvers.patent_rotation(R[:, 0], spin), R) < 1e-8
        # the chain as the patent runs it: the shaft from the two centres' alphas (eq. 20-24),
        # beta_Q from the node angles (eq. 14-19), the spin from that beta_Q (eq. 8): no truth
        # but the measured angles goes in
        q2 = np.array([0.0, 0.0, 1.0])
        u_got, _ = solvers.patent_shaft_dual(
            np.arccos(q @ R[:, 0]), np.arccos(q2 @ R[:, 0]), np.pi / 2, np.pi / 2, np.deg2rad(45)
        )
        spin_got = solvers.patent_spin(u_got, q, b_got)
        assert cv.angle_between_rotations(solvers.patent_rotation(u_got, spin_got), R) < 1e-9
    assert g.n_beta_lines == 72


def test_patent_shaft_single_forward_inverse():
    for R in random_cone(30, 40, seed=9).R_stator_from_rotor:
        u = R[:, 0]
        A_e = np.deg2rad([80.0, 97.0])  # two points on the XY-plane
        e = np.stack([np.cos(A_e), np.sin(A_e), np.zeros(2)], 1)
        alpha_e = np.arccos(e @ u)  # eq. 3a forward
        got = solvers.patent_shaft_single(A_e[0], A_e[1], alpha_e[0], alpha_e[1], np.sign(u[2]) or 1.0)
        assert np.allclose(got, u, atol=1e-9)


def test_shaft_roots_forward_inverse_any_placement_and_the_patent_forms():
    # random shafts and random (mis-mounted) optical centres: the true shaft is one of the two roots
    rng = np.random.default_rng(31)
    for _ in range(200):
        u = Rotation.random(random_state=rng).apply([1.0, 0.0, 0.0])
        e1, e2 = Rotation.random(2, random_state=rng).apply([1.0, 0.0, 0.0])
        roots = solvers.shaft_roots(e1, e2, np.arccos(u @ e1), np.arccos(u @ e2))
        assert min(np.linalg.norm(roots - u, axis=1)) < 1e-7
        for r in roots:
            assert np.isclose(r @ e1, u @ e1, atol=1e-9) and np.isclose(r @ e2, u @ e2, atol=1e-9)
    # the patent's placement: the printed eq. 20-24 pick one of the same roots
    for R in random_cone(30, 45.0, seed=32).R_stator_from_rotor:
        u = R[:, 0]
        q1, q2 = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
        a1, a2 = np.arccos(u @ q1), np.arccos(u @ q2)
        dual, _ = solvers.patent_shaft_dual(a1, a2, np.pi / 2, np.pi / 2, np.deg2rad(45))
        assert min(np.linalg.norm(solvers.shaft_roots(q1, q2, a1, a2) - dual, axis=1)) < 1e-9


# --------------------------------------------------------------------------- survivors of ./run mutate solvers


def _off_line(R, grid, rng, n=120, radius=50.0, e_mm=0.3):
    """Points displaced off their lines by known surface distances: alpha-line points at
    alpha = k d_alpha + e / R1, beta-line points at beta = j d_beta + e / (R1 sin alpha)
    (e mm, signed), mm per px varying; the residual of each is e / mm_per_px, by construction."""
    da, db = np.deg2rad(grid.d_alpha_deg), np.deg2rad(grid.d_beta_deg)
    fam = rng.integers(0, 2, n)
    k = rng.integers(12, 20, n)
    j = rng.integers(0, int(round(360 / grid.d_beta_deg)), n)
    e = rng.uniform(-e_mm, e_mm, n)  # mm along the surface
    mmpp = rng.uniform(0.05, 0.2, n)
    a_free = rng.uniform(12, 20, n) * da
    a = np.where(fam == 0, k * da + e / radius, a_free)
    b = np.where(fam == 1, j * db + e / (radius * np.sin(a_free)), rng.uniform(0, 2 * np.pi, n))
    d = cv.direction_from_rotor_alpha_beta(a, b) @ R.T
    obs = solvers.LineObservations(d, fam, np.where(fam == 0, k, j), mmpp, np.zeros(n, int))
    return obs, e / mmpp


def test_residuals_are_the_surface_distance_off_the_line_in_pixels():
    rng = np.random.default_rng(21)
    g = GridSpec(d_alpha_deg=4.0, d_beta_deg=6.0)  # unequal: alpha and beta cannot swap
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    for radius in (50.0, 30.0):
        obs, want = _off_line(R, g, rng, radius=radius)
        np.testing.assert_allclose(solvers.residuals_px(R, obs, g, radius), want, atol=1e-9)
    # under another rotation the same points are off by much more
    assert (
        np.abs(solvers.residuals_px(Rotation.from_rotvec([0.3, -0.2, 0.51]).as_matrix(), obs, g, radius) - want).max()
        > 0.1
    )


def test_normal_equations_are_the_weighted_gauss_newton_sums():
    """r as residuals_px; H = J^T W J and g = J^T W r over the inliers, J by central differences
    of the residuals under R exp([omega]) (rotor-frame right perturbation), W the Huber weights
    min(1, huber / |r|)."""
    rng = np.random.default_rng(22)
    g_ = GridSpec(d_alpha_deg=4.0, d_beta_deg=6.0)
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    obs, _ = _off_line(R, g_, rng, e_mm=0.002)
    radius = 50.0
    r_ref = solvers.residuals_px(R, obs, g_, radius)
    h = 1e-6
    J = np.stack(
        [
            (
                solvers.residuals_px(R @ cv.matrix_from_rotvec(h * np.eye(3)[p]), obs, g_, radius)
                - solvers.residuals_px(R @ cv.matrix_from_rotvec(-h * np.eye(3)[p]), obs, g_, radius)
            )
            / (2 * h)
            for p in range(3)
        ],
        axis=1,
    )
    inl = rng.random(len(obs)) > 0.2
    for huber in (1e9, 0.01):
        r, H, gv = solvers.normal_equations(R, obs, g_, radius, huber, inl)
        w = np.minimum(1.0, huber / np.maximum(np.abs(r_ref), 1e-300)) * inl
        np.testing.assert_allclose(r, r_ref, atol=1e-12)
        np.testing.assert_allclose(H, J.T @ (w[:, None] * J), rtol=1e-4)
        np.testing.assert_allclose(gv, J.T @ (w * r_ref), rtol=1e-4, atol=1e-6 * np.abs(gv).max())
    assert np.abs(r_ref).max() > 0.01  # huber 0.01 px weighs some down
    assert not np.allclose(
        solvers.normal_equations(R, obs, g_, radius, 0.01, inl)[1],
        solvers.normal_equations(R, obs, g_, radius, 0.01, np.ones(len(obs), bool))[1],
    )


def test_fit_result_fields_and_defaults():
    g = GridSpec()
    R = random_cone(1, 30, seed=7).R_stator_from_rotor[0]
    rng = np.random.default_rng(23)
    obs = synthetic_lines(R, g, 300, rng)
    d = obs.d_stator + rng.normal(scale=0.005 / 50 / np.sqrt(2), size=obs.d_stator.shape)
    # 20 points 1 px off (the Huber weights act) and 10 at 3 px (outliers at 2.5 px, not at 3.5)
    off = np.zeros(len(d))
    off[10:30], off[30:40] = 1.0, 3.0
    bump = cv.matrix_from_rotvec(np.array([0.0, 0.0, 0.0]))
    obs = solvers.LineObservations(
        d / np.linalg.norm(d, axis=1, keepdims=True), obs.family, obs.index, obs.mm_per_px, obs.sensor
    )
    # push the chosen points off their lines along the surface: re-derive them from (alpha, beta)
    p = obs.d_stator @ R
    a, b = np.arccos(np.clip(p[:, 0], -1, 1)), np.arctan2(p[:, 2], p[:, 1])
    mm = off * obs.mm_per_px
    a = np.where(obs.family == 0, a + mm / 50.0, a)
    b = np.where(obs.family == 1, b + mm / (50.0 * np.sin(a)), b)
    obs = solvers.LineObservations(
        cv.direction_from_rotor_alpha_beta(a, b) @ R.T @ bump, obs.family, obs.index, obs.mm_per_px, obs.sensor
    )
    R0 = cv.matrix_from_rotvec(np.deg2rad([0.4, -0.3, 0.2])) @ R
    fit = solvers.fit_rotation(R0, obs, g, 50.0)
    same = solvers.fit_rotation(R0, obs, g, 50.0, iterations=8, huber_px=0.5, outlier_px=2.5)
    for x, y in zip(dataclasses.astuple(fit), dataclasses.astuple(same)):
        assert np.array_equal(x, y)
    assert isinstance(fit.iterations, int) and 2 <= fit.iterations <= 8 and fit.converged
    np.testing.assert_array_equal(fit.residuals_px, solvers.residuals_px(fit.R_stator_from_rotor, obs, g, 50.0))
    np.testing.assert_array_equal(fit.initial_residuals_px, solvers.residuals_px(R0, obs, g, 50.0))
    _, H1, _ = solvers.normal_equations(fit.R_stator_from_rotor, obs, g, 50.0, 1e300, fit.inlier)
    np.testing.assert_allclose(fit.H_rotor, H1, rtol=1e-9)
    assert fit.inlier[30:40].sum() == 0 and fit.inlier[10:30].all()
    # the defaults matter on these points: another Huber width or outlier limit gives another fit
    wide = solvers.fit_rotation(R0, obs, g, 50.0, huber_px=1.5)
    assert not np.array_equal(wide.R_stator_from_rotor, fit.R_stator_from_rotor)
    loose = solvers.fit_rotation(R0, obs, g, 50.0, outlier_px=3.5)
    assert loose.inlier[30:40].sum() > 0
    short = solvers.fit_rotation(R0, obs, g, 50.0, iterations=1)
    assert short.iterations == 1 and not np.array_equal(short.R_stator_from_rotor, fit.R_stator_from_rotor)
