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

lens_pinhole = st.tuples(st.floats(-0.3, 0.3), st.floats(-0.5, 0.5), st.floats(-0.01, 0.01),
                         st.floats(-0.01, 0.01), st.floats(-1.0, 1.0))
lens_fisheye = st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))
mount = st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2))
shift = st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-2, 2))


def _camera(lens="pinhole", dist=(), rot=(0, 0, 0), off=(0, 0, 0), focal=None, pp=None, sensor=0):
    s = dataclasses.replace(RIG.sensors[sensor], lens=lens, distortion=tuple(dist), mount_rotation_deg=tuple(rot),
                            mount_offset_mm=tuple(off), focal_px=focal, principal_point_px=pp)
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
        s = dataclasses.replace(RIG.sensors[1], lens=lens, distortion=dist, mount_rotation_deg=(1.0, -0.4, 0.7),
                                mount_offset_mm=(0.3, -0.2, 1.0), focal_px=(593.0, 509.0),
                                principal_point_px=(98.5, 79.0))
        cam = Camera(s, RIG.radius_mm)
        c, R_cam_from_stator, fx, fy, cx, cy = pinhole(RIG, s)       # independent placement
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
    for code, lens, dist in ((1, "pinhole", (-0.15, 0.08, 0.002, -0.001, 0.02)),
                             (2, "fisheye", (-0.05, 0.02, -0.01, 0.003))):
        d5 = np.zeros(5)
        d5[:len(dist)] = dist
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
    far_cam = np.array([[3.0, 0.0, 1.0]])                            # x/z = 3: far outside the field
    p = far_cam @ cam.R_stator_from_cam.T + cam.center_stator_mm
    uv, _ = cam.project(p)
    assert np.isnan(uv).all()
    assert not cam.visible(p).any()


def test_lens_that_folds_inside_the_image_is_refused_naming_the_sensor():
    doc = {"rig": {"name": "x"}, "sensor": [{"name": "Q1", "distortion": [-8.0]}]}
    with pytest.raises((ConfigError, ValueError), match="Q1.*folds back"):
        rig_from_mapping(doc, "bad.toml")


def test_toml_keys_load_and_bad_ones_are_named():
    doc = {"rig": {"name": "x"}, "sensor": [{"name": "Q1", "distortion": [-0.15, 0.01], "focal_px": [590.0, 505.0],
                                            "mount_rotation_deg": [1.0, 0.0, 0.0], "mount_offset_mm": [0.3, 0, 0],
                                            "bit_depth": 16}]}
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
