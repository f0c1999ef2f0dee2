"""Camera model: lens distortion and mounting pose, each inverse against its forward model and
against OpenCV's own implementation (cv2.projectPoints, cv2.undistortPoints, cv2.fisheye)."""

import dataclasses

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gridvision.rig.camera import Camera, distort, undistort
from gridvision.rig.spec import ConfigError, preset, rig_from_mapping

from _geometry import pinhole

RIG = preset("patent-dual")

lens_pinhole = st.tuples(
    st.floats(-0.3, 0.3), st.floats(-0.5, 0.5), st.floats(-0.01, 0.01), st.floats(-0.01, 0.01), st.floats(-1.0, 1.0)
)
lens_fisheye = st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))
mount = st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2))
shift = st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-2, 2))


def _camera(lens="pinhole", dist=(), rot=(0, 0, 0), off=(0, 0, 0), focal=None, pp=None, sensor=0):
    s = dataclasses.replace(
        RIG.sensors[sensor],
        lens=lens,
        distortion=tuple(dist),
        mount_rotation_deg=tuple(rot),
        mount_offset_mm=tuple(off),
        focal_px=focal,
        principal_point_px=pp,
    )
    return Camera(s, RIG.radius_mm)


def _pixels(cam, n=400, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.5, -0.5], [cam.width_px - 0.5, cam.height_px - 0.5], (n, 2))


@settings(max_examples=40, deadline=None)
@given(lens_pinhole, mount, shift)
def test_pixel_to_sphere_to_pixel_round_trip_pinhole(dist, rot, off):
    cam = _camera("pinhole", dist, rot, off)
    uv = _pixels(cam)
    p, rng = cam.intersect_sphere(uv)
    hit = np.isfinite(rng)
    assert hit.mean() > 0.9
    assert np.allclose(np.linalg.norm(p[hit], axis=1), RIG.radius_mm)
    back, depth = cam.project(p[hit])
    assert np.abs(back - uv[hit]).max() < 1e-8
    assert (depth > 0).all()


@settings(max_examples=40, deadline=None)
@given(lens_fisheye, mount)
def test_pixel_to_sphere_to_pixel_round_trip_fisheye(dist, rot):
    cam = _camera("fisheye", dist, rot)
    uv = _pixels(cam, seed=1)
    p, rng = cam.intersect_sphere(uv)
    hit = np.isfinite(rng)
    back, _ = cam.project(p[hit])
    assert np.abs(back - uv[hit]).max() < 1e-8


@settings(max_examples=40, deadline=None)
@given(lens_pinhole)
def test_distort_undistort_both_ways(dist):
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.2, 0.2, (500, 2))
    assert np.abs(undistort(distort(xy, "pinhole", dist), "pinhole", dist) - xy).max() < 1e-12
    assert np.abs(distort(undistort(xy, "pinhole", dist), "pinhole", dist) - xy).max() < 1e-12


def test_project_matches_opencv_projectpoints_with_the_mounting_error():
    rng = np.random.default_rng(3)
    for lens, dist in (("pinhole", (-0.15, 0.08, 0.002, -0.001, 0.02)), ("fisheye", (-0.05, 0.02, -0.01, 0.003))):
        s = dataclasses.replace(
            RIG.sensors[1],
            lens=lens,
            distortion=dist,
            mount_rotation_deg=(1.0, -0.4, 0.7),
            mount_offset_mm=(0.3, -0.2, 1.0),
            focal_px=(593.0, 509.0),
            principal_point_px=(98.5, 79.0),
        )
        cam = Camera(s, RIG.radius_mm)
        c, R_cam_from_stator, fx, fy, cx, cy = pinhole(RIG, s)  # independent placement
        p = cam.intersect_sphere(_pixels(cam, seed=4))[0]
        p = p[np.isfinite(p).all(1)] + rng.normal(0, 0.01, (1, 3))
        pc = (p - c) @ R_cam_from_stator.T
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        if lens == "pinhole":
            ref, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, np.array(dist))
        else:
            ref, _ = cv2.fisheye.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, np.array(dist))
        uv, _ = cam.project(p)
        assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-9, lens


def test_normalised_matches_opencv_undistortpoints():
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    for lens, dist in (("pinhole", (-0.15, 0.08, 0.002, -0.001, 0.02)), ("fisheye", (-0.05, 0.02, -0.01, 0.003))):
        cam = _camera(lens, dist, focal=(590.0, 512.0), pp=(93.0, 85.0))
        uv = _pixels(cam, seed=5)
        if lens == "pinhole":
            ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, np.array(dist), criteria=crit)
        else:
            ref = cv2.fisheye.undistortPoints(uv.reshape(-1, 1, 2), cam.K, np.array(dist), criteria=crit)
        assert np.abs(cam.normalised(uv) - ref.reshape(-1, 2)).max() < 1e-8, lens


def test_compiled_lens_matches_numpy():
    from gridvision.core.kernels import _distort, _undistort

    rng = np.random.default_rng(6)
    for code, lens, dist in (
        (1, "pinhole", (-0.15, 0.08, 0.002, -0.001, 0.02)),
        (2, "fisheye", (-0.05, 0.02, -0.01, 0.003)),
    ):
        d5 = np.zeros(5)
        d5[: len(dist)] = dist
        xy = rng.uniform(-0.2, 0.2, (50, 2))
        fwd = distort(xy, lens, dist)
        inv = undistort(xy, lens, dist)
        for i in range(len(xy)):
            assert np.allclose(_distort(xy[i, 0], xy[i, 1], code, d5), fwd[i], atol=1e-13)
            assert np.allclose(_undistort(xy[i, 0], xy[i, 1], code, d5), inv[i], atol=1e-12)


def test_no_mounting_error_is_the_nominal_camera_and_q_is_where_the_axis_meets_the_sphere():
    nominal, tilted = _camera(), _camera(rot=(0.0, 2.0, 0.0), off=(0.5, 0.0, 0.0))
    assert np.allclose(nominal.q_stator, [0.0, 1.0, 0.0])
    # the axis hits the sphere at q_stator * R: the ray through the principal point
    p, _ = tilted.intersect_sphere(np.array([tilted.cx_px, tilted.cy_px]))
    assert np.allclose(p / RIG.radius_mm, tilted.q_stator)
    assert np.degrees(np.arccos(tilted.q_stator @ nominal.q_stator)) > 1.0


def test_points_beyond_the_lens_range_are_not_imaged():
    # a strong barrel polynomial folds back: a point far off axis must not land inside the image
    cam = _camera("pinhole", (-0.3,))
    far_cam = np.array([[3.0, 0.0, 1.0]])  # x/z = 3: far outside the field
    p = far_cam @ cam.R_stator_from_cam.T + cam.center_stator_mm
    uv, _ = cam.project(p)
    assert np.isnan(uv).all()
    assert not cam.visible(p).any()


def test_lens_that_folds_inside_the_image_is_refused_naming_the_sensor():
    doc = {"rig": {"name": "x"}, "sensor": [{"name": "Q1", "distortion": [-8.0]}]}
    with pytest.raises((ConfigError, ValueError), match="Q1.*folds back"):
        rig_from_mapping(doc, "bad.toml")


def test_toml_keys_load_and_bad_ones_are_named():
    doc = {
        "rig": {"name": "x"},
        "sensor": [
            {
                "name": "Q1",
                "distortion": [-0.15, 0.01],
                "focal_px": [590.0, 505.0],
                "mount_rotation_deg": [1.0, 0.0, 0.0],
                "mount_offset_mm": [0.3, 0, 0],
                "bit_depth": 16,
            }
        ],
    }
    rig = rig_from_mapping(doc, "ok.toml")
    cam = rig.cameras[0]
    assert cam.fx_px == 590.0 and cam.distorted and cam.spec.bit_depth == 16
    doc["sensor"][0]["distortion"] = [0.1] * 6
    with pytest.raises((ConfigError, ValueError), match="at most 5"):
        rig_from_mapping(doc, "bad.toml")
    doc["sensor"][0]["distortion"] = []
    doc["sensor"][0]["bit_depth"] = 17
    with pytest.raises(ConfigError, match="bit_depth"):
        rig_from_mapping(doc, "bad.toml")


# --------------------------------------------------------------------------- survivors of ./run mutate camera


def _spherical_pixel_area(cam, u, v, m=6):
    """Solid angle (sr) of the pixel centred at (u, v), independently: the pixel's square cut
    into m x m cells, each cell's corner rays (Camera.rays) spanning two spherical triangles
    (Van Oosterom and Strackee's formula)."""
    s = np.linspace(-0.5, 0.5, m + 1)
    uu, vv = np.meshgrid(u + s, v + s, indexing="ij")
    d = cam.rays(np.stack([uu, vv], -1))

    def tri(a, b, c):
        num = np.abs(np.einsum("...i,...i", a, np.cross(b, c)))
        den = 1 + np.einsum("...i,...i", a, b) + np.einsum("...i,...i", b, c) + np.einsum("...i,...i", c, a)
        return 2 * np.arctan2(num, den)

    a, b, c, e = d[:-1, :-1], d[1:, :-1], d[1:, 1:], d[:-1, 1:]
    return float((tri(a, b, c) + tri(a, c, e)).sum())


@pytest.mark.parametrize(
    "lens,dist", [("pinhole", ()), ("pinhole", (-0.15, 0.02, 0.001, -0.002, 0.0)), ("fisheye", (0.05, -0.01, 0.0, 0.0))]
)
def test_pixel_solid_angle_is_the_area_the_pixel_sees(lens, dist):
    cam = _camera(lens=lens, dist=dist, rot=(1.0, -0.5, 0.3), focal=(593.4, 510.0), pp=(98.5, 82.0))
    for u, v in ((98.5, 82.0), (10.0, 12.0), (180.0, 150.0), (5.0, 160.0)):
        want = _spherical_pixel_area(cam, u, v)
        got = float(cam.pixel_solid_angle(np.array([u, v])))
        assert got == pytest.approx(want, rel=2e-4), (u, v)
    # many at once, the same figures
    uv = np.array([[10.0, 12.0], [180.0, 150.0]])
    np.testing.assert_allclose(cam.pixel_solid_angle(uv), [cam.pixel_solid_angle(x) for x in uv], rtol=1e-12)


def _at_distance(wd_mm, **kw):
    s = dataclasses.replace(RIG.sensors[0], working_distance_mm=wd_mm, **kw)
    return Camera(s, RIG.radius_mm)


def test_check_view_refuses_exactly_at_its_limits():
    """Independent figures: on the nominal axis the view meets the sphere ``working_distance``
    from the pinhole, so a cell is R d_theta f / wd px across and the field max(w / fx, h / fy) wd
    mm; the limits are 2 px and half a cell."""
    from gridvision.rig.camera import check_view

    grid = RIG.grid
    cell_mm = RIG.radius_mm * np.deg2rad(min(grid.d_alpha_deg, grid.d_beta_deg))
    cam = _at_distance(60.0)
    f = min(cam.fx_px, cam.fy_px)
    wd_2px = cell_mm * f / 2.0  # a cell exactly 2 px across
    check_view(_at_distance(wd_2px * 0.995), grid)
    with pytest.raises(ValueError) as e:
        check_view(_at_distance(wd_2px * 1.005), grid)
    msg = str(e.value)
    assert msg.startswith(
        f"sensor {RIG.sensors[0].name}: a grid cell ({cell_mm:.3g} mm) is {2.0 / 1.005:.2g} px across at "
    )
    assert msg.endswith(f"(working_distance_mm = {wd_2px * 1.005:g}) or use a longer lens")
    span = max(cam.width_px / cam.fx_px, cam.height_px / cam.fy_px)
    wd_half = 0.5 * cell_mm / span  # a field exactly half a cell across
    check_view(_at_distance(wd_half * 1.01), grid)
    with pytest.raises(ValueError) as e:
        check_view(_at_distance(wd_half * 0.99), grid)
    msg = str(e.value)
    assert msg == (
        f"sensor {RIG.sensors[0].name}: its field of view ({span * wd_half * 0.99:.3g} mm across) is "
        f"under half a grid cell ({cell_mm:.3g} mm): most frames would hold no grid node; move the "
        f"sensor back (working_distance_mm = {wd_half * 0.99:g}) or use a shorter lens"
    )
    # a principal point far off the image: no part of the sphere in view
    with pytest.raises(
        ValueError,
        match=r"its image holds no part of the sphere \(principal point "
        r"\(5000, 82\) px on a 192 x 165 px image, pinhole 60 mm",
    ):
        check_view(_at_distance(60.0, principal_point_px=(5000.0, 82.0)), grid)
