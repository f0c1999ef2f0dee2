"""The Cramér-Rao bound (gridvision.limit) against what the renderer's noise actually does.

The reference values come from independent computation: the empirical pixel variance of many
noisy renders, the renderer's own quantised frames, and the spread of a direct maximum-
likelihood fit (Gauss-Newton on so(3) against the noiseless render, not the tracker) over many
noisy renders of one pose.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gridvision import limit
from gridvision.core.conventions import exp_so3, log_so3
from gridvision.render import RigRenderer
from gridvision.rig import NoiseSpec, Window, preset


def _rig(read_noise_dn=2.0, full_well_e=4000.0, blur_px=0.7):
    rig = preset("patent-dual")
    return dataclasses.replace(
        rig,
        noise=NoiseSpec(read_noise_dn=read_noise_dn, full_well_e=full_well_e, seed=7),
        blur=dataclasses.replace(rig.blur, defocus_sigma_px=blur_px),
    )


#: a generic pose: shaft inclined 20 deg, spun by 13.3 deg (lines at no special pixel phase)
R0 = limit.inclined_pose(20.0, 13.3)


def test_expected_image_is_the_renderers_frame_before_rounding():
    """Noise off: the renderer's quantised frame, cut to the window, is the rounded mean (the
    blur margin makes a window equal to the full frame's blurred pixels)."""
    rig = _rig(0.0, 0.0, 0.7)
    wins = limit.readout_windows(rig, R0, "quarter")
    mu = limit.ExpectedImage(rig, wins).mean_dn(R0)
    frames = RigRenderer(rig).render(R0)
    for n, w in wins.items():
        diff = frames[n][w.slices].astype(float) - mu[n]
        assert np.abs(diff).max() <= 0.5 + 1e-3, n


def test_variance_model_matches_noisy_renders():
    """Per-pixel variance of 60 noisy renders (shot + read + rounding) against the model."""
    rig = _rig(2.0, 4000.0, 0.0)
    wins = limit.readout_windows(rig, R0, "full")
    model = limit.ExpectedImage(rig, wins)
    var = model.variance_dn2(model.mean_dn(R0))["Q1"]
    r = RigRenderer(rig)
    stack = np.array([r.render(R0, frame_index=k)["Q1"].astype(float) for k in range(60)])
    emp = stack.var(axis=0, ddof=1)
    # mean over ~31,680 pixels of a 59-dof variance estimate: relative std ~ 0.18 / sqrt(31680)
    ratio = emp.mean() / var.mean()
    assert abs(ratio - 1.0) < 0.02, ratio
    # and the mean-dependence (shot noise): bright and dark pixels separately
    bright = model.mean_dn(R0)["Q1"] > 150
    assert abs(emp[bright].mean() / var[bright].mean() - 1) < 0.03
    assert abs(emp[~bright].mean() / var[~bright].mean() - 1) < 0.05


def test_inclined_pose_tilts_the_shaft():
    R = limit.inclined_pose(30.0, 10.0, 45.0)
    u = R @ [1.0, 0.0, 0.0]
    assert np.degrees(np.arccos(u[0])) == pytest.approx(30.0)
    assert u[1] == pytest.approx(u[2]) and u[1] > 0
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_step_is_converged_and_joint_is_the_sum():
    rig = _rig()
    f = {h: limit.fisher_information(rig, R0, "quarter", h) for h in (1e-5, limit.DEFAULT_STEP_RAD, 5e-5)}
    base = np.trace(f[limit.DEFAULT_STEP_RAD].joint)
    for h, fi in f.items():
        assert abs(np.trace(fi.joint) / base - 1) < 0.02, h
    fi = f[limit.DEFAULT_STEP_RAD]
    np.testing.assert_allclose(fi.joint, fi.per_sensor["Q1"] + fi.per_sensor["Q2"])
    # one sensor alone knows less; the joint bound is below either
    joint = limit.rms_deg(fi.crlb())
    for n in ("Q1", "Q2"):
        assert limit.rms_deg(fi.crlb(n)) > 1.5 * joint
    # the full frame has 4x the pixels: a lower bound than the quarter window
    assert limit.crlb_rms_deg(rig, R0, "full") < 0.8 * joint
    # more read noise: a higher bound (quadrature: about sqrt of the variance ratio when read noise dominates)
    quiet, loud = _rig(1.0, 0.0), _rig(4.0, 0.0)
    ratio = limit.crlb_rms_deg(loud, R0) / limit.crlb_rms_deg(quiet, R0)
    assert ratio == pytest.approx(np.sqrt((16 + 1 / 12) / (1 + 1 / 12)), rel=1e-3)


def test_bad_windows_are_refused():
    with pytest.raises(ValueError, match="windows 'half'"):
        limit.crlb(_rig(), R0, "half")
    with pytest.raises(ValueError, match="unknown sensor 'Q9'"):
        limit.crlb(_rig(), R0, {"Q9": Window(0, 9, 0, 9)})


def _ml_fit(model, data, R_start, var, use, step_rad, iters=3):
    """Gauss-Newton on so(3): minimise sum (data - mu(R))^2 / var over the window pixels."""
    R = R_start
    for _ in range(iters):
        mu, J = model.mean_dn(R), model.jacobian_dn(R, step_rad)
        H, g = np.zeros((3, 3)), np.zeros(3)
        for n in model.names:
            Jn, r, w = J[n][use[n]], (data[n] - mu[n])[use[n]], 1.0 / var[n][use[n]]
            H += (Jn * w[:, None]).T @ Jn
            g += (Jn * w[:, None]).T @ r
        d = np.linalg.solve(H, g)
        R = exp_so3(d) @ R
        if np.linalg.norm(d) < 1e-9:
            break
    return R


@pytest.mark.slow
def test_bound_matches_the_spread_of_ml_fits():
    """N noisy renders of one pose, each fitted by maximum likelihood: the fits' mean squared
    error (about the truth) matches the bound.  For N Gaussian fits the trace of the empirical
    covariance has relative std sqrt(2 tr(C^2) / N) / tr(C) (<= sqrt(2 / N) = 0.13 at N = 120):
    the tolerance is 3.5 of those."""
    rig = _rig(2.0, 4000.0, 0.7)
    fi = limit.fisher_information(rig, R0, "quarter")
    C = fi.crlb()
    model = limit.ExpectedImage(rig, fi.windows)
    mu0 = model.mean_dn(R0)
    var, use = model.variance_dn2(mu0), model.usable(mu0)
    r = RigRenderer(rig)
    start = exp_so3(np.array([3e-5, -2e-5, 4e-5])) @ R0  # ~0.003 deg off: the fit must converge
    N = 120
    errs = []
    for k in range(N):
        frames = r.render(R0, frame_index=k)
        data = {n: frames[n][w.slices].astype(float) for n, w in fi.windows.items()}
        errs.append(log_so3(_ml_fit(model, data, start, var, use, limit.DEFAULT_STEP_RAD) @ R0.T))
    errs = np.array(errs)
    emp = errs.T @ errs / N
    sd = np.sqrt(2 * np.trace(C @ C) / N) / np.trace(C)
    ratio = np.trace(emp) / np.trace(C)
    assert abs(ratio - 1) < 3.5 * sd, (ratio, sd)
    # the fits are unbiased within their spread: |mean| below 3.5 standard errors per axis
    assert np.all(np.abs(errs.mean(0)) < 3.5 * np.sqrt(np.diag(C) / N))
    # and the shape agrees too: whitened by the bound, the covariance's eigenvalues are near 1
    L = np.linalg.cholesky(C)
    ev = np.linalg.eigvalsh(np.linalg.solve(L, np.linalg.solve(L, emp).T))
    assert ev.min() > 0.5 and ev.max() < 1.6, ev


def test_ml_fit_recovers_the_pose_of_a_noisy_frame():
    """limit.ml_fit (the photometric alignment the benchmarks use) from 0.01 deg off: within a few
    bound sigmas of the truth."""
    rig = _rig(2.0, 0.0, 0.7)
    fi = limit.fisher_information(rig, R0, "quarter")
    model = limit.ExpectedImage(rig, fi.windows)
    frames = RigRenderer(rig).render(R0, frame_index=3)
    start = exp_so3(np.radians([0.006, -0.005, 0.006])) @ R0
    R = limit.ml_fit(model, {n: frames[n][w.slices] for n, w in fi.windows.items()}, start)
    err = log_so3(R @ R0.T)
    assert err @ np.linalg.solve(fi.crlb(), err) < 16.0  # chi^2 with 3 dof: 16 is p ~ 0.001
