"""Batch recovery over folders: the CLI, bad frames, atomic output, parallel chunks."""

import csv
import dataclasses

import numpy as np
import pytest

from gridvision.cli import main
from gridvision.core import conventions as cv
from gridvision.encoder.batch import pose_columns, recover_folder
from gridvision.io import files as gio
from gridvision.motion.trajectory import table2
from gridvision.render.dataset import render_dataset
from gridvision.rig.spec import NoiseSpec, preset

from tolerances import CHUNK_VS_ONE_WORKER_DEG, NOISY_MAX_DEG, SINGLE_SENSOR_MAX_DEG

#: one worker renders the dataset and recovers it with one and two workers once, for every
#: test here (./run test: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("batch-dataset")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "xy"
    rig = dataclasses.replace(preset("patent-dual"), noise=NoiseSpec(read_noise_dn=2.0, seed=4))
    render_dataset(rig, table2(("XY",), frame_rate_hz=30.0), root)
    return root


def errors(poses_csv, truth_csv):
    rows = list(csv.DictReader(open(poses_csv)))
    _, _, R = gio.read_truth(truth_csv)
    out = []
    for r, Rt in zip(rows, R):
        if r["qw"]:
            q = np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")])
            out.append(np.rad2deg(cv.angle_between_rotations(cv.matrix_from_quat_wxyz(q), Rt)))
        else:
            out.append(np.nan)
    return rows, np.array(out)


def test_cli_recover_with_truth_init(dataset, tmp_path, capsys):
    out = tmp_path / "poses.csv"
    assert (
        main(
            [
                "recover",
                str(dataset),
                "--rig",
                str(dataset / "rig.toml"),
                "--out",
                str(out),
                "--init",
                "truth",
                "--no-progress",
            ]
        )
        == 0
    )
    rows, err = errors(out, dataset / "truth.csv")
    assert list(rows[0]) == pose_columns(preset("patent-dual"))
    assert all(r["status"] == "ok" for r in rows) and np.nanmax(err) < NOISY_MAX_DEG
    assert all(int(r["nodes_Q1"]) >= 1 and r["window_Q1"] for r in rows)
    assert float(rows[0]["readout_fps_Q1"]) > 400  # quarter window
    assert f"{len(rows)} ok" in capsys.readouterr().out


@pytest.mark.slow
def test_cli_recover_absolute_and_quaternion_init(dataset, tmp_path):
    out = tmp_path / "abs.csv"
    # every frame ambiguous, none ok: the CSV is written and the exit status says so (3)
    assert main(["recover", str(dataset), "--rig", "patent-dual", "--out", str(out), "--no-progress"]) == 3
    rows, _ = errors(out, dataset / "truth.csv")
    assert all(r["status"] == "ambiguous" and float(r["spin_ambiguity_deg"]) == 5 for r in rows)
    # a quaternion start says nothing of the velocity: at 30 fps a rig rated 360 deg/s could
    # have turned a whole cell by frame 1, so the identity is not settled ...
    out2 = tmp_path / "q.csv"
    assert (
        main(
            [
                "recover",
                str(dataset),
                "--rig",
                "patent-dual",
                "--out",
                str(out2),
                "--no-progress",
                "--init",
                "1,0,0,0",
                "--full-frame",
                "--solver",
                "patent",
            ]
        )
        == 0
    )
    rows, err = errors(out2, dataset / "truth.csv")
    assert rows[0]["status"] == "ok" and all(r["status"] == "ambiguous" for r in rows[1:])
    assert "one-cell jump" in rows[1]["reason"]
    # ... unless the user says the joint starts at rest (it does: Table 2 starts with a dwell)
    out2 = tmp_path / "q2.csv"
    assert (
        main(
            [
                "recover",
                str(dataset),
                "--rig",
                "patent-dual",
                "--out",
                str(out2),
                "--no-progress",
                "--init",
                "1,0,0,0",
                "--start-at-rest",
                "--full-frame",
                "--solver",
                "patent",
            ]
        )
        == 0
    )
    rows, err = errors(out2, dataset / "truth.csv")
    assert all(r["status"] == "ok" and r["solver"] == "patent" for r in rows) and np.nanmax(err) < NOISY_MAX_DEG
    assert all(float(r["protection_deg"]) >= e for r, e in zip(rows, err))
    assert rows[0]["window_Q1"] == "0-164:0-191"


def test_one_process_writes_its_rows_part_by_part_as_one_tracker_would(dataset, tmp_path, monkeypatch):
    """In one process the estimates go to the CSV CHUNK_FRAMES at a time (the memory of a long
    recording does not grow with it): with parts of 16 frames the file is the one a single part
    gives, byte for byte, and no estimate is kept when ``keep=False``."""
    from gridvision.encoder import batch

    rig = preset("patent-dual")
    _, whole = recover_folder(dataset, rig, tmp_path / "whole.csv", init="truth")
    monkeypatch.setattr(batch, "CHUNK_FRAMES", 16)
    parts = []
    real = batch._track_chunk_parts

    def counted(args, part_frames):
        for part in real(args, part_frames):
            parts.append(len(part))
            yield part

    monkeypatch.setattr(batch, "_track_chunk_parts", counted)
    s, kept = recover_folder(dataset, rig, tmp_path / "parts.csv", init="truth", keep=False)
    assert len(whole) == 196 and parts == [16] * 12 + [4] and kept == []
    assert (tmp_path / "parts.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    assert s.counts == {k: sum(e.status == k for e in whole) for k in s.counts}


def test_bad_frames_are_reported_and_the_run_goes_on(dataset, tmp_path):
    import shutil

    root = tmp_path / "broken"
    shutil.copytree(dataset, root)
    (root / "Q1" / "000003.png").write_bytes(b"garbage")
    (root / "Q2" / "000003.png").unlink()
    gio.write_frame(root / "Q1" / "000005.png", np.zeros((10, 10), np.uint8))
    (root / "Q1" / "000007.png").unlink()
    (root / "Q2" / "000007.png").unlink()
    out = tmp_path / "p.csv"
    s, _ = recover_folder(root, preset("patent-dual"), out, init="truth")
    rows, err = errors(out, root / "truth.csv")
    assert rows[3]["status"] == "bad-image" and "000003.png: not a readable image" in rows[3]["reason"]
    assert "Q2/000003.png: frame file missing" in rows[3]["reason"]
    assert rows[5]["status"] == "ok" and "expected 192 x 165" in rows[5]["reason"]  # Q2 carried it
    assert rows[7]["status"] == "bad-image"
    good = [i for i, r in enumerate(rows) if r["status"] == "ok"]
    assert len(good) >= len(rows) - 3 and np.nanmax(err[good]) < NOISY_MAX_DEG
    assert s.counts["bad-image"] == 2


def test_output_is_atomic_and_errors_are_clear(dataset, tmp_path, capsys):
    out = tmp_path / "p.csv"
    out.write_text("old\n")
    assert main(["recover", str(tmp_path / "nope"), "--rig", "patent-dual", "--out", str(out)]) == 2
    assert "not a folder" in capsys.readouterr().err and out.read_text() == "old\n"
    assert main(["recover", str(dataset), "--rig", "patent-dual", "--out", str(out), "--init", "1,2"]) == 2
    assert "quaternion" in capsys.readouterr().err and out.read_text() == "old\n"
    assert not list(tmp_path.glob(".p.csv.*"))


@pytest.fixture(scope="module")
def one_and_two_workers(dataset, tmp_path_factory):
    """The dataset recovered from the truth's start by one worker and by two (two chunks)."""
    out = tmp_path_factory.mktemp("chunks")
    a, _ = recover_folder(dataset, preset("patent-dual"), out / "a.csv", init="truth", workers=1)
    b, _ = recover_folder(dataset, preset("patent-dual"), out / "b.csv", init="truth", workers=2)
    return (a, *errors(out / "a.csv", dataset / "truth.csv")), (b, *errors(out / "b.csv", dataset / "truth.csv"))


#: the column of a stitched chunk that may differ from one worker's: how the identity was
#: settled (from the start vs by continuity across the chunk boundary)
_STITCH_MAY_DIFFER = ("identity",)


@pytest.mark.slow
def test_parallel_chunks_are_stitched(one_and_two_workers):
    (a, ra, ea), (b, rb, eb) = one_and_two_workers
    assert b.frames == a.frames == len(rb) == len(ra) and b.counts == a.counts
    assert [r["status"] for r in rb] == ["ok"] * len(rb) and np.nanmax(eb) < NOISY_MAX_DEG
    pose = gio.TRUTH_COLUMNS[2:15]
    for x, y in zip(ra, rb):
        # row by row what one worker wrote: frame, time, status, reason, points, nodes,
        # windows, grid elements, residuals, standard deviations, protection level, readout rate ...
        assert {k: v for k, v in x.items() if k not in pose + _STITCH_MAY_DIFFER} == {
            k: v for k, v in y.items() if k not in pose + _STITCH_MAY_DIFFER
        }
        # ... and the same pose
        qa, qb = (cv.matrix_from_quat_wxyz(np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")])) for r in (x, y))
        assert np.rad2deg(cv.angle_between_rotations(qa, qb)) < CHUNK_VS_ONE_WORKER_DEG
    # the second chunk's identity came across the boundary by continuity
    assert any(r["identity"] == "continuity" for r in rb) and not any(r["identity"] == "continuity" for r in ra)


@pytest.mark.slow
def test_a_process_pool_tracks_chunks_of_at_most_chunk_frames_written_as_they_come(
    dataset, one_and_two_workers, tmp_path, monkeypatch
):
    """``--workers N`` cuts a long recording into chunks of CHUNK_FRAMES at most (here 40: five
    chunks of 196 frames on two processes), each handed on as it comes back, and stitched as the
    two-chunk run is: the same rows as one worker's, poses within the chunk agreement."""
    from gridvision.encoder import batch

    monkeypatch.setattr(batch, "CHUNK_FRAMES", 40)
    sizes = []
    real = batch._track_parallel

    def counted(jobs, workers, bar_total):
        assert workers == 2
        for got in real(jobs, workers, bar_total):
            sizes.append(len(got))
            yield got

    monkeypatch.setattr(batch, "_track_parallel", counted)
    s, _ = recover_folder(dataset, preset("patent-dual"), tmp_path / "c.csv", init="truth", workers=2)
    assert sizes == [39, 39, 39, 39, 40]  # np.linspace(0, 196, 6) cuts, in frame order
    (a, ra, ea), _ = one_and_two_workers
    rc, ec = errors(tmp_path / "c.csv", dataset / "truth.csv")
    assert s.counts == a.counts and [r["status"] for r in rc] == ["ok"] * len(rc)
    assert np.nanmax(np.abs(ec - ea)) < CHUNK_VS_ONE_WORKER_DEG


def test_parallel_chunks_report_the_grid_elements_of_one_worker(one_and_two_workers):
    (_, ra, _), (_, rb, _) = one_and_two_workers
    assert [(r["element_Q1"], r["element_Q2"]) for r in rb] == [(r["element_Q1"], r["element_Q2"]) for r in ra]


def test_frames_not_rendered_by_gridvision(tmp_path):
    # only images and a rig: no dataset.json, no truth.csv; frame rate from --fps
    from gridvision.render import RigRenderer

    # rated for Table 2's motion (the judge bounds each frame's motion by the rig's ratings)
    rig = dataclasses.replace(preset("patent-single"), rated_speed_deg_s=100.0, rated_accel_deg_s2=400.0)
    r = RigRenderer(rig)
    traj = table2(("X",), frame_rate_hz=30.0)
    (tmp_path / "Q1").mkdir()
    for i in range(6):
        gio.write_frame(tmp_path / "Q1" / f"{i:06d}.tif", r.render(traj.R_stator_from_rotor[i], i)["Q1"])
    s, res = recover_folder(tmp_path, rig, tmp_path / "p.csv", init="1,0,0,0", frame_rate_hz=30.0)
    assert s.counts["ok"] == 6
    assert all(
        cv.angle_between_rotations(e.R_stator_from_rotor, R) < np.deg2rad(SINGLE_SENSOR_MAX_DEG)
        for e, R in zip(res, traj.R_stator_from_rotor[:6])
    )
    assert res[0].windows["Q1"].shape == (82, 96)  # the quarter window inside the full frame


# --------------------------------------------------------------------------- frames from any camera
#
# One small recording in the render layout, given again as other cameras write it; each must
# recover to the same rows (poses bit for bit) as the standard layout.  The sensors are 192 x 164:
# OpenCV's video writer drops the last row of an odd-sized frame, so the patent's 165 rows could
# not be written to a lossless video here.

_CAM_N = 36  # a dwell at rest, then the start of the XY move


def _imread(p):
    import cv2

    return cv2.imread(str(p), cv2.IMREAD_UNCHANGED)


def _recover_rows(args, out):
    assert main(["recover", *args, "--out", str(out), "--no-progress", "--force"]) in (0, 3)
    return list(csv.DictReader(open(out)))


@pytest.fixture(scope="module")
def cams(tmp_path_factory):
    """(folder, standard dataset, its rig file, recover options, the standard layout's rows)."""
    from importlib import resources

    from gridvision.motion.trajectory import Trajectory
    from gridvision.rig.spec import load_rig

    d = tmp_path_factory.mktemp("cams")
    toml = resources.files("gridvision").joinpath("presets/patent-dual.toml").read_text()
    (d / "rig164.toml").write_text(toml.replace("angle_deg = 90.0", "angle_deg = 90.0\nheight_px = 164"))
    rig = dataclasses.replace(load_rig(d / "rig164.toml"), noise=NoiseSpec(read_noise_dn=2.0, seed=4))
    assert [c.height_px for c in rig.cameras] == [164, 164]
    tr = table2(("XY",), frame_rate_hz=30.0)
    render_dataset(rig, Trajectory(tr.t_s[:_CAM_N], tr.R_stator_from_rotor[:_CAM_N]), d / "std")
    opts = ["--rig", str(d / "std" / "rig.toml"), "--init", "1,0,0,0", "--start-at-rest"]
    rows = _recover_rows([str(d / "std"), *opts], d / "std.csv")
    assert len(rows) == _CAM_N and all(r["qw"] for r in rows) and sum(r["status"] == "ok" for r in rows) > _CAM_N // 2
    return d, d / "std", opts, rows


def _frames(std, sensor):
    return [_imread(std / sensor / f"{i:06d}.png") for i in range(_CAM_N)]


def _timestamps(path, std, offset):
    rows = list(csv.DictReader(open(std / "truth.csv")))
    path.write_text("frame,t_s\n" + "".join(f"{int(r['frame']) + offset},{r['t_s']}\n" for r in rows))
    return path


def _write_video(path, frames, fps=30.0, fourcc="FFV1"):
    import cv2

    h, w = frames[0].shape
    vw = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), fps, (w, h), isColor=False)
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()


def _same_rows(got, want, offset=0):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert int(g["frame"]) == int(w["frame"]) + offset
        assert {k: v for k, v in g.items() if k != "frame"} == {k: v for k, v in w.items() if k != "frame"}


def _layout_named(d, std):
    """cam0/frame_0001.png, cam1/...: other folder names (--sensor), numbers from 1."""
    for s, cam in (("Q1", "cam0"), ("Q2", "cam1")):
        (d / "named" / cam).mkdir(parents=True)
        for i, f in enumerate(_frames(std, s)):
            gio.write_frame(d / "named" / cam / f"frame_{i + 1:04d}.png", f)
    return [
        str(d / "named"),
        "--sensor",
        "Q1=cam0",
        "--sensor",
        "Q2=cam1",
        "--timestamps",
        str(_timestamps(d / "named.ts.csv", std, 1)),
    ], 1


def _layout_tif_names(d, std):
    """DIR/<sensor>/img-12_cam0.tif ...: the changing run of digits is not the last."""
    for s in ("Q1", "Q2"):
        (d / "tifn" / s).mkdir(parents=True)
        for i, f in enumerate(_frames(std, s)):
            gio.write_frame(d / "tifn" / s / f"img-{i + 12}_cam{s[1]}.tif", f)
    return [str(d / "tifn"), "--timestamps", str(_timestamps(d / "tifn.ts.csv", std, 12))], 12


def _layout_bmp(d, std):
    """DIR/<sensor>/7.bmp: numbers without padding (numerical, not text, order), BMP."""
    import cv2

    for s in ("Q1", "Q2"):
        (d / "bmp" / s).mkdir(parents=True)
        for i, f in enumerate(_frames(std, s)):
            assert cv2.imwrite(str(d / "bmp" / s / f"{i}.BMP"), f)
    return [str(d / "bmp"), "--timestamps", str(std / "truth.csv")], 0


def _layout_video(d, std):
    """DIR/Q1.mkv, DIR/Q2.mkv: one lossless (FFV1) video per sensor, found by sensor name."""
    (d / "vid").mkdir()
    for s in ("Q1", "Q2"):
        _write_video(d / "vid" / f"{s}.mkv", _frames(std, s))
    return [str(d / "vid"), "--timestamps", str(std / "truth.csv")], 0


def _layout_stack(d, std):
    """One multi-page TIFF per sensor, given by absolute path, no DIR."""
    import tifffile

    for s in ("Q1", "Q2"):
        tifffile.imwrite(d / f"{s}_stack.tif", np.stack(_frames(std, s)))
    return [
        "--sensor",
        f"Q1={d / 'Q1_stack.tif'}",
        "--sensor",
        f"Q2={d / 'Q2_stack.tif'}",
        "--timestamps",
        str(std / "truth.csv"),
    ], 0


@pytest.mark.parametrize(
    "layout",
    [_layout_named, _layout_tif_names, _layout_bmp, _layout_video, _layout_stack],
    ids=lambda f: f.__name__[len("_layout_") :],
)
def test_any_cameras_frames_recover_to_the_same_poses(cams, layout, capsys):
    d, std, opts, want = cams
    args, offset = layout(d, std)
    got = _recover_rows([*args, *opts], d / f"{layout.__name__}.csv")
    _same_rows(got, want, offset)
    assert "gridvision: note:" not in capsys.readouterr().err  # nothing lossy, nothing assumed


def test_a_lossless_video_holds_the_frames_bit_for_bit_and_gives_the_frame_rate(cams, tmp_path):
    from gridvision.io.sources import FrameReader, open_frames
    from gridvision.rig.spec import load_rig

    d, std, _, _ = cams
    rig = load_rig(std / "rig.toml")
    _write_video(tmp_path / "q1.avi", _frames(std, "Q1"), fps=25.0)
    fs = open_frames(None, rig, sensor_paths={"Q1": tmp_path / "q1.avi"})
    assert fs.sources["Q1"].kind == "video" and fs.sources["Q1"].count == _CAM_N
    assert np.array_equal(fs.frames, np.arange(_CAM_N)) and np.allclose(fs.t_s, np.arange(_CAM_N) / 25.0)
    assert any("Q2: no frames" in n for n in fs.notes)
    want = _frames(std, "Q1")
    with FrameReader(fs, rig) as r:
        # in order, then out of order (a later chunk's reader starts in the middle; going back reopens)
        assert all(np.array_equal(r.image("Q1", i), want[i]) for i in range(_CAM_N))
        assert all(np.array_equal(r.image("Q1", i), want[i]) for i in (30, 5, 6, 35, 0))
        with pytest.raises(gio.FrameError, match=f"no frame {_CAM_N} .the video has {_CAM_N}"):
            r.image("Q1", _CAM_N)
        with pytest.raises(gio.FrameError, match="sensor Q2: no frames"):
            r.image("Q2", 0)


def test_a_16_bit_video_is_read_as_16_bit(tmp_path):
    import cv2

    from gridvision.io.sources import FrameReader, open_frames

    rig = dataclasses.replace(preset("patent-single"))
    rig = dataclasses.replace(
        rig, sensors=tuple(dataclasses.replace(s, bit_depth=12, height_px=164) for s in rig.sensors)
    )
    rng = np.random.default_rng(7)
    frames = [rng.integers(0, 4096, (164, 192), dtype=np.uint16) for _ in range(4)]
    vw = cv2.VideoWriter(
        str(tmp_path / "Q1.mkv"),
        cv2.CAP_FFMPEG,
        cv2.VideoWriter_fourcc(*"FFV1"),
        30.0,
        (192, 164),
        [cv2.VIDEOWRITER_PROP_DEPTH, cv2.CV_16U, cv2.VIDEOWRITER_PROP_IS_COLOR, 0],
    )
    for f in frames:
        vw.write(f)
    vw.release()
    fs = open_frames(tmp_path, rig)
    assert fs.sources["Q1"].raw16
    with FrameReader(fs, rig) as r:
        assert all(np.array_equal(r.image("Q1", i), f) for i, f in enumerate(frames))


@pytest.mark.slow
def test_a_video_per_sensor_with_workers(cams, tmp_path):
    """Two workers over videos (each chunk opens its own capture and decodes its way to its first
    frame) give what two workers give over the standard layout."""
    from gridvision.io.sources import open_frames
    from gridvision.rig.spec import load_rig

    d, std, _, _ = cams
    rig = load_rig(std / "rig.toml")
    for s in ("Q1", "Q2"):
        _write_video(tmp_path / f"{s.lower()}.avi", _frames(std, s))
    fs = open_frames(
        None, rig, sensor_paths={"Q1": tmp_path / "q1.avi", "Q2": tmp_path / "q2.avi"}, timestamps_csv=std / "truth.csv"
    )
    kw = dict(init="1,0,0,0", start_at_rest=True, workers=2)
    recover_folder(std, rig, tmp_path / "a.csv", **kw)
    recover_folder(None, rig, tmp_path / "b.csv", frames=fs, **kw)
    _same_rows(list(csv.DictReader(open(tmp_path / "b.csv"))), list(csv.DictReader(open(tmp_path / "a.csv"))))


def test_jpeg_frames_recover_within_the_noise_and_say_once_that_jpeg_is_lossy(cams, capsys):
    import cv2

    d, std, opts, want = cams
    for s in ("Q1", "Q2"):
        (d / "jpg" / s).mkdir(parents=True)
        for i, f in enumerate(_frames(std, s)):
            assert cv2.imwrite(str(d / "jpg" / s / f"{i:06d}.jpg"), f, [cv2.IMWRITE_JPEG_QUALITY, 95])
    got = _recover_rows([str(d / "jpg"), *opts, "--timestamps", str(std / "truth.csv")], d / "jpg.csv")
    err = capsys.readouterr().err
    assert err.count("JPEG is lossy") == 1 and f"{_CAM_N} in {d / 'jpg' / 'Q1'}" in err
    assert not any("JPEG" in r["reason"] for r in got)
    _, e = errors(d / "jpg.csv", std / "truth.csv")
    ok = [r["status"] == "ok" for r in got]
    assert sum(ok) >= sum(r["status"] == "ok" for r in want) - 2 and np.nanmax(e[ok]) < NOISY_MAX_DEG


def test_windowed_frames_with_window(cams, tmp_path, capsys):
    """Frames that hold only a readout window, from outside a dataset: refused without --window
    (naming the sizes and the option), the same poses as the windowed dataset with it."""
    from gridvision.motion.trajectory import Trajectory
    from gridvision.rig.spec import load_rig
    from gridvision.rig.window import Window

    d, std, opts, _ = cams
    rig = load_rig(std / "rig.toml")
    win = {"Q1": Window(41, 122, 48, 143), "Q2": Window(20, 119, 30, 159)}
    tr = table2(("XY",), frame_rate_hz=30.0)
    render_dataset(rig, Trajectory(tr.t_s[:_CAM_N], tr.R_stator_from_rotor[:_CAM_N]), tmp_path / "wstd", windows=win)
    want = _recover_rows([str(tmp_path / "wstd"), *opts], tmp_path / "w.csv")
    for s in ("Q1", "Q2"):
        (tmp_path / "bare" / s).mkdir(parents=True)
        for i in range(_CAM_N):
            gio.write_frame(tmp_path / "bare" / s / f"f{i:03d}.png", _imread(tmp_path / "wstd" / s / f"{i:06d}.png"))
    base = [str(tmp_path / "bare"), *opts, "--timestamps", str(std / "truth.csv"), "--out", str(tmp_path / "x.csv")]
    capsys.readouterr()
    assert main(["recover", *base]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'bare' / 'Q1' / 'f000.png'}: expected 192 x 164 pixels (w x h), got 96 x 82" in err
    assert "--window Q1=n-m:j-k" in err and not (tmp_path / "x.csv").exists()
    got = _recover_rows(
        [
            str(tmp_path / "bare"),
            *opts,
            "--timestamps",
            str(std / "truth.csv"),
            "--window",
            "Q1=41-122:48-143",
            "--window",
            "Q2=20-119:30-159",
        ],
        tmp_path / "y.csv",
    )
    _same_rows(got, want)
    assert got[0]["window_Q1"] and got[0]["window_Q1"] == want[0]["window_Q1"]


@pytest.mark.parametrize(
    "setup, args, msg",
    [
        # two files of one frame number, named both
        (
            lambda d: [
                (d / "Q2").mkdir(),
                *[
                    gio.write_frame(d / "Q2" / n, np.zeros((165, 192), np.uint8))
                    for n in ("a_1.png", "a_2.png", "a_01.png")
                ],
            ],
            ["{d}"],
            "{d}/Q2: a_01.png and a_1.png are both frame 1",
        ),
        # a video that cannot be opened
        (
            lambda d: (d / "Q2.avi").write_bytes(b"not a video at all" * 100),
            ["{d}"],
            "{d}/Q2.avi: cannot be opened as a video",
        ),
        # a timestamps file with a bad row, and one that misses a frame
        (
            lambda d: (d / "ts.csv").write_text("frame,t_s\n0,0\n1,0.1\n2,0.05\n"),
            ["{d}", "--timestamps", "{d}/ts.csv"],
            "{d}/ts.csv: row 4: frame 2 at t_s = 0.05, not after frame 1",
        ),
        (
            lambda d: (d / "ts.csv").write_text("frame,t_s\n0,0\n1,0.1\n"),
            ["{d}", "--timestamps", "{d}/ts.csv"],
            "{d}/ts.csv: no row for frame 2",
        ),
        # a sensor the rig does not have, a path that does not exist, a malformed --sensor
        (
            None,
            ["{d}", "--sensor", "Q3=Q1"],
            "--sensor Q3=...: the rig patent-dual has no sensor 'Q3' (sensors: Q1, Q2)",
        ),
        (
            None,
            ["{d}", "--sensor", "Q1=nope"],
            "sensor Q1: {d}/nope: no such file or folder (a relative path is taken from DIR",
        ),
        (None, ["{d}", "--sensor", "Q1"], "--sensor 'Q1': expected NAME=PATH"),
        (None, ["{d}", "--sensor", "Q1=Q1", "--sensor", "Q1=Q2"], "--sensor Q1= given twice"),
        (None, ["{d}", "--window", "Q7=0-9:0-9"], "the rig patent-dual has no sensor 'Q7'"),
        (
            None,
            ["{d}", "--window", "Q1=0-200:0-9"],
            "--window Q1=0-200:0-9: rows 0-200, columns 0-9 exceeds the 192 x 165",
        ),
        (None, ["{d}", "--fps", "30", "--timestamps", "{d}/t.csv"], "--fps and --timestamps both"),
        (None, [], "recover needs a folder DIR or --sensor NAME=PATH"),
        # a sensor folder and a video of the same sensor; names of two patterns; a single image as a path
        (
            lambda d: _write_video(d / "Q1.mkv", [np.zeros((164, 192), np.uint8)]),
            ["{d}"],
            "{d}: sensor Q1 has 2 sources (Q1, Q1.mkv); choose one with --sensor Q1=PATH",
        ),
        (
            lambda d: gio.write_frame(d / "Q1" / "calib_3.png", np.zeros((165, 192), np.uint8)),
            ["{d}"],
            "{d}/Q1: file names of 2 patterns",
        ),
        (None, ["{d}", "--sensor", "Q1=Q1/000000.png"], "a single image; a sensor's path is a folder"),
    ],
)
def test_frame_source_errors(tmp_path, capsys, setup, args, msg):
    d = tmp_path / "rec"
    (d / "Q1").mkdir(parents=True)
    for i in range(3):
        gio.write_frame(d / "Q1" / f"{i:06d}.png", np.zeros((165, 192), np.uint8))
    if setup is not None:
        setup(d)
    out = tmp_path / "p.csv"
    assert (
        main(["recover", *[a.format(d=d) for a in args], "--rig", "patent-dual", "--out", str(out), "--no-progress"])
        == 2
    )
    err = capsys.readouterr().err
    assert err.startswith("gridvision: error: ") and msg.format(d=d) in err, err
    assert not out.exists()
