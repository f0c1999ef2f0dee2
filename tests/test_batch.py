"""Batch recovery over folders: the CLI, bad frames, atomic output, parallel chunks."""

import csv
import dataclasses

import numpy as np
import pytest

from gridvision import conventions as cv
from gridvision import io as gio
from gridvision.batch import pose_columns, recover_folder
from gridvision.cli import main
from gridvision.dataset import render_dataset
from gridvision.rig import NoiseSpec, preset
from gridvision.trajectory import table2

from tolerances import CHUNK_VS_ONE_WORKER_DEG, NOISY_MAX_DEG, SINGLE_SENSOR_MAX_DEG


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
    assert main(["recover", str(dataset), "--rig", str(dataset / "rig.toml"), "--out", str(out),
                 "--init", "truth", "--no-progress"]) == 0
    rows, err = errors(out, dataset / "truth.csv")
    assert list(rows[0]) == pose_columns(preset("patent-dual"))
    assert all(r["status"] == "ok" for r in rows) and np.nanmax(err) < NOISY_MAX_DEG
    assert all(int(r["nodes_Q1"]) >= 1 and r["window_Q1"] for r in rows)
    assert float(rows[0]["readout_fps_Q1"]) > 400  # quarter window
    assert f"{len(rows)} ok" in capsys.readouterr().out


def test_cli_recover_absolute_and_quaternion_init(dataset, tmp_path):
    out = tmp_path / "abs.csv"
    # every frame ambiguous, none ok: the CSV is written and the exit status says so (3)
    assert main(["recover", str(dataset), "--rig", "patent-dual", "--out", str(out), "--no-progress"]) == 3
    rows, _ = errors(out, dataset / "truth.csv")
    assert all(r["status"] == "ambiguous" and float(r["spin_ambiguity_deg"]) == 5 for r in rows)
    # a quaternion start says nothing of the velocity: at 30 fps a rig rated 360 deg/s could
    # have turned a whole cell by frame 1, so the identity is not settled ...
    out2 = tmp_path / "q.csv"
    assert main(["recover", str(dataset), "--rig", "patent-dual", "--out", str(out2), "--no-progress",
                 "--init", "1,0,0,0", "--full-frame", "--solver", "patent"]) == 0
    rows, err = errors(out2, dataset / "truth.csv")
    assert rows[0]["status"] == "ok" and all(r["status"] == "ambiguous" for r in rows[1:])
    assert "one-cell jump" in rows[1]["reason"]
    # ... unless the user says the joint starts at rest (it does: Table 2 starts with a dwell)
    out2 = tmp_path / "q2.csv"
    assert main(["recover", str(dataset), "--rig", "patent-dual", "--out", str(out2), "--no-progress",
                 "--init", "1,0,0,0", "--start-at-rest", "--full-frame", "--solver", "patent"]) == 0
    rows, err = errors(out2, dataset / "truth.csv")
    assert all(r["status"] == "ok" and r["solver"] == "patent" for r in rows) and np.nanmax(err) < NOISY_MAX_DEG
    assert all(float(r["protection_deg"]) >= e for r, e in zip(rows, err))
    assert rows[0]["window_Q1"] == "0-164:0-191"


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
    assert rows[5]["status"] == "ok" and "expected 192 x 165" in rows[5]["reason"]   # Q2 carried it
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


def test_parallel_chunks_are_stitched(one_and_two_workers):
    (a, ra, ea), (b, rb, eb) = one_and_two_workers
    assert b.frames == a.frames == len(rb) == len(ra) and b.counts == a.counts
    assert [r["status"] for r in rb] == ["ok"] * len(rb) and np.nanmax(eb) < NOISY_MAX_DEG
    pose = gio.TRUTH_COLUMNS[2:15]
    for x, y in zip(ra, rb):
        # row by row what one worker wrote: frame, time, status, reason, points, nodes,
        # windows, grid elements, residuals, standard deviations, protection level, readout rate ...
        assert {k: v for k, v in x.items() if k not in pose + _STITCH_MAY_DIFFER} == \
            {k: v for k, v in y.items() if k not in pose + _STITCH_MAY_DIFFER}
        # ... and the same pose
        qa, qb = (cv.matrix_from_quat_wxyz(np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")])) for r in (x, y))
        assert np.rad2deg(cv.angle_between_rotations(qa, qb)) < CHUNK_VS_ONE_WORKER_DEG
    # the second chunk's identity came across the boundary by continuity
    assert any(r["identity"] == "continuity" for r in rb) and not any(r["identity"] == "continuity" for r in ra)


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
    assert all(cv.angle_between_rotations(e.R_stator_from_rotor, R) < np.deg2rad(SINGLE_SENSOR_MAX_DEG)
               for e, R in zip(res, traj.R_stator_from_rotor[:6]))
    assert res[0].windows["Q1"].shape == (82, 96)   # the quarter window inside the full frame
