"""Rig model: presets, TOML round trip, validation errors, camera geometry."""

import numpy as np
import pytest

from gridvision.rig import spec as rigmod
from gridvision.rig.spec import ConfigError, Window, load_rig, preset, rig_to_toml

from tolerances import PIXEL_ROUNDTRIP_PX


def write(tmp_path, text, name="rig.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_presets_load():
    dual = preset("patent-dual")
    single = preset("patent-single")
    assert [s.name for s in dual.sensors] == ["Q1", "Q2"]
    assert [s.name for s in single.sensors] == ["Q1"]
    q1, q2 = dual.cameras
    # the patent's layout: Q1 on the XY-plane, Q2 on the XZ-plane, 90 deg apart
    assert abs(q1.q_stator[2]) < 1e-12 and abs(q2.q_stator[1]) < 1e-12
    assert np.isclose(q1.q_stator @ q2.q_stator, 0.0)
    # TC211 defaults from its datasheet
    s = dual.sensors[0]
    assert (s.width_px, s.height_px, s.pixel_pitch_h_um, s.pixel_pitch_v_um) == (192, 165, 13.75, 16.0)


@pytest.mark.parametrize("name", rigmod.PRESETS)
def test_toml_roundtrip(tmp_path, name):
    r = preset(name)
    p = write(tmp_path, rig_to_toml(r))
    assert load_rig(p) == r


def test_toml_roundtrip_nondefault(tmp_path):
    text = """
[rig]
name = "custom"
radius_mm = 30.5
[grid]
d_beta_deg = 7.5
[grid.coding]
kind = "grey"
levels = 3
[[sensor]]
name = "A"
plane = "direction"
direction = [0.0, 1.0, 1.0]
roll_deg = 15.0
bit_depth = 12
principal_point_px = [90.0, 80.5]
[noise]
read_noise_dn = 2.0
"""
    r = load_rig(write(tmp_path, text))
    assert r.grid.coding.kind == "grey" and r.sensors[0].bit_depth == 12
    assert load_rig(write(tmp_path, rig_to_toml(r), "again.toml")) == r


@pytest.mark.parametrize(
    "text, must_contain",
    [
        ("[grid]\nd_alpha = 5.0\n", ["rig.toml", "grid.d_alpha", "unknown key", "d_alpha_deg"]),
        ("[grid]\nd_alpha_deg = 'five'\n", ["rig.toml", "grid.d_alpha_deg", "expected a number"]),
        ("[grid]\nd_alpha_deg = 90.0\n", ["rig.toml", "grid.d_alpha_deg", "out of range", "[0.5, 45]"]),
        ("[grid]\nd_beta_deg = 7.0\n", ["rig.toml", "[grid]", "whole number"]),
        ("[[sensor]]\nname='Q1'\nbit_depth = 17\n", ["sensor[0].bit_depth", "out of range", "[8, 16]"]),
        ("[[sensor]]\nname='Q1'\nplane = 'YZ'\n", ["sensor[0].plane", "'XY'"]),
        ("[camera]\nx = 1\n", ["rig.toml", "unknown table [camera]"]),
        ("[rig]\nradius_mm = -3.0\n", ["rig.radius_mm", "out of range"]),
        ("[[sensor]]\nname='A'\n[[sensor]]\nname='A'\n", ["unique"]),
        ("[grid\n", ["rig.toml", "not valid TOML"]),
    ],
)
def test_bad_input_names_file_key_and_range(tmp_path, text, must_contain):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_rig(p)
    for s in must_contain:
        assert s in str(exc.value), f"{s!r} not in {exc.value}"


def test_missing_file_and_unknown_preset(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_rig(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("patent-triple")


def test_camera_project_rays_roundtrip():
    for cam in preset("patent-dual").cameras:
        uv = np.random.default_rng(0).uniform([0, 0], [191, 164], size=(500, 2))
        p, rng_mm = cam.intersect_sphere(uv)
        assert np.all(np.isfinite(rng_mm))
        assert np.allclose(np.linalg.norm(p, axis=1), 50.0)
        uv2, depth = cam.project(p)
        assert np.abs(uv2 - uv).max() < PIXEL_ROUNDTRIP_PX
        assert np.all(depth > 0) and cam.visible(p).all()


def test_camera_axes_and_optical_centre():
    q1, q2 = preset("patent-dual").cameras
    for cam in (q1, q2):
        # the optical axis passes through the sphere centre: it projects to the principal point
        uv, _ = cam.project(np.zeros(3))
        assert np.allclose(uv, [95.5, 82.0])
        # and hits the sphere at Q = R1 q
        p, _ = cam.intersect_sphere(np.array([95.5, 82.0]))
        assert np.allclose(p, 50.0 * cam.q_stator)
    # Q1's H axis (image x) runs along the XY-plane; Q2's along the XZ-plane
    assert abs(q1.R_stator_from_cam[2, 0]) < 1e-12
    assert abs(q2.R_stator_from_cam[1, 0]) < 1e-12
    # a right-handed camera frame
    for cam in (q1, q2):
        assert np.isclose(np.linalg.det(cam.R_stator_from_cam), 1.0)


def test_nonsquare_pixels():
    cam = preset("patent-dual").cameras[0]
    assert np.isclose(cam.fx_px, 8.0 / 0.01375) and np.isclose(cam.fy_px, 8.0 / 0.016)


def test_window_parse_and_errors():
    w = Window.parse("41-123:48-143")
    assert (w.row0, w.row1, w.col0, w.col1) == (41, 123, 48, 143)
    assert w.shape == (83, 96) and str(w) == "41-123:48-143"
    with pytest.raises(ValueError, match="ROWS:COLS"):
        Window.parse("41:123")
    with pytest.raises(ValueError, match="first <= last"):
        Window.parse("50-40:0-10")
    with pytest.raises(ValueError, match="exceeds"):
        Window.parse("0-165:0-10").check_fits(192, 165)


@pytest.mark.parametrize(
    "sensor, must_contain",
    [
        ("principal_point_px = [3000.0, 80.0]", ["its image holds no part of the sphere", "principal_point_px"]),
        ("working_distance_mm = 3000.0", ["px across at 3000 mm", "cannot be told apart", "every frame would give 0"]),
        ("working_distance_mm = 1.0", ["field of view (0.33 mm across) is under half a grid cell (4.36 mm)"]),
    ],
)
def test_a_sensor_that_cannot_see_the_grid_is_refused_at_load(tmp_path, sensor, must_contain):
    p = write(tmp_path, f"[[sensor]]\nname = 'Q1'\n[[sensor]]\nname = 'side'\nplane = 'XZ'\n{sensor}\n")
    with pytest.raises(ConfigError) as exc:
        load_rig(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: ") and "sensor side:" in msg, msg
    for s in must_contain:
        assert s in msg, msg


def test_sensible_placements_still_load(tmp_path):
    # a long working distance with a long lens, a short one with a short lens, an offset axis
    for sensor in (
        "working_distance_mm = 400.0\nfocal_length_mm = 30.0",
        "working_distance_mm = 10.0\nfocal_length_mm = 2.0",
        "principal_point_px = [150.0, 20.0]",
        "width_px = 4096\nheight_px = 4096",
    ):
        load_rig(write(tmp_path, f"[[sensor]]\nname = 'Q1'\n{sensor}\n"))


def test_rig_files_that_are_folders_or_binary_are_named(tmp_path):
    (tmp_path / "d.toml").mkdir()
    with pytest.raises(ConfigError, match="d.toml: is a folder, not a TOML file"):
        load_rig(tmp_path / "d.toml")
    (tmp_path / "b.toml").write_bytes(b"\x89PNG\r\n\x1a\n\xff")
    with pytest.raises(ConfigError, match=r"b.toml: not a text TOML file \(byte 0 is not UTF-8\)"):
        load_rig(tmp_path / "b.toml")
