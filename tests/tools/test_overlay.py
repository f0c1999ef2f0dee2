"""``gridvision inspect`` (gridvision.tools.overlay): what it draws lands where the recovered pose
projects the grid, in the returned coordinates and in the written PNG's pixels; a bad frame
says so in its banner; nothing is replaced without --force."""

import csv
import dataclasses
import shutil

import cv2
import numpy as np
import pytest

from gridvision.cli import main
from gridvision.core.conventions import direction_from_rotor_alpha_beta, rotor_alpha_beta_from_direction
from gridvision.encoder.batch import folder_frames, scan_folder
from gridvision.encoder.tracking import Tracker
from gridvision.motion.trajectory import constant_rate
from gridvision.render.dataset import render_dataset
from gridvision.rig.spec import NoiseSpec, preset
from gridvision.tools import overlay as ov

#: a measured centre-line point or node vs the grid projected at the pose fitted to all of them,
#: on frames with 2 DN read noise: measured at most 0.064 px (points) and 0.042 px (nodes) over
#: these 8 frames; a half-pixel slip of the pixel convention (0.5 px) or a line drawn with the
#: wrong index (a whole cell, ~44 px) fails (one 4x overlay pixel is 0.25 source px)
ON_MODEL_PX = 0.2
#: the drawn polyline passes within half its sampling step (1 px) of a point on the line,
#: plus ON_MODEL_PX
ON_POLYLINE_PX = 0.5 + ON_MODEL_PX

BAD = 4  # the frame blanked in the "broken" copy (a lens cap, the light off)


#: one worker renders and inspects the folder once for every test here (./run test: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("overlay-folder")


@pytest.fixture(scope="module")
def rig():
    return dataclasses.replace(preset("patent-dual"), noise=NoiseSpec(read_noise_dn=2.0, seed=7))


@pytest.fixture(scope="module")
def folder(rig, tmp_path_factory):
    """Eight frames of a slow tilt, and a copy whose frame BAD is blank in both sensors."""
    root = tmp_path_factory.mktemp("ov") / "good"
    render_dataset(rig, constant_rate((0.3, 0.2, 1.0), 15.0, 7.5 / 30.0, 30.0), root)
    broken = root.parent / "broken"
    shutil.copytree(root, broken)
    for s in ("Q1", "Q2"):
        cv2.imwrite(str(broken / s / f"{BAD:06d}.png"), np.full((165, 192), 200, np.uint8))
    return root, broken


@pytest.fixture(scope="module")
def inspected(rig, folder, tmp_path_factory):
    """The broken folder inspected from the truth's start (library call)."""
    _, broken = folder
    fs = scan_folder(broken, rig)
    out = tmp_path_factory.mktemp("insp") / "out"
    tracker = Tracker(rig, init_R=fs.truth_R[0], init_w_rad_s=np.zeros(3))
    s, recs = ov.write_inspection(rig, folder_frames(rig, fs), out, tracker=tracker, total=len(fs.frames))
    return out, s, recs


def _check_drawn_on_model(rig, out, recs) -> int:
    """Every ok frame's drawn points and nodes against Camera.project of its pose; the sensor
    overlays checked."""
    da, db = np.deg2rad(rig.grid.d_alpha_deg), np.deg2rad(rig.grid.d_beta_deg)
    checked = 0
    for rec in recs:
        if rec.status != "ok":
            continue
        R = rec.R_stator_from_rotor
        for cam in rig.cameras:
            o = rec.sensors[cam.name]
            png = cv2.imread(str(out / rec.paths[cam.name]))
            assert o.scale == 4 and len(o.points_uv_px) >= 30 and len(o.nodes_uv_px) >= 3
            # where each marker is drawn: the overlay pixel of its source position, computed here
            # from the pixel-centre convention (source pixel u spans overlay pixels 4u .. 4u + 3)
            for uv, xy in ((o.points_uv_px, o.points_xy_px), (o.nodes_uv_px, o.nodes_xy_px)):
                want = np.rint((uv + 0.5) * 4 - 0.5 + [0, o.top_px]).astype(int)
                assert np.array_equal(xy, want)
            # nodes: where Camera.project puts grid node (k, j) at the recovered pose
            p = direction_from_rotor_alpha_beta(o.nodes_k * da, o.nodes_j * db) @ R.T * rig.radius_mm
            uv_node, _ = cam.project(p)
            assert np.max(np.linalg.norm(o.nodes_uv_px - uv_node, axis=1)) < ON_MODEL_PX
            # line points: the sphere point each one sees, moved onto its line (alpha = k d_alpha
            # for an alpha-line point, beta = j d_beta for a beta-line point), projected
            p_seen, _ = cam.intersect_sphere(o.points_uv_px)
            a, b = rotor_alpha_beta_from_direction(p_seen @ R)
            is_a = o.points_family == 0
            a = np.where(is_a, o.points_index * da, a)
            b = np.where(is_a, b, o.points_index * db)
            uv_line, _ = cam.project(direction_from_rotor_alpha_beta(a, b) @ R.T * rig.radius_mm)
            assert np.max(np.linalg.norm(o.points_uv_px - uv_line, axis=1)) < ON_MODEL_PX
            # and the PNG carries the marker colours there
            x, y = o.points_xy_px.T
            want = np.where(is_a[:, None], ov.ALPHA_BGR, ov.BETA_BGR)
            assert np.array_equal(png[y, x], want)
            x, y = o.nodes_xy_px.T
            assert (png[y, x] == ov.NODE_BGR).all()
            checked += 1
    return checked


def test_drawn_points_and_nodes_land_where_the_recovered_pose_projects_them(rig, inspected):
    out, s, recs = inspected
    assert _check_drawn_on_model(rig, out, recs) == 2 * (len(recs) - 1)  # all but the blank frame


def test_with_a_distorted_lens_too(tmp_path):
    # the workshop rig (barrel distortion k1 = -0.15, tilted, shifted mounts), recovered with
    # itself: the grid, points and nodes go through Camera.project, so they follow the lens
    from gridvision.rig.spec import load_rig

    rig = load_rig("patent-dual-misbuilt")
    render_dataset(rig, constant_rate((0.3, 0.2, 1.0), 15.0, 2.5 / 30.0, 30.0), tmp_path / "d")
    fs = scan_folder(tmp_path / "d", rig)
    s, recs = ov.write_inspection(
        rig,
        folder_frames(rig, fs),
        tmp_path / "o",
        tracker=Tracker(rig, init_R=fs.truth_R[0], init_w_rad_s=np.zeros(3)),
    )
    assert [r.status for r in recs] == ["ok"] * 3
    assert _check_drawn_on_model(rig, tmp_path / "o", recs) == 6


def test_the_grid_lines_drawn_pass_through_the_measured_points(rig, folder):
    root, _ = folder
    fs = scan_folder(root, rig)
    fr = next(folder_frames(rig, fs, 2, 3))
    tracker = Tracker(rig, init_R=fs.truth_R[2], init_w_rad_s=np.zeros(3))
    est = tracker.step(fr.images, fr.t_s)
    assert est.status == "ok"
    cam = rig.camera("Q1")
    img, avail = fr.images["Q1"]
    lp, nodes = ov.measure_at(rig, cam, img, avail, est.windows["Q1"], est.R_stator_from_rotor, 3.0)
    panel, o = ov.draw_sensor(
        cam,
        rig,
        img,
        avail,
        R_pose=est.R_stator_from_rotor,
        points=lp,
        nodes=nodes,
        window=est.windows["Q1"],
        element=est.elements["Q1"],
        status=est.status,
    )
    lines = {}  # a line may be drawn in pieces (an alpha-line crossing beta = 0 = 360 deg)
    for gl in o.grid_pose:
        lines.setdefault((gl.family, gl.index), []).append(gl.uv_px)
    lines = {k: np.concatenate(v) for k, v in lines.items()}
    da, db = np.deg2rad(rig.grid.d_alpha_deg), np.deg2rad(rig.grid.d_beta_deg)
    for gl in o.grid_pose:
        # the vertices are Camera.project of points on the line, inside the image
        fixed = gl.alpha_rad if gl.family == 0 else gl.beta_rad
        assert np.allclose(fixed, gl.index * (da if gl.family == 0 else db))
        p = direction_from_rotor_alpha_beta(gl.alpha_rad, gl.beta_rad) @ est.R_stator_from_rotor.T * rig.radius_mm
        assert np.allclose(gl.uv_px, cam.project(p)[0])
        assert np.all((gl.uv_px >= -0.5) & (gl.uv_px <= [191.5, 164.5]))
    for uv, fam, k in zip(o.points_uv_px, o.points_family, o.points_index):
        d = np.linalg.norm(lines[(fam, k)] - uv, axis=1).min()
        assert d < ON_POLYLINE_PX
    # the green grid is in the picture: its colour blended into many pixels of the image area
    area = panel[o.top_px : o.top_px + 165 * 4].astype(int)
    greenish = (area[..., 1] - np.maximum(area[..., 0], area[..., 2])) > 60
    assert greenish.sum() > 2000
    # the window's outline runs round its pixels
    w = est.windows["Q1"]
    assert (panel[o.top_px + w.row0 * 4 + 2, w.col0 * 4] == ov.WINDOW_BGR).all()


def test_a_bad_frame_says_so_in_its_banner_and_record(inspected):
    out, s, recs = inspected
    by = {r.frame: r for r in recs}
    assert by[BAD].status == "lost" and by[BAD].reason
    assert by[0].status == "ok"
    for f, want in ((BAD, ov.STATUS_BGR["lost"]), (0, ov.STATUS_BGR["ok"])):
        for sensor in ("Q1", "Q2"):
            o = by[f].sensors[sensor]
            png = cv2.imread(str(out / by[f].paths[sensor]))
            x0, y0, x1, y1 = o.status_box_xy_px
            assert o.status == by[f].status
            assert (png[y0 + 1, x0 + 1] == want).all() and (png[y1 - 1, x1 - 1] == want).all()
    # a blank frame shows no measured points (the prediction's grid is drawn instead)
    assert by[BAD].pose_source == "predicted" and by[BAD].R_predicted is not None
    assert all(len(o.points_uv_px) == 0 for o in by[BAD].sensors.values())
    # the other outputs: a contact sheet and a video of every frame drawn
    assert s.frames == len(recs) == 8 and s.counts == {"ok": 7, "lost": 1}
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[1] > 2 * 192
    cap = cv2.VideoCapture(str(s.video))
    assert s.video.name == "inspect.mp4" and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 8
    cap.release()
    assert sorted(p.name for p in (out / "Q1").iterdir()) == [f"{i:06d}.png" for i in range(8)]


def test_cli_with_poses_frames_every_and_force(rig, folder, tmp_path, capsys):
    root, broken = folder
    poses = tmp_path / "poses.csv"
    assert (
        main(
            [
                "recover",
                str(broken),
                "--rig",
                str(root / "rig.toml"),
                "--out",
                str(poses),
                "--init",
                "truth",
                "--start-at-rest",
                "--no-progress",
            ]
        )
        == 0
    )
    rows = {int(r["frame"]): r for r in csv.DictReader(open(poses))}
    out = tmp_path / "insp"
    args = [
        "inspect",
        str(broken),
        "--rig",
        str(root / "rig.toml"),
        "--poses",
        str(poses),
        "--out",
        str(out),
        "--frames",
        "2:6",
        "--every",
        "2",
        "--no-progress",
    ]
    assert main(args) == 0
    assert sorted(p.name for p in (out / "Q2").iterdir()) == ["000002.png", "000004.png", "000006.png"]
    assert "wrote 3 frames x 2 sensors" in capsys.readouterr().out
    # the banner of frame BAD carries the CSV's status, its box the status colour
    png = cv2.imread(str(out / "Q1" / f"{BAD:06d}.png"))
    assert rows[BAD]["status"] == "lost"
    assert (png[6, 6] == ov.STATUS_BGR["lost"]).all()
    # not replaced without --force; replaced with it
    stamp = (out / "Q1" / "000002.png").stat().st_mtime_ns
    assert main(args) == 2
    assert "use --force" in capsys.readouterr().err
    assert (out / "Q1" / "000002.png").stat().st_mtime_ns == stamp
    assert main([*args[:-5], "--frames", "3:3", "--force", "--no-progress"]) == 0
    assert sorted(p.name for p in (out / "Q1").iterdir()) == ["000003.png"]
    # drawn at the CSV's pose: the nodes lie where it projects them
    fs = scan_folder(broken, rig)
    s, recs = ov.write_inspection(
        rig, folder_frames(rig, fs), tmp_path / "lib", draw={3}, poses=ov.read_poses(poses, rig)
    )
    (rec,) = recs
    assert rec.pose_source == "poses.csv" and rec.status == rows[3]["status"] == "ok"
    q = np.array([float(rows[3][k]) for k in ("qw", "qx", "qy", "qz")])
    from gridvision.core.conventions import matrix_from_quat_wxyz

    assert np.allclose(rec.R_stator_from_rotor, matrix_from_quat_wxyz(q))
    o = rec.sensors["Q1"]
    da, db = np.deg2rad(rig.grid.d_alpha_deg), np.deg2rad(rig.grid.d_beta_deg)
    uv, _ = rig.camera("Q1").project(
        direction_from_rotor_alpha_beta(o.nodes_k * da, o.nodes_j * db) @ rec.R_stator_from_rotor.T * rig.radius_mm
    )
    assert len(uv) >= 3 and np.max(np.linalg.norm(o.nodes_uv_px - uv, axis=1)) < ON_MODEL_PX
    assert str(o.window) == rows[3]["window_Q1"] and o.element == tuple(map(int, rows[3]["element_Q1"].split(":")))


def test_no_frame_to_draw_is_an_error_and_writes_nothing(rig, folder, tmp_path, capsys):
    root, _ = folder
    junk = tmp_path / "junk"
    for s in ("Q1", "Q2"):
        (junk / s).mkdir(parents=True)
        for i in range(3):
            (junk / s / f"{i:06d}.png").write_bytes(b"not a png")
    out = tmp_path / "o"
    assert main(["inspect", str(junk), "--rig", str(root / "rig.toml"), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no frame could be drawn" in err and "not a readable image" in err
    assert not out.exists() and not list(tmp_path.glob(".o.partial-*"))
    assert (
        main(
            [
                "inspect",
                str(root),
                "--rig",
                str(root / "rig.toml"),
                "--out",
                str(out),
                "--frames",
                "50:60",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "selects no frame (there are frames 0 .. 7)" in capsys.readouterr().err


def test_without_an_mp4_writer_the_rest_is_written_and_it_says_so(rig, folder, tmp_path, monkeypatch):
    class Closed:
        def __init__(self, *a, **k):
            pass

        def isOpened(self):
            return False

        def release(self):
            pass

    monkeypatch.setattr(cv2, "VideoWriter", Closed)
    root, _ = folder
    fs = scan_folder(root, rig)
    s, recs = ov.write_inspection(
        rig, folder_frames(rig, fs), tmp_path / "o", draw={0, 1}, tracker=Tracker(rig, init_R=fs.truth_R[0])
    )
    assert s.video is None and "mp4v" in s.note and "no video written" in s.note
    assert (tmp_path / "o" / "contact_sheet.png").exists() and len(recs) == 2


def test_poses_csv_errors_name_the_file_and_row(rig, tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("frame,status,qw,qx,qy\n0,ok,1,0,0\n")
    with pytest.raises(ValueError, match=r"p\.csv: missing column 'qz'"):
        ov.read_poses(p, rig)
    p.write_text("frame,status,qw,qx,qy,qz\n0,ok,1,0,0,0\n1,ok,2,0,0,0\n")
    with pytest.raises(ValueError, match=r"p\.csv: row 3: quaternion .* norm 2"):
        ov.read_poses(p, rig)
    p.write_text("frame,status,qw,qx,qy,qz,window_Q1\n0,ok,1,0,0,0,0-500:0-10\n")
    with pytest.raises(ValueError, match=r"row 2: window_Q1: .*exceeds the 192 x 165 sensor"):
        ov.read_poses(p, rig)
    p.write_text("frame,status,qw,qx,qy,qz\n0,lost,,,,\n")
    assert ov.read_poses(p, rig)[0].R_stator_from_rotor is None


def test_frame_selection():
    f = np.array([0, 1, 2, 5, 9, 10])
    assert ov.select_frames(f).tolist() == f.tolist()
    assert ov.select_frames(f, "2:9").tolist() == [2, 5, 9]
    assert ov.select_frames(f, ":5", 2).tolist() == [0, 2]
    assert ov.select_frames(f, "5:", 1).tolist() == [5, 9, 10]
    for bad in ("5", "a:b", "9:2", "1:2:3"):
        with pytest.raises(ValueError, match="--frames"):
            ov.select_frames(f, bad)


def test_frames_given_per_sensor_by_path(rig, folder, tmp_path, capsys):
    # the frame source options of recover (here --sensor NAME=PATH and --fps, no DIR) work the same
    root, _ = folder
    out = tmp_path / "o"
    assert (
        main(
            [
                "inspect",
                "--sensor",
                f"Q1={root / 'Q1'}",
                "--sensor",
                f"Q2={root / 'Q2'}",
                "--fps",
                "30",
                "--rig",
                str(root / "rig.toml"),
                "--init",
                "1,0,0,0",
                "--start-at-rest",
                "--frames",
                ":1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    assert "(2 ok)" in capsys.readouterr().out
    assert sorted(p.name for p in (out / "Q2").iterdir()) == ["000000.png", "000001.png"]
