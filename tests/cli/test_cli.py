"""The command line: exit statuses, refusals before any work, one-line errors naming the file,
row or key (issue 8: no lost data, clear exits)."""

import csv
import json
import os
import shutil

import numpy as np
import pytest

from gridvision.cli import build_parser, main
from gridvision.core import resources as _resources
from gridvision.encoder.batch import RecoverSummary
from gridvision.io import files as gio


@pytest.fixture(scope="module")
def demo_ds(tmp_path_factory):
    """70 frames x 2 sensors of the built-in demo motion (about 1 s)."""
    root = tmp_path_factory.mktemp("cli") / "ds"
    assert main(["render", "--trajectory", "demo", "--out", str(root), "--no-progress"]) == 0
    return root


def _err(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def _fake_recover(monkeypatch, counts, seen=None):
    """Replace the recovery itself (not under test here) by one that writes a CSV and returns
    ``counts``."""
    import gridvision.encoder.batch

    def fake(root, rig, out_csv, *, workers=1, **kw):
        if seen is not None:
            seen["workers"] = workers
        gio.atomic_write_text(out_csv, "frame\n")
        return RecoverSummary(out_csv, sum(counts.values()), dict(counts), 0.0), []

    monkeypatch.setattr(gridvision.encoder.batch, "recover_folder", fake)


# --------------------------------------------------------------------------- exit statuses


@pytest.mark.parametrize(
    "counts, min_ok, rc",
    [
        ({"ok": 0, "ambiguous": 5, "lost": 5, "bad-image": 4}, None, 3),  # default: no ok frame
        ({"ok": 1, "ambiguous": 0, "lost": 13, "bad-image": 0}, None, 0),  # default: one ok frame is enough
        ({"ok": 0, "ambiguous": 14, "lost": 0, "bad-image": 0}, "0", 0),  # --min-ok 0 accepts anything
        ({"ok": 7, "ambiguous": 0, "lost": 7, "bad-image": 0}, "0.5", 0),
        ({"ok": 6, "ambiguous": 0, "lost": 8, "bad-image": 0}, "0.5", 3),
        ({"ok": 14, "ambiguous": 0, "lost": 0, "bad-image": 0}, "1", 0),
    ],
)
def test_recover_exit_status_follows_min_ok(demo_ds, tmp_path, capsys, monkeypatch, counts, min_ok, rc):
    _fake_recover(monkeypatch, counts)
    args = ["recover", str(demo_ds), "--rig", "patent-dual", "--out", str(tmp_path / "p.csv"), "--no-progress"]
    assert main(args + (["--min-ok", min_ok] if min_ok is not None else [])) == rc
    err = _err(capsys)
    if rc == 3:
        assert err.startswith("gridvision: ") and len(err.strip().splitlines()) == 1
        assert ("no frame of 14 was ok" in err) if min_ok is None else ("--min-ok" in err)
    else:
        assert err == ""


def test_recover_of_unusable_frames_exits_3_with_the_csv(tmp_path, capsys):
    # every frame unreadable: each row bad-image, the CSV is still written, exit status 3
    root = tmp_path / "junk"
    (root / "Q1").mkdir(parents=True)
    for i in range(3):
        (root / "Q1" / f"{i:06d}.png").write_bytes(b"not a png")
    out = tmp_path / "p.csv"
    assert (
        main(["recover", str(root), "--rig", "patent-single", "--out", str(out), "--no-progress", "--fps", "30"]) == 3
    )
    assert "no frame of 3 was ok (3 bad-image)" in _err(capsys)
    rows = list(csv.DictReader(out.open()))
    assert [r["status"] for r in rows] == ["bad-image"] * 3 and "not a readable image" in rows[0]["reason"]


def test_help_documents_exit_statuses(capsys):
    with pytest.raises(SystemExit):
        main(["recover", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    # recover's own note (issue 21: no longer one note for every command)
    assert (
        "--min-ok FRACTION" in out
        and "3 recover ran, but fewer frames were ok than --min-ok" in out
        and "--force" in out
    )


# --------------------------------------------------------------------------- nothing replaced without --force


def test_recover_refuses_to_replace_a_csv_or_a_folder_before_running(demo_ds, tmp_path, capsys, monkeypatch):
    import gridvision.encoder.batch

    def must_not_run(*a, **k):
        raise AssertionError("recover ran although its output was refused")

    monkeypatch.setattr(gridvision.encoder.batch, "recover_folder", must_not_run)
    out = tmp_path / "poses.csv"
    out.write_text("mine\n")
    base = ["recover", str(demo_ds), "--rig", "patent-dual", "--no-progress"]
    assert main(base + ["--out", str(out)]) == 2
    assert f"{out}: exists (use --force to replace it)" in _err(capsys)
    assert out.read_text() == "mine\n"
    folder = tmp_path / "results"
    folder.mkdir()
    for extra in ([], ["--force"]):  # a folder is never replaced by a CSV
        assert main(base + ["--out", str(folder), *extra]) == 2
        assert f"{folder}: is a folder; --out names the file to write" in _err(capsys)
    _fake_recover(monkeypatch, {"ok": 14, "ambiguous": 0, "lost": 0, "bad-image": 0})
    assert main(base + ["--out", str(out), "--force"]) == 0
    assert out.read_text() == "frame\n"


def test_recover_force_really_replaces(demo_ds, tmp_path):
    out = tmp_path / "poses.csv"
    out.write_text("old\n")
    rc = main(
        [
            "recover",
            str(demo_ds),
            "--rig",
            "patent-dual",
            "--out",
            str(out),
            "--no-progress",
            "--force",
            "--min-ok",
            "0",
        ]
    )
    assert rc == 0 and out.read_text().startswith("frame,t_s,status")


@pytest.mark.parametrize(
    "cmd",
    [
        ["bench", "--quick", "--suite", "table2"],
        ["incremental", "paper"],
        ["incremental", "simulate", "--trajectory", "demo"],
        ["render", "--trajectory", "demo", "--no-progress"],
        ["pattern", "export", "--deg-per-px", "1"],
        ["demo"],
    ],
)
def test_no_command_deletes_a_user_folder_without_force(tmp_path, capsys, cmd):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("precious")
    assert main([*cmd, "--out", str(out)]) == 2
    err = _err(capsys)
    assert err.startswith("gridvision: error:") and str(out) in err and "--force" in err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"] and (out / "notes.txt").read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]  # no partial folder left either


def test_every_output_command_has_force():
    p = build_parser()
    for cmd in (
        ["bench"],
        ["incremental", "paper"],
        ["incremental", "recover", "c.csv"],
        ["recover", "d", "--rig", "x"],
        ["demo"],
    ):
        assert p.parse_args([*cmd, "--out", "o", "--force"]).force


def test_demo_replaces_only_its_own_folder(tmp_path):
    from gridvision.tools import demo

    out = tmp_path / "demo"
    demo.check_out_dir(out)  # missing: fine
    out.mkdir()
    demo.check_out_dir(out)  # empty: fine
    (out / "poses_tracked.csv").write_text("x")
    with pytest.raises(FileExistsError, match="not a previous demo"):
        demo.check_out_dir(out)  # demo-like names but no marker and no demo frames
    (out / demo.MARKER).write_text("")
    demo.check_out_dir(out)  # the marker of an earlier demo
    # a demo written before the marker: only the demo's names, its frames rendered by the demo
    old = tmp_path / "old"
    (old / "frames").mkdir(parents=True)
    (old / "frames" / "dataset.json").write_text(json.dumps({"command": "gridvision demo --out old"}))
    demo.check_out_dir(old)
    (old / "thesis.tex").write_text("x")
    with pytest.raises(FileExistsError):
        demo.check_out_dir(old)
    demo.check_out_dir(old, force=True)


# --------------------------------------------------------------------------- refused arguments


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--fps", "nan"], "argument --fps: expected a finite number > 0, got 'nan'"),
        (["--fps", "-30"], "argument --fps: expected a finite number > 0, got '-30'"),
        (["--fps", "0"], "argument --fps: expected a finite number > 0"),
        (["--fps", "inf"], "argument --fps: expected a finite number > 0"),
        (["--min-ok", "1.5"], "argument --min-ok: expected a fraction 0..1"),
        (["--min-ok", "nan"], "argument --min-ok: expected a fraction 0..1"),
        (["--workers", "0"], "argument --workers: expected a whole number >= 1"),
    ],
)
def test_bad_numbers_are_refused_by_the_parser(tmp_path, capsys, args, msg):
    with pytest.raises(SystemExit) as exc:
        main(["recover", str(tmp_path), "--rig", "patent-dual", "--out", str(tmp_path / "p.csv"), *args])
    assert exc.value.code == 2 and msg in capsys.readouterr().err


@pytest.mark.parametrize(
    "init, msg",
    [
        ("nan,0,0,0", "quaternion (nan, 0, 0, 0) is not finite"),
        ("0,0,0,0", "quaternion (0, 0, 0, 0) is zero"),
        ("2,0,0,0", "has norm 2"),
        ("1,0,0", "expected truth, absolute, each or a quaternion"),
    ],
)
def test_bad_init_is_refused_up_front(demo_ds, tmp_path, capsys, init, msg):
    assert (
        main(["recover", str(demo_ds), "--rig", "patent-dual", "--out", str(tmp_path / "p.csv"), f"--init={init}"]) == 2
    )
    err = _err(capsys)
    assert msg in err and "--init" in err and not (tmp_path / "p.csv").exists()


def test_files_that_are_folders_or_binary_name_the_path(demo_ds, tmp_path, capsys):
    folder = tmp_path / "rigdir"
    folder.mkdir()
    binary = tmp_path / "rig.toml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    traj_dir = tmp_path / "motion.csv"
    traj_dir.mkdir()
    traj_bin = tmp_path / "bin.csv"
    traj_bin.write_bytes(b"\x00\xff\xfe\xfa")
    out = str(tmp_path / "o")
    for args, msg in [
        (["recover", str(demo_ds), "--rig", str(folder), "--out", out + ".csv"], f"{folder}: is a folder"),
        (["recover", str(demo_ds), "--rig", str(binary), "--out", out + ".csv"], f"{binary}: not a text TOML file"),
        (["render", "--rig", str(folder), "--out", out], f"{folder}: is a folder"),
        (["render", "--trajectory", str(traj_dir), "--out", out], f"{traj_dir}: is a folder"),
        (["render", "--trajectory", str(traj_bin), "--out", out], f"{traj_bin}: not a text trajectory CSV"),
        (["incremental", "recover", str(traj_bin), "--out", out + ".csv"], f"{traj_bin}: not a text counts CSV"),
        (["incremental", "simulate", "--rig", str(binary), "--out", out], f"{binary}: not a text TOML file"),
    ]:
        assert main(args) == 2, args
        err = _err(capsys)
        assert err.startswith("gridvision: error:") and msg in err, (args, err)
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.csv").exists()


def test_os_errors_are_one_line(tmp_path, capsys, monkeypatch):
    import gridvision.rig.spec

    def denied(path):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(gridvision.rig.spec, "load_rig", denied)
    assert main(["render", "--rig", "x.toml", "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert _err(capsys) == "gridvision: error: x.toml: Permission denied\n"


def test_bad_dataset_json_names_the_file(demo_ds, tmp_path, capsys):
    root = tmp_path / "ds"
    shutil.copytree(demo_ds, root)
    meta = json.loads((root / "dataset.json").read_text())
    base = ["recover", str(root), "--rig", "patent-dual", "--out", str(tmp_path / "p.csv"), "--no-progress"]
    for text, msg in [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "expected a JSON object"),
        (json.dumps({**meta, "frames": "14"}), "frames: expected a whole number"),
        (json.dumps({**meta, "sensors": [{"name": "Q1", "window": 5}]}), "sensors[0].window"),
        (json.dumps({**meta, "sensors": [{"name": "Q1", "window": "0-500:0-10"}]}), "exceeds"),
        (json.dumps({**meta, "frame_rate_hz": float("nan")}), "NaN"),
    ]:  # json.dumps writes NaN
        (root / "dataset.json").write_text(text)
        assert main(base) == 2, text
        err = _err(capsys)
        assert f"{root / 'dataset.json'}" in err and msg in err, err


def test_dataset_sensor_without_window_is_the_full_frame(demo_ds, tmp_path, capsys):
    from gridvision.encoder.batch import scan_folder
    from gridvision.rig.spec import Window, preset

    root = tmp_path / "ds"
    shutil.copytree(demo_ds, root)
    meta = json.loads((root / "dataset.json").read_text())
    for s in meta["sensors"]:
        del s["window"]
    (root / "dataset.json").write_text(json.dumps(meta))
    fs = scan_folder(root, preset("patent-dual"))
    assert fs.windows == {"Q1": Window.full(192, 165), "Q2": Window.full(192, 165)}
    rc = main(["recover", str(root), "--rig", "patent-dual", "--out", str(tmp_path / "p.csv"), "--no-progress"])
    assert rc in (0, 3) and (tmp_path / "p.csv").exists()
    _err(capsys)


def test_nan_quaternion_in_truth_names_the_row(demo_ds, tmp_path, capsys):
    root = tmp_path / "ds"
    shutil.copytree(demo_ds, root)
    lines = (root / "truth.csv").read_text().splitlines()
    cells = lines[3].split(",")
    cells[2] = "nan"  # qw of frame 2, line 4 of the file
    lines[3] = ",".join(cells)
    (root / "truth.csv").write_text("\n".join(lines) + "\n")
    assert main(["recover", str(root), "--rig", "patent-dual", "--out", str(tmp_path / "p.csv")]) == 2
    assert f"{root / 'truth.csv'}: row 4: quaternion (nan," in _err(capsys)


# --------------------------------------------------------------------------- workers, memory


def test_workers_are_clamped_to_cpus_and_frames(demo_ds, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(_resources, "usable_cpus", lambda: 3)
    seen = {}
    _fake_recover(monkeypatch, {"ok": 14, "ambiguous": 0, "lost": 0, "bad-image": 0}, seen)
    assert (
        main(["recover", str(demo_ds), "--rig", "patent-dual", "--out", str(tmp_path / "p.csv"), "--workers", "1000"])
        == 0
    )
    assert seen["workers"] == 3 and "--workers 1000 clamped to 3" in _err(capsys)
    monkeypatch.setattr(_resources, "usable_cpus", lambda: 256)
    assert (
        main(
            [
                "recover",
                str(demo_ds),
                "--rig",
                "patent-dual",
                "--out",
                str(tmp_path / "p.csv"),
                "--force",
                "--workers",
                "1000",
            ]
        )
        == 0
    )
    assert seen["workers"] == 70  # one frame each at most
    # render: no more processes than CPUs or 16-frame chunks (70 frames: five chunks, five processes)
    assert (
        main(["render", "--trajectory", "demo", "--out", str(tmp_path / "r"), "--no-progress", "--workers", "1000"])
        == 0
    )
    assert "--workers 1000 clamped to 5" in _err(capsys)


def test_sizes_beyond_memory_are_refused_with_the_figure(tmp_path, capsys, monkeypatch):
    import tracemalloc

    monkeypatch.setattr(_resources, "available_memory_bytes", lambda: 4 << 30)
    big = tmp_path / "big.toml"
    big.write_text("[[sensor]]\nname = 'Q1'\nwidth_px = 4096\nheight_px = 4096\n")
    motion = tmp_path / "long.toml"
    motion.write_text('[trajectory]\nkind = "constant_rate"\nduration_s = 100000.0\nframe_rate_hz = 1000000.0\n')
    tracemalloc.start()
    try:
        assert main(["render", "--rig", str(big), "--out", str(tmp_path / "a"), "--no-progress"]) == 2
        e1 = _err(capsys)
        assert main(["render", "--trajectory", str(motion), "--out", str(tmp_path / "b"), "--no-progress"]) == 2
        e2 = _err(capsys)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert "Q1 4096 x 4096 px, 4 samples per pixel" in e1 and "GiB of memory; 4.0 GiB is available" in e1
    assert f"{motion}: constant_rate trajectory: 100000 s at 1e+06 Hz (100000000001 frames)" in e2
    assert "TiB of memory; 4.0 GiB is available" in e2
    assert peak < 64 << 20  # refused before allocating
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


# --------------------------------------------------------------------------- frames of other depths and colour


def test_16_bit_and_colour_frames_recover_like_the_8_bit_ones(demo_ds, tmp_path, capsys):
    import cv2

    outs = {}
    for kind in ("8", "16", "rgb"):
        root = tmp_path / kind
        shutil.copytree(demo_ds, root)
        for p in sorted(root.glob("Q*/*.png")):
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if kind == "16":
                cv2.imwrite(str(p), img.astype(np.uint16) * 257)  # full-range 16-bit
            elif kind == "rgb":
                cv2.imwrite(str(p), np.dstack([img] * 3))
        out = tmp_path / f"{kind}.csv"
        assert (
            main(
                [
                    "recover",
                    str(root),
                    "--rig",
                    "patent-dual",
                    "--out",
                    str(out),
                    "--no-progress",
                    "--init",
                    "truth",
                    "--min-ok",
                    "0",
                ]
            )
            == 0
        )
        outs[kind] = list(csv.DictReader(out.open()))
    _err(capsys)
    keys = ("status", "qw", "qx", "qy", "qz", "points_Q1", "points_Q2")
    for kind in ("16", "rgb"):
        assert [[r[k] for k in keys] for r in outs[kind]] == [[r[k] for k in keys] for r in outs["8"]], kind
    assert "16-bit frame brought to the sensor's 8 bits as value >> 8" in outs["16"][0]["reason"]
    assert "colour frame (3 channels) converted to grey" in outs["rgb"][0]["reason"]


def test_outputs_get_the_users_umask(tmp_path):
    old = os.umask(0o002)
    try:
        assert main(["render", "--trajectory", "demo", "--out", str(tmp_path / "ds"), "--no-progress"]) == 0
        assert (
            main(
                [
                    "recover",
                    str(tmp_path / "ds"),
                    "--rig",
                    "patent-dual",
                    "--out",
                    str(tmp_path / "p.csv"),
                    "--no-progress",
                    "--min-ok",
                    "0",
                ]
            )
            == 0
        )
    finally:
        os.umask(old)
    mode = lambda p: p.stat().st_mode & 0o777  # noqa: E731
    root = tmp_path / "ds"
    assert mode(root) == 0o775 and mode(root / "Q1") == 0o775
    for p in (
        root / "truth.csv",
        root / "dataset.json",
        root / "rig.toml",
        root / "Q1" / "000000.png",
        tmp_path / "p.csv",
    ):
        assert mode(p) == 0o664, p
