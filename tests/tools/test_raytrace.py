"""The independent ray tracer (gridvision.tools.raytrace, issue 20 goal 3): its independence
from gridvision's renderer, its geometry against points placed on the grid by hand, its images
against the exact renderer, and its recordings through ``gridvision recover``."""

import dataclasses
import json

import numpy as np
import pytest

from gridvision import limit
from gridvision.io import files as gio
from gridvision.rig import Window, preset
from gridvision.tools import raytrace
from gridvision.tools.raytrace import RayTracer
from test_imports import graph

from _geometry import pinhole
from tolerances import RAYTRACE_CENTROID_MEAN_PX, RAYTRACE_CENTROID_RMS_PX, RAYTRACE_EDGE_SHARE

#: a window of 85 x 96 px about the image centre (a quarter frame: keeps the test short)
CENTRE = Window(40, 124, 48, 143)


def _exact(rig, window, R, spp=16):
    """gridvision's exact renderer at ``spp`` samples per pixel, float64 reflectance per sensor."""
    from gridvision.render import ExactRenderer

    rig = dataclasses.replace(rig, render=dataclasses.replace(rig.render, samples_per_pixel=spp))
    return {c.name: ExactRenderer(rig, c, window).reflectance(R).astype(float) for c in rig.cameras}


def _run_centroids(a, b, bg, axis):
    """Along each row (``axis`` 1) or column (0): the ink centroid of every short run of ink
    (a line crossing the row, at most 12 px long) in both images -> their differences (px)."""
    A, B = bg - a, bg - b
    if axis == 0:
        A, B = A.T, B.T
    x = np.arange(A.shape[1])
    out = []
    for ra, rb in zip(A, B):
        ink = (ra > 1e-4) | (rb > 1e-4)
        edges = np.flatnonzero(np.diff(np.r_[0, ink.astype(int), 0]))
        for s, e in zip(edges[::2], edges[1::2]):
            wa, wb = ra[s:e].sum(), rb[s:e].sum()
            if e - s <= 12 and wa > 0.5 and wb > 0.5:
                out.append((x[s:e] * ra[s:e]).sum() / wa - (x[s:e] * rb[s:e]).sum() / wb)
    return np.array(out)


def agreement(traced, exact, grid, n):
    """Failures (list of text; empty: the two agree) of a traced image against the exact one.

    Physics of the tolerances: away from edges both pixel models give the printed reflectance
    exactly; a pixel an edge crosses differs by the point samples' coverage error, at most
    about 1/n of the pixel per edge (the 1/n staircase of n x n samples), half that on average
    for an edge along a pixel axis (the worst case: errors of oblique edges average out), so
    the frame's mean |difference| is at most contrast x (share of edge pixels) / (2 n) for
    ``RAYTRACE_EDGE_SHARE`` of the pixels touched by an edge.  The line positions: per row and
    per column, the ink centroid of each line crossing agrees in the mean to
    ``RAYTRACE_CENTROID_MEAN_PX`` and in RMS to ``RAYTRACE_CENTROID_RMS_PX``.
    """
    bg, ink = grid.background_reflectance, grid.line_reflectance
    contrast = bg - ink
    d = traced - exact
    bad = []
    flat = np.zeros_like(exact, bool)  # pixels whose 3 x 3 neighbourhood is uniform in the exact image
    core = exact[1:-1, 1:-1]
    uniform = np.ones_like(core, bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            nb = exact[1 + dr : exact.shape[0] - 1 + dr, 1 + dc : exact.shape[1] - 1 + dc]
            uniform &= np.abs(nb - core) < 1e-6
    uniform &= (np.abs(core - bg) < 1e-6) | (np.abs(core - ink) < 1e-6)
    flat[1:-1, 1:-1] = uniform
    if np.abs(d[flat]).max() > 1e-6:
        bad.append(f"interior pixels differ by up to {np.abs(d[flat]).max():.3g}")
    per_pixel = np.abs(d).max()
    if per_pixel > 2.0 * contrast / n:
        bad.append(f"a pixel differs by {per_pixel:.3g} > 2 contrast / n = {2 * contrast / n:.3g}")
    mad = np.abs(d).mean()
    limit_mad = contrast * RAYTRACE_EDGE_SHARE / (2 * n)
    if mad > limit_mad:
        bad.append(f"mean |difference| {mad:.3g} > {limit_mad:.3g}")
    for axis, what in ((1, "rows"), (0, "columns")):
        c = _run_centroids(traced, exact, bg, axis)
        if len(c) < 50:
            bad.append(f"only {len(c)} line crossings along the {what}")
            continue
        if abs(c.mean()) > RAYTRACE_CENTROID_MEAN_PX or np.sqrt((c**2).mean()) > RAYTRACE_CENTROID_RMS_PX:
            bad.append(f"line centroids along the {what}: mean {c.mean():+.4f} px, RMS {np.sqrt((c**2).mean()):.4f} px")
    return bad


def _poses(seed, n):
    rng = np.random.default_rng(seed)
    return [limit.inclined_pose(rng.uniform(0, 40), rng.uniform(0, 360), rng.uniform(0, 90)) for _ in range(n)]


def test_the_tracer_imports_nothing_of_the_renderer_for_its_geometry():
    """Its imports (inside functions too): no exact renderer, no compiled kernels, no pattern
    reflectance, no camera ray/projection code; of the renderer only the image formation."""
    edges, _ = graph()
    uses = edges["gridvision.tools.raytrace"]
    forbidden = {
        "gridvision.render.exact",
        "gridvision.core.kernels",
        "gridvision.rig.pattern",
        "gridvision.rig.camera",
    }
    assert not uses & forbidden
    assert {t for t in uses if t.startswith("gridvision.render")} == {"gridvision.render.imaging"}
    src = raytrace.__file__
    text = open(src).read()
    for name in ("intersect_sphere", ".rays(", "undistort(", "reflectance(", "ink_coverage"):
        assert f"camera{name}" not in text and f"pattern.{name}" not in text


def test_the_pose_numbers_it_takes_are_the_conventions():
    """The mounting it reads from gridvision's Camera is the one conventions.md describes
    (re-derived in tests/_geometry.py), mounting errors included."""
    rig = preset("patent-dual-misbuilt")
    tracer = RayTracer(rig)
    for s in rig.sensors:
        c, R_cam_from_stator, fx, fy, cx, cy = pinhole(rig, s)
        v = tracer.view(s.name)
        np.testing.assert_allclose(v.C_stator_mm, c, atol=1e-12)
        np.testing.assert_allclose(v.R_stator_from_cam, R_cam_from_stator.T, atol=1e-12)
        np.testing.assert_allclose([v.fx_px, v.fy_px, v.cx_px, v.cy_px], [fx, fy, cx, cy], atol=1e-12)


@pytest.mark.parametrize("rig_name", ["patent-dual", "distorted"])
def test_points_placed_on_the_grid_are_dark_and_cell_centres_bright(rig_name):
    """A pixel whose ray is aimed (by the tracer's own projection) at a point exactly on an
    alpha-line, a beta-line or a node is ink, one at a cell centre background; sensors seen at
    random poses, with and without lens distortion and mounting errors."""
    rig = _distorted() if rig_name == "distorted" else preset("patent-dual")
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    R1 = rig.radius_mm
    probe = RayTracer(rig, 16)
    for R in _poses(3, 3):
        for v in probe.views:
            # the rotor angles of what the image centre sees (the tracer's own ray and hit)
            p, hit = raytrace.hit_sphere(v.C_stator_mm, v.rays(np.array([v.cx_px, v.cy_px])), R1)
            assert hit
            u, vv, w = R.T @ p / R1
            a0, b0 = np.arccos(u), np.arctan2(w, vv) % (2 * np.pi)
            on_a, mid_a = np.round(a0 / da) * da, (np.floor(a0 / da) + 0.5) * da
            on_b, mid_b = np.round(b0 / db) * db, (np.floor(b0 / db) + 0.5) * db
            cases = {
                "alpha-line": (on_a, mid_b, g.line_reflectance),
                "beta-line": (mid_a, on_b, g.line_reflectance),
                "node": (on_a, on_b, g.line_reflectance),
                "cell centre": (mid_a, mid_b, g.background_reflectance),
            }
            for what, (a, b, want) in cases.items():
                p_rotor = R1 * np.array([np.cos(a), np.sin(a) * np.cos(b), np.sin(a) * np.sin(b)])
                col, row = np.rint(v.project(R @ p_rotor)).astype(int)
                assert 0 <= col < v.width_px and 0 <= row < v.height_px, what
                one = RayTracer(rig, 16, windows={c.name: Window(row, row, col, col) for c in rig.cameras})
                got = one.reflectance(R)[v.name]
                assert got.shape == (1, 1)
                assert got[0, 0] == pytest.approx(want, abs=1e-12), (what, v.name)


def _distorted():
    """patent-dual-misbuilt (mounting errors) with strong radial-tangential distortion, an
    off-centre principal point and calibrated focal lengths."""
    rig = preset("patent-dual-misbuilt")
    s1, s2 = rig.sensors
    s1 = dataclasses.replace(s1, distortion=(-0.25, 0.08, 0.002, -0.001, 0.01), principal_point_px=(99.0, 80.5))
    s2 = dataclasses.replace(s2, distortion=(0.15, -0.05), focal_px=(590.0, 505.0))
    return dataclasses.replace(rig, sensors=(s1, s2))


def test_the_lens_inverse_round_trips():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.2, 0.2, (500, 2))
    for lens, k in (
        ("pinhole", np.array([-0.25, 0.08, 0.002, -0.001, 0.01])),
        ("fisheye", np.array([0.1, -0.02, 0.01, 0.0])),
    ):
        back = raytrace.undistort_normalised(raytrace.distort_normalised(xy, lens, k), lens, k)
        np.testing.assert_allclose(back, xy, atol=1e-12)
    # a pixel's ray meets the sphere at a point the tracer's projection puts back on the pixel
    tracer = RayTracer(_distorted())
    uv = rng.uniform(-0.5, 164.5, (400, 2))
    for v in tracer.views:
        p, hit = raytrace.hit_sphere(v.C_stator_mm, v.rays(uv), tracer.rig.radius_mm)
        assert hit.all()
        np.testing.assert_allclose(v.project(p), uv, atol=1e-9)


@pytest.mark.parametrize("case", ["patent-dual", "distorted"])
def test_the_tracer_agrees_with_the_exact_renderer(case):
    """Issue 20's check of the two renderers against each other: mean and largest reflectance
    difference within what the different pixel models explain, interior pixels equal, line
    positions within a few thousandths of a pixel."""
    if case == "distorted":
        rig, windows, poses = _distorted(), Window(0, 59, 0, 69), _poses(11, 1)  # a corner: most distortion
    else:
        rig, windows, poses = preset("patent-dual"), CENTRE, _poses(7, 3)
    n = raytrace.DEFAULT_SAMPLES
    tracer = RayTracer(rig, n, windows={c.name: windows for c in rig.cameras})
    for R in poses:
        traced = tracer.reflectance(R)
        exact = _exact(rig, windows, R)
        for name in traced:
            assert agreement(traced[name], exact[name], rig.grid, n) == [], name


def test_the_comparison_fails_for_a_half_pixel_shift():
    """The check above can fail: the tracer with its principal point moved by half a pixel (the
    OpenGL pixel-centre mistake) and by 0.1 px is caught."""
    rig = preset("patent-dual")
    R = _poses(7, 1)[0]
    exact = _exact(rig, CENTRE, R)
    for shift in (0.5, 0.1):
        tracer = RayTracer(rig, windows={"Q1": CENTRE, "Q2": CENTRE})
        tracer.views = [dataclasses.replace(v, cx_px=v.cx_px + shift) for v in tracer.views]
        traced = tracer.reflectance(R)
        assert agreement(traced["Q1"], exact["Q1"], rig.grid, tracer.samples) != [], shift


def test_unsupported_grids_are_refused_by_name():
    base = preset("patent-dual")
    for grid, word in (
        (dataclasses.replace(base.grid, coding=dataclasses.replace(base.grid.coding, kind="grey")), "coding"),
        (dataclasses.replace(base.grid, defect_count=5), "defect"),
        (dataclasses.replace(base.grid, texture_amplitude=0.1), "texture"),
        (dataclasses.replace(base.grid, line_profile="gaussian"), "line_profile"),
    ):
        with pytest.raises(ValueError, match=word):
            RayTracer(dataclasses.replace(base, grid=grid))
    assert raytrace.unsupported_features(preset("patent-single")) == []


def test_a_recording_reads_back_and_recovers(tmp_path):
    """write_recording's folder is what ``gridvision recover`` reads: frames, truth, rig,
    dataset.json; a few coarse (2 x 2 samples) frames tracked from the truth land near it."""
    from gridvision.cli import main
    from gridvision.motion.evaluate import error_table
    from gridvision.tools.limitbench import spin_trajectory

    rig = preset("patent-dual")
    traj = spin_trajectory(20.0, 2)
    out = raytrace.write_recording(rig, traj, tmp_path / "rec", samples=2)
    meta = gio.read_dataset_meta(out)
    assert meta["backend"] == "raytrace" and meta["frames"] == 3 and meta["frame_rate_hz"] == 100.0
    assert json.loads((out / "dataset.json").read_text())["samples_per_pixel"] == 4
    img = gio.read_frame(gio.frame_path(out, "Q1", 2))
    assert img.shape == (165, 192) and img.dtype == np.uint8
    # the DN of a background and an ink pixel: gain 0.9, offset 0.02, 8 bit
    assert {int(img.max()), int(img.min())} == {round(255 * (0.9 * 0.9 + 0.02)), round(255 * (0.9 * 0.1 + 0.02))}
    poses = tmp_path / "p.csv"
    args = ["recover", str(out), "--rig", "patent-dual", "--init", "truth", "--out", str(poses), "--no-progress"]
    assert main(args) == 0
    t = error_table(poses, out / "truth.csv")
    assert list(t["status"]) == ["ok"] * 3
    assert np.nanmax(t["err_deg"][:, 0]) < 0.01
