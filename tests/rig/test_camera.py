"""Camera model: lens distortion and mounting pose, each inverse against its forward model and
against OpenCV's own implementation (cv2.projectPoints, cv2.undistortPoints, cv2.fisheye)."""

import dataclasses

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gridvision.rig.camera import Camera, CameraModel, distort, undistort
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
        for i in range(len(xy)):
            assert np.allclose(_distort(xy[i, 0], xy[i, 1], code, d5), fwd[i], atol=1e-13)
            # the compiled inverse (undistort's too) inverts numpy's forward model
            inv = np.array(_undistort(xy[i, 0], xy[i, 1], code, d5))
            assert np.abs(distort(inv, lens, dist) - xy[i]).max() < 1e-13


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


# --------------------------------------------------------------------------- placement, frames and refusals


def _spec(**kw):
    return dataclasses.replace(RIG.sensors[0], **kw)


def _frame(q, plane, roll_deg):
    """Independent nominal camera frame (columns x, y, z in the stator frame): z at the sphere
    centre, y (image down) the stator's -Z (XY-plane, or a direction off the Z axis) or +Y
    (XZ-plane, or a direction within 8.1 deg of the Z axis) made square to z, x = y cross z;
    then the image rolled about z by scipy's Rotation."""
    from scipy.spatial.transform import Rotation

    z = -np.asarray(q, float)
    if plane == "XY" or (plane == "direction" and abs(q[2]) < 0.99):
        down = np.array([0.0, 0.0, -1.0])
    else:
        down = np.array([0.0, 1.0, 0.0])
    y = down - down.dot(z) * z
    y /= np.linalg.norm(y)
    R = np.stack([np.cross(y, z), y, z], 1)
    return R @ Rotation.from_euler("z", roll_deg, degrees=True).as_matrix()


def test_placement_direction_of_each_plane():
    from gridvision.rig.camera import placement_direction

    a = np.deg2rad(30.0)
    assert np.allclose(placement_direction(_spec(plane="XY", angle_deg=30.0)), [np.cos(a), np.sin(a), 0.0])
    b = np.deg2rad(-40.0)
    assert np.allclose(placement_direction(_spec(plane="XZ", angle_deg=-40.0)), [np.cos(b), 0.0, np.sin(b)])
    # an explicit direction is made a unit vector (and an int tuple is fine)
    assert np.allclose(placement_direction(_spec(plane="direction", direction=(0, 3, 4))), [0.0, 0.6, 0.8])
    assert np.allclose(placement_direction(_spec(plane="direction", direction=(0.0, -2.0, 0.0))), [0.0, -1.0, 0.0])


@pytest.mark.parametrize(
    "place",
    [
        dict(plane="XY", angle_deg=30.0),
        dict(plane="XY", angle_deg=-120.0, roll_deg=35.0),
        dict(plane="XZ", angle_deg=45.0),
        dict(plane="XZ", angle_deg=150.0, roll_deg=-70.0),
        dict(plane="direction", direction=(0.2, 0.9, 0.35), roll_deg=70.0),
        dict(plane="direction", direction=(0.05, -0.03, 1.0), roll_deg=20.0),  # near +Z: down is +Y
        dict(plane="direction", direction=(0.06, 0.08, -1.0)),  # near -Z
        dict(plane="direction", direction=(float(np.sqrt(1 - 0.99**2)), 0.0, 0.99)),  # q_z = 0.99 exactly: +Y
    ],
)
def test_nominal_frame_pinhole_and_optical_centre_of_every_placement(place):
    rot, off = (1.5, -2.0, 0.8), (0.4, -0.3, 1.2)
    s = _spec(mount_rotation_deg=rot, mount_offset_mm=off, **place)
    cam = Camera(s, RIG.radius_mm)
    if s.plane == "direction":
        q = np.asarray(s.direction, float) / np.linalg.norm(s.direction)
    else:
        a = np.deg2rad(s.angle_deg)
        q = np.array([np.cos(a), np.sin(a), 0.0]) if s.plane == "XY" else np.array([np.cos(a), 0.0, np.sin(a)])
    R_nom = _frame(q, s.plane, s.roll_deg)
    np.testing.assert_allclose(cam.R_stator_from_nominal_cam, R_nom, atol=1e-12)
    assert np.linalg.det(cam.R_stator_from_nominal_cam) == pytest.approx(1.0)
    from scipy.spatial.transform import Rotation

    R_cam = R_nom @ Rotation.from_rotvec(rot, degrees=True).as_matrix()
    np.testing.assert_allclose(cam.R_stator_from_cam, R_cam, atol=1e-12)
    c = (RIG.radius_mm + s.working_distance_mm) * q + R_nom @ np.asarray(off)
    np.testing.assert_allclose(cam.center_stator_mm, c, atol=1e-10)
    # q_stator: the optical axis's near hit with the sphere, as a unit vector
    hit = RIG.radius_mm * cam.q_stator - c
    t = hit @ R_cam[:, 2]
    assert t > 0 and np.linalg.norm(hit - t * R_cam[:, 2]) < 1e-9
    assert np.linalg.norm(cam.q_stator) == pytest.approx(1.0, abs=1e-14)
    assert (RIG.radius_mm * cam.q_stator) @ (c - RIG.radius_mm * cam.q_stator) > 0  # faces the pinhole


def test_intrinsics_from_the_spec_and_their_defaults():
    cam = Camera(_spec(), RIG.radius_mm)  # 8 mm lens, 13.75 x 16 um pixels, 192 x 165
    assert cam.fx_px == pytest.approx(8.0 / 0.01375, rel=1e-14) and cam.fy_px == pytest.approx(500.0, rel=1e-14)
    assert (cam.cx_px, cam.cy_px) == (95.5, 82.0)
    cam = Camera(
        _spec(focal_length_mm=6.0, pixel_pitch_h_um=5.0, pixel_pitch_v_um=4.0, width_px=101, height_px=60),
        RIG.radius_mm,
    )
    assert cam.fx_px == pytest.approx(1200.0, rel=1e-14) and cam.fy_px == pytest.approx(1500.0, rel=1e-14)
    assert (cam.cx_px, cam.cy_px) == (50.0, 29.5) and (cam.width_px, cam.height_px) == (101, 60)
    cam = Camera(_spec(focal_px=(600, 550), principal_point_px=(90, 80), lens="fisheye", distortion=(0.01,)), 50)
    assert (cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px) == (600.0, 550.0, 90.0, 80.0)
    assert all(type(v) is float for v in (cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, cam.radius_mm))
    assert cam.lens == "fisheye" and cam.distorted and cam.name == "Q1" and cam.radius_mm == 50.0
    np.testing.assert_array_equal(cam.dist_coeffs, [0.01, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(cam.K, [[600.0, 0.0, 90.0], [0.0, 550.0, 80.0], [0.0, 0.0, 1.0]])
    assert not Camera(_spec(distortion=(0.0, 0.0)), RIG.radius_mm).distorted


def test_a_pinhole_on_or_inside_the_sphere_is_refused():
    # the offset along the axis (nominal z, toward the centre) brings the pinhole onto the sphere
    # exactly: (R + wd) * (0, 1, 0) - wd * (0, 1, 0) = (0, R, 0)
    on = _spec(plane="direction", direction=(0.0, 1.0, 0.0), mount_offset_mm=(0.0, 0.0, 60.0))
    for s in (on, dataclasses.replace(on, mount_offset_mm=(0.0, 0.0, 61.0))):
        with pytest.raises(ValueError, match=r"^sensor Q1: pinhole inside the sphere$"):
            Camera(s, RIG.radius_mm)
    Camera(dataclasses.replace(on, mount_offset_mm=(0.0, 0.0, 59.0)), RIG.radius_mm)


def test_an_optical_axis_that_misses_the_sphere_is_refused_at_its_tangent():
    """Nominal pinhole d = R + wd from the centre; the axis tilted by t off the centre passes
    d sin t from it: it meets the sphere while d sin t < R (the discriminant R^2 - d^2 sin^2 t)."""
    d, R = RIG.radius_mm + 60.0, RIG.radius_mm
    for disc, ok in ((0.5, True), (-0.5, False), (-500.0, False)):
        t = np.degrees(np.arcsin(np.sqrt(R * R - disc) / d))
        s = _spec(mount_rotation_deg=(t, 0.0, 0.0))
        if ok:
            cam = Camera(s, R)
            assert np.degrees(np.arccos(cam.q_stator @ [0.0, 1.0, 0.0])) > 60.0  # near the limb
        else:
            with pytest.raises(ValueError) as e:
                Camera(s, R)
            assert str(e.value) == (
                f"sensor Q1: the optical axis misses the sphere (mount_rotation_deg [{t!r}, 0.0, 0.0], "
                f"mount_offset_mm [0.0, 0.0, 0.0])"
            )
    # turned right round: the axis's line meets the sphere, but behind the pinhole
    with pytest.raises(ValueError, match="misses the sphere"):
        Camera(_spec(mount_rotation_deg=(180.0, 0.0, 0.0)), R)
    with pytest.raises(ValueError, match="misses the sphere"):
        Camera(_spec(mount_rotation_deg=(0.0, 150.0, 0.0)), R)


# --------------------------------------------------------------------------- visible


def test_visible_is_facing_and_inside_the_image_edges_included():
    """The rule itself, on a camera whose projection is replaced by given pixels: inside is
    -0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5 (pixel-centre convention) at z > 0, and the
    point faces the pinhole: p . (C - p) > 0."""
    cam = _camera()
    w, h = cam.width_px, cam.height_px
    cam.center_stator_mm = np.array([0.0, 80.0, 0.0])
    front = np.array([0.0, 0.01, 0.0])  # p . (C - p) = 0.7999: faces it, by less than 1 mm^2
    uv = np.array(
        [
            [-0.5, 10.0],
            [w - 0.5, 10.0],
            [10.0, -0.5],
            [10.0, h - 0.5],
            [-0.5, -0.5],
            [w - 0.5, h - 0.5],
            [-0.5000001, 10.0],
            [w - 0.4999999, 10.0],
            [10.0, -0.5000001],
            [10.0, h - 0.4999999],
            [-1.2, 10.0],
            [w - 0.3, 10.0],
            [10.0, -1.2],
            [10.0, h - 0.3],
            [np.nan, 10.0],
            [10.0, np.nan],
            [10.0, 10.0],
            [10.0, 10.0],
            [10.0, 10.0],
        ]
    )
    z = np.ones(len(uv))
    z[-2], z[-1] = 0.0, 0.5  # on the pinhole's plane: not imaged; 0.5 mm ahead: imaged
    want = np.array([True] * 6 + [False] * 10 + [True, False, True])
    cam.project = lambda p: (uv.copy(), z.copy())
    p = np.repeat(front[None], len(uv), 0)
    np.testing.assert_array_equal(cam.visible(p), want)
    # facing: a point exactly on the limb (p . (C - p) = 0), one behind, one in front
    uv_in = np.full((4, 2), 10.0)
    cam.project = lambda p: (uv_in[: len(p)], np.ones(len(p)))
    p = np.array([[40.0, 40.0, 0.0], [30.0, 0.0, 0.0], [0.0, -30.0, 0.0], front])
    np.testing.assert_array_equal(cam.visible(p), [False, False, False, True])
    # one point, shape (3,) -> a scalar answer
    cam.project = lambda p: (np.array([10.0, 10.0]), np.array(1.0))
    assert cam.visible(front).shape == () and bool(cam.visible(front))


def test_visible_on_a_real_camera_near_and_far_side_and_just_outside_each_edge():
    cam = _camera("pinhole", (-0.1, 0.01), rot=(0.5, -0.4, 0.2))
    w, h = cam.width_px, cam.height_px
    inside = np.array([[0.0, 0.0], [w - 1.0, h - 1.0], [90.0, 80.0], [-0.45, 40.0], [w - 0.55, 40.0]])
    outside = np.array([[-0.55, 40.0], [w - 0.45, 40.0], [90.0, -0.55], [90.0, h - 0.45], [-3.0, -3.0]])
    uv = np.concatenate([inside, outside])
    p, _ = cam.intersect_sphere(uv)
    np.testing.assert_array_equal(cam.visible(p), [True] * 5 + [False] * 5)
    # the far side of the sphere on the same rays: images at the same pixels, but faces away
    c = cam.center_stator_mm
    d = cam.rays(inside)
    t_far = -(d @ c) + np.sqrt((d @ c) ** 2 - (c @ c - RIG.radius_mm**2))
    far = c + t_far[:, None] * d
    np.testing.assert_allclose(np.linalg.norm(far, axis=1), RIG.radius_mm)
    np.testing.assert_allclose(cam.project(far)[0], inside, atol=1e-8)
    assert not cam.visible(far).any()
    # behind the pinhole: not imaged even where the line through it would land inside
    behind = 2 * c - p[:5]
    assert not cam.visible(behind).any()
    # and a batch with an unimaged point in it leaves the others alone
    beyond = np.array([3.0, 0.0, 1.0]) @ cam.R_stator_from_cam.T + c  # past the lens's range
    assert np.isnan(cam.project(beyond)[0]).all()
    np.testing.assert_array_equal(cam.visible(np.concatenate([p[:5], beyond[None]])), [True] * 5 + [False])


# --------------------------------------------------------------------------- r2_limit


def _corner_radius(cam):
    """Largest undistorted radius over the image's four outer corners, by cv2.undistortPoints
    (for a radial lens the farthest point of the border is a corner)."""
    corners = np.array([[-0.5, -0.5], [cam.width_px - 0.5, -0.5], [-0.5, cam.height_px - 0.5]])
    corners = np.concatenate([corners, [[cam.width_px - 0.5, cam.height_px - 0.5]]])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-16)
    if cam.lens == "pinhole":
        und = cv2.undistortPoints(corners.reshape(-1, 1, 2), cam.K, cam.dist_coeffs, criteria=crit)
    else:
        und = cv2.fisheye.undistortPoints(corners.reshape(-1, 1, 2), cam.K, cam.dist_coeffs, criteria=crit)
    return float(np.hypot(*und.reshape(-1, 2).T).max())


@pytest.mark.parametrize(
    "lens,dist,pp",
    [
        ("pinhole", (-0.15, 0.05), (130.0, 120.0)),  # farthest corner: top left
        ("pinhole", (-0.15, 0.05), (40.0, 30.0)),  # bottom right
        ("pinhole", (-0.15, 0.05), (150.0, 30.0)),  # bottom left
        ("pinhole", (0.2,), (40.0, 130.0)),  # top right, pincushion
        ("fisheye", (-0.05, 0.01), (140.0, 25.0)),
    ],
)
def test_r2_limit_is_one_and_a_half_times_the_image_border(lens, dist, pp):
    cam = _camera(lens, dist, focal=(560.0, 520.0), pp=pp)
    assert cam.r2_limit == pytest.approx((1.5 * _corner_radius(cam)) ** 2, rel=1e-9)


def test_r2_limit_stops_where_the_lens_map_turns_back():
    """A strong barrel folds back at r* (d/dr of r (1 + k1 r^2) = 0: r* = 1 / sqrt(-3 k1); the
    fisheye's theta (1 + k1 theta^2) at theta* = 1 / sqrt(-3 k1), r* = tan theta*), inside 1.5x the
    border on a wide lens: the limit is 0.999 r*, to the sampling of the radius (5e-4)."""
    k1 = -1.0 / (3 * 0.81)
    cam = _camera("pinhole", (k1,), focal=(240.0, 240.0))
    r_star = 0.9
    assert 1.5 * _corner_radius(cam) > r_star
    assert abs(np.sqrt(cam.r2_limit) - 0.999 * r_star) < 6e-4 and np.sqrt(cam.r2_limit) < r_star
    cam = _camera("fisheye", (-0.25,), focal=(165.0, 165.0))
    r_star = np.tan(1.0 / np.sqrt(0.75))
    assert 1.5 * _corner_radius(cam) > r_star
    assert abs(np.sqrt(cam.r2_limit) - 0.999 * r_star) < 6e-4 and np.sqrt(cam.r2_limit) < r_star
    # an ideal lens images everything ahead of it
    assert _camera().r2_limit == np.inf and _camera("fisheye").r2_limit == np.inf


# --------------------------------------------------------------------------- CameraModel


def _x(rot, off, f, pp, dist):
    x = np.zeros(15)
    x[0:3], x[3:6], x[6:8], x[8:10] = rot, off, f, pp
    x[10 : 10 + len(dist)] = dist
    return x


@pytest.mark.parametrize(
    "lens,dist", [("pinhole", (-0.12, 0.03, 0.001, -0.002, 0.01)), ("fisheye", (-0.04, 0.01, -0.005, 0.002))]
)
def test_camera_model_is_the_camera_of_its_parameter_vector(lens, dist):
    """CameraModel(cam, x) images the sphere as a Camera built from x's numbers does (OpenCV's
    projection of its sphere points gives the pixels back), whatever cam's own mounting."""
    base = _camera(lens, (), rot=(0.7, 0.2, -0.3), off=(0.2, 0.1, -0.5), sensor=1)
    rot, off, f, pp = (1.2, -0.8, 0.4), (0.5, -0.3, 1.5), (585.0, 503.0), (97.0, 80.5)
    model = CameraModel(base, _x(rot, off, f, pp, dist))
    s = dataclasses.replace(
        base.spec, mount_rotation_deg=rot, mount_offset_mm=off, focal_px=f, principal_point_px=pp, distortion=dist
    )
    uv = _pixels(base, 60, seed=9)
    p = model.sphere_points(uv, RIG.radius_mm)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), RIG.radius_mm)
    c, R_cam_from_stator, fx, fy, cx, cy = pinhole(RIG, s)  # independent placement
    pc = (p - c) @ R_cam_from_stator.T
    assert (pc[:, 2] > 0).all()
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    proj = cv2.projectPoints if lens == "pinhole" else cv2.fisheye.projectPoints
    D = np.array(dist)
    ref, _ = proj(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    np.testing.assert_allclose(ref.reshape(-1, 2), uv, atol=1e-8)
    # the near hit: the points face the pinhole
    assert (np.einsum("ij,ij->i", p, c - p) > 0).all()
    assert model.lens == lens and len(model.dist) == (5 if lens == "pinhole" else 4)
    # an ideal lens in the vector: the plain pinhole
    ideal = CameraModel(base, _x(rot, off, f, pp, ()))
    p = ideal.sphere_points(uv, RIG.radius_mm)
    pc = (p - c) @ R_cam_from_stator.T
    np.testing.assert_allclose(np.stack([fx * pc[:, 0] / pc[:, 2] + cx, fy * pc[:, 1] / pc[:, 2] + cy], -1), uv)


def test_camera_model_of_the_cameras_own_numbers_and_a_ray_that_misses():
    cam = _camera("pinhole", (-0.1, 0.02), rot=(0.5, 1.0, -0.5), off=(0.3, -0.2, 0.8), focal=(590.0, 505.0))
    x = np.array([*cam.spec.mount_rotation_deg, *cam.spec.mount_offset_mm, 590.0, 505.0, cam.cx_px, cam.cy_px])
    x = np.concatenate([x, cam.dist_coeffs])
    uv = _pixels(cam, 50, seed=10)
    np.testing.assert_allclose(
        CameraModel(cam, x).sphere_points(uv, RIG.radius_mm), cam.intersect_sphere(uv)[0], atol=1e-9
    )
    # a ray that misses the sphere gives its point of closest approach (not NaN)
    far = _camera(pp=(2000.0, 82.0))
    xf = np.array([0, 0, 0, 0, 0, 0, far.fx_px, far.fy_px, 2000.0, 82.0, 0, 0, 0, 0, 0], float)
    uv0 = np.array([[95.5, 82.0]])
    p = CameraModel(far, xf).sphere_points(uv0, RIG.radius_mm)[0]
    d = far.rays(uv0)[0]
    c = far.center_stator_mm
    np.testing.assert_allclose(p, c - (d @ c) * d, atol=1e-9)
    assert np.linalg.norm(p) > RIG.radius_mm


# --------------------------------------------------------------------------- the lens's inverse at its limits


def test_undistort_converges_on_strong_lenses_to_machine_precision():
    """Strong radial and tangential terms out to the field's corners, and a strong fisheye: the
    inverse gives the undistorted point back to ~1e-15 (a wrong Newton derivative leaves it
    short within the 20 iterations or diverges)."""
    rng = np.random.default_rng(11)
    for d in ((-0.3, 0.12, 0.05, -0.04, -0.05), (0.25, -0.1, -0.06, 0.05, 0.02)):
        xy = rng.uniform(-0.45, 0.45, (400, 2))
        back = undistort(distort(xy, "pinhole", d), "pinhole", d)
        assert np.abs(back - xy).max() < 1e-13, d
    for d in ((-0.3, 0.1, -0.05, 0.01), (0.3, 0.2, 0.1, 0.05)):
        xy = rng.uniform(-1.0, 1.0, (400, 2))
        back = undistort(distort(xy, "fisheye", d), "fisheye", d)
        assert np.abs(back - xy).max() < 1e-13, d


def test_undistort_gives_nan_outside_the_lens_range_and_leaves_the_rest():
    # fisheye theta_d = theta (1 + 0.01 theta^2): theta 1.19 rad is imaged (tan 1.19 = 2.50 from
    # the axis), theta 1.65 rad is past 90 deg (behind the lens): no point
    th = np.array([0.3, 1.19, 1.65])
    xy_d = np.stack([th * (1 + 0.01 * th**2), np.zeros(3)], -1)
    out = undistort(xy_d, "fisheye", (0.01,))
    np.testing.assert_allclose(out[:2, 0], np.tan(th[:2]), rtol=1e-12)
    assert np.isnan(out[2]).all()
    # theta (1 - 0.3 theta^2) never reaches 0.9 (its maximum is 2 / (3 sqrt 0.9) = 0.703)
    out = undistort(np.array([[0.2, 0.1], [0.9, 0.0]]), "fisheye", (-0.3,))
    assert np.isfinite(out[0]).all() and np.isnan(out[1]).all()
    np.testing.assert_allclose(distort(out[:1], "fisheye", (-0.3,)), [[0.2, 0.1]], atol=1e-14)
    # nor does r (1 - 0.3 r^2) reach 0.9 (maximum 0.703 too)
    out = undistort(np.array([[0.1, 0.05], [0.9, 0.0]]), "pinhole", (-0.3,))
    assert np.isfinite(out[0]).all() and np.isnan(out[1]).all()
    np.testing.assert_allclose(distort(out[:1], "pinhole", (-0.3,)), [[0.1, 0.05]], atol=1e-14)
    # theta (1 - theta^2) = 0.528 has its Newton root from min(rd, 1.5) at a negative angle,
    # which the odd polynomial distorts back exactly to the point: still no point
    assert np.isnan(undistort(np.array([[0.528, 0.0]]), "fisheye", (-1.0,))).all()
    # a zero Jacobian on the way (pinhole 1 + 0.5 r^2 - 0.5 r^4 at r = 1; fisheye 1 - theta^2 at
    # theta = 1) is that point's NaN, not an error for the whole call
    assert np.isnan(undistort(np.array([[1.0, 0.0]]), "pinhole", (0.5, -0.5))).all()
    out = undistort(np.array([[1.0, 0.0], [0.1, 0.1]]), "fisheye", (-1 / 3,))
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all()
    with pytest.raises(ValueError, match="lens 'weird'"):
        undistort(np.array([[0.1, 0.0]]), "weird", (0.1,))
    # an ideal lens: the same points, as floats
    out = undistort(np.array([[3, 4]]), "pinhole", ())
    assert out.dtype == np.float64 and out.tolist() == [[3.0, 4.0]]


def test_project_one_point_and_a_ray_just_inside_the_limb():
    cam = _camera("pinhole", (-0.05,))
    p, _ = cam.intersect_sphere(np.array([40.0, 30.0]))
    uv, z = cam.project(p)
    assert uv.shape == (2,) and z.shape == () and np.allclose(uv, [40.0, 30.0])
    # a wide lens sees the whole sphere: a ray passing sqrt(R^2 - 0.5) from the centre (the
    # discriminant 0.5 mm^2) still meets it, at one point
    wide = _camera(focal=(60.0, 60.0))
    d, R = RIG.radius_mm + 60.0, RIG.radius_mm
    t = np.arcsin(np.sqrt(R * R - 0.5) / d)
    uv = np.array([[wide.cx_px + 60.0 * np.tan(t), wide.cy_px]])
    hit, rng = wide.intersect_sphere(uv)
    assert np.isfinite(rng).all() and np.linalg.norm(hit[0]) == pytest.approx(R, abs=1e-9)
    # the near root of |C + t d| = R: t = d cos(theta) - sqrt(0.5)
    assert rng[0] == pytest.approx(d * np.cos(t) - np.sqrt(0.5), abs=1e-6)
    outside = np.array([[wide.cx_px + 60.0 * np.tan(np.arcsin(np.sqrt(R * R + 0.5) / d)), wide.cy_px]])
    assert np.isnan(wide.intersect_sphere(outside)[1]).all()


def test_check_view_limits_hold_to_a_part_in_ten_million():
    """On the nominal axis the view meets the sphere exactly working_distance from the pinhole
    (the image centre's ray is the axis): the 2 px and half-cell limits hold to 1e-7 (a range
    taken off the centre's ray is longer by ~1.1 theta^2: 8e-7 half a pixel off)."""
    from gridvision.rig.camera import check_view

    grid = RIG.grid
    cell_mm = RIG.radius_mm * np.deg2rad(min(grid.d_alpha_deg, grid.d_beta_deg))
    cam = _at_distance(60.0)
    wd_2px = cell_mm * min(cam.fx_px, cam.fy_px) / 2.0
    check_view(_at_distance(wd_2px * (1 - 1e-7)), grid)
    with pytest.raises(ValueError, match="px across"):
        check_view(_at_distance(wd_2px * (1 + 1e-7)), grid)
    wd_half = 0.5 * cell_mm / max(cam.width_px / cam.fx_px, cam.height_px / cam.fy_px)
    check_view(_at_distance(wd_half * (1 + 1e-7)), grid)
    with pytest.raises(ValueError, match="field of view"):
        check_view(_at_distance(wd_half * (1 - 1e-7)), grid)
