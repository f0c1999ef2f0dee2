"""The library as a user meets it: scipy Rotations in and out, arguments checked at the door."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision import Window, load_rig
from gridvision.encoder.tracking import Tracker
from gridvision.motion.trajectory import from_csv
from gridvision.render import RigRenderer

RIG = load_rig("patent-dual")


def _Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_rotation_in_and_out_of_renderer_and_tracker():
    R = Rotation.from_euler("xyz", [4.0, -3.0, 7.0], degrees=True)
    r = RigRenderer(RIG)
    imgs = r.render(R)
    assert all(np.array_equal(imgs[k], v) for k, v in r.render(R.as_matrix()).items())
    trk = Tracker(RIG, init_R=R)
    est = trk.step(imgs, 0.0)  # bare arrays: whole frames
    assert est.status == "ok"
    assert np.rad2deg((est.rotation * R.inv()).magnitude()) < 0.01
    q = est.quat_wxyz
    assert q[0] >= 0 and np.isclose(np.linalg.norm(q), 1.0)
    assert np.allclose(Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix(), est.R_stator_from_rotor)
    # a stack of Rotations is an exposure (motion blur), as a stack of matrices is
    Rs = Rotation.from_euler("z", [[0.0], [0.5], [1.0]], degrees=True)
    a, b = r.reflectance(Rs), r.reflectance(Rs.as_matrix())
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_tracker_refuses_what_cannot_be_a_frame_of_the_rig():
    trk = Tracker(RIG)
    img = np.zeros((165, 192), np.uint8)
    with pytest.raises(ValueError, match="640 x 480 px"):
        trk.step({"Q1": np.zeros((480, 640), np.uint8)})
    with pytest.raises(ValueError, match="exceeds the 192 x 165 sensor"):
        trk.step({"Q1": (img, Window.full(165, 192))})  # width and height swapped
    with pytest.raises(ValueError, match="'Q3'.*Q1, Q2"):
        trk.step({"Q3": img})
    with pytest.raises(ValueError, match="2-D grey"):
        trk.step({"Q1": np.zeros((165, 192, 3), np.uint8)})
    with pytest.raises(ValueError, match="init_R: not orthonormal"):
        Tracker(RIG, init_R=2 * np.eye(3))
    with pytest.raises(ValueError, match="width_px"):
        Window.full(0, 165)
    assert Window.of_shape(img.shape) == Window.full(192, 165) == Window.of_sensor(RIG.cameras[0])


def test_euler_columns_read_as_z_y_x(tmp_path):
    p = tmp_path / "e.csv"
    p.write_text("t_s,roll_deg,pitch_deg,yaw_deg\n0,10,-20,30\n0.1,0,0,0\n")
    R = from_csv(p).R_stator_from_rotor
    want = _Rz(np.deg2rad(30)) @ _Ry(np.deg2rad(-20)) @ _Rx(np.deg2rad(10))
    assert np.allclose(R[0], want) and np.allclose(R[1], np.eye(3))


def test_render_fps_resamples_a_csv(tmp_path):
    import subprocess
    import sys

    p = tmp_path / "e.csv"
    p.write_text("t_s,roll_deg,pitch_deg,yaw_deg\n0,0,0,0\n1,1,2,3\n")
    out = tmp_path / "r"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "gridvision",
            "render",
            "--trajectory",
            str(p),
            "--fps",
            "5",
            "--out",
            str(out),
            "--no-progress",
        ],
        check=True,
        capture_output=True,
    )
    rows = (out / "truth.csv").read_text().splitlines()
    assert len(rows) == 1 + 6 and rows[-1].split(",")[1] == "1"


def test_recover_returns_results_in_memory_and_writes_parquet(tmp_path):
    import csv

    import gridvision
    from gridvision.io.results import read_parquet

    sample = __import__("pathlib").Path(__file__).parent.parent / "renders" / "sample"
    summary, ests, table = gridvision.recover(sample, sample / "rig.toml", init="truth")
    assert len(ests) == len(table["frame"]) == summary.frames and not list(tmp_path.iterdir())
    assert all(e.status == "ok" for e in ests) and set(table["status"]) == {"ok"}
    q = np.stack([table[k] for k in ("qw", "qx", "qy", "qz")], 1)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", q, [e.quat_wxyz for e in ests])), 1.0, atol=1e-9)
    out = tmp_path / "poses.parquet"
    gridvision.recover(sample, sample / "rig.toml", out, init="truth")
    back = read_parquet(out)
    assert list(back) == list(table) and np.array_equal(back["frame"], table["frame"])
    assert np.allclose(back["qw"], table["qw"])
    with pytest.raises(FileExistsError):
        gridvision.recover(sample, sample / "rig.toml", out, init="truth")
    gridvision.recover(sample, sample / "rig.toml", tmp_path / "p.csv", init="truth")
    with open(tmp_path / "p.csv") as fh:
        assert [r["status"] for r in csv.DictReader(fh)] == list(table["status"])


def test_a_start_quaternion_far_from_unit_norm_is_refused():
    from gridvision.encoder.batch import parse_init
    from gridvision.rig.spec import ConfigError

    with pytest.raises(ConfigError, match="norm 2"):
        parse_init("2,0,0,0", None)
    assert np.allclose(parse_init("1,0,0,0.001", None), Rotation.from_quat([0, 0, 0.001, 1]).as_matrix())
