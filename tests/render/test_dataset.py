"""Dataset generation end to end through the library API and the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

from gridvision.cli import main
from gridvision.io import files as gio
from gridvision.motion.trajectory import random_cone
from gridvision.render.dataset import render_dataset, render_workers
from gridvision.rig.spec import Window, preset


def test_render_dataset_layout_and_content(tmp_path):
    rig = preset("patent-dual")
    tr = random_cone(5, 45, seed=1)
    s = render_dataset(rig, tr, tmp_path / "ds", windows={"Q2": Window(10, 99, 20, 119)})
    root = tmp_path / "ds"
    assert s.frames == 5
    meta = gio.read_dataset_meta(root)
    assert meta["frames"] == 5 and [x["window"] for x in meta["sensors"]] == ["0-164:0-191", "10-99:20-119"]
    assert gio.read_frame(gio.frame_path(root, "Q1", 4)).shape == (165, 192)
    assert gio.read_frame(gio.frame_path(root, "Q2", 4)).shape == (90, 100)
    _, _, R = gio.read_truth(root / "truth.csv")
    assert np.allclose(R, tr.R_stator_from_rotor, atol=1e-9)
    from gridvision.rig.spec import load_rig

    assert load_rig(root / "rig.toml") == rig
    assert (root / "schema.md").read_text().startswith("# gridvision dataset schema")


def test_workers_give_identical_frames(tmp_path):
    import dataclasses

    from gridvision.rig.spec import NoiseSpec

    rig = dataclasses.replace(preset("patent-single"), noise=NoiseSpec(read_noise_dn=2.0, seed=3))
    tr = random_cone(20, 45, seed=2)
    render_dataset(rig, tr, tmp_path / "a", workers=1)
    render_dataset(rig, tr, tmp_path / "b", workers=2)
    for i in range(20):
        a = gio.read_frame(gio.frame_path(tmp_path / "a", "Q1", i))
        b = gio.read_frame(gio.frame_path(tmp_path / "b", "Q1", i))
        assert np.array_equal(a, b)


def test_cli_render_and_force(tmp_path, capsys):
    out = tmp_path / "cli"
    assert (
        main(
            [
                "render",
                "--rig",
                "patent-single",
                "--trajectory",
                "demo",
                "--out",
                str(out),
                "--no-progress",
                "--window",
                "Q1=40-120:50-150",
            ]
        )
        == 0
    )
    meta = json.loads((out / "dataset.json").read_text())
    assert meta["sensors"][0]["window"] == "40-120:50-150" and "--window" in meta["command"]
    # an existing folder is not overwritten without --force
    assert main(["render", "--out", str(out), "--no-progress"]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert main(["render", "--out", str(out), "--no-progress", "--force"]) == 0
    assert json.loads((out / "dataset.json").read_text())["rig"] == "patent-dual"


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--rig", "{bad}"], "bad.toml: grid.spacing: unknown key"),
        (["--trajectory", "nope"], "built-in name"),
        (["--window", "1-2"], "ROWS:COLS"),
        (["--window", "Q9=1-2:3-4"], "unknown sensor 'Q9'"),
        (["--window", "0-200:0-10"], "exceeds"),
    ],
)
def test_cli_bad_input_is_one_clear_error(tmp_path, capsys, args, msg):
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid]\nspacing = 3\n")
    args = [a.replace("{bad}", str(bad)) for a in args]
    assert main(["render", "--out", str(tmp_path / "o"), "--no-progress", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gridvision: error:") and msg in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_interrupted_render_leaves_nothing_that_looks_complete(tmp_path):
    # kill a long render part-way: no DIR appears, only a hidden partial folder
    import signal
    import time

    out = tmp_path / "long"
    p = subprocess.Popen(
        [sys.executable, "-m", "gridvision.cli", "render", "--trajectory", "table2", "--out", str(out), "--no-progress"]
    )
    deadline = time.time() + 60
    while time.time() < deadline and not any(tmp_path.glob(".long.partial-*/Q1/000020.png")):
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not out.exists()
    assert not any((d / "dataset.json").exists() for d in tmp_path.glob(".long.partial-*"))


@pytest.mark.slow
def test_cli_pattern_export_and_demo(tmp_path, capsys):
    assert main(["pattern", "export", "--out", str(tmp_path / "p"), "--deg-per-px", "0.2"]) == 0
    assert (tmp_path / "p" / "texture.png").exists() and (tmp_path / "p" / "grid.toml").exists()
    assert main(["demo", "--out", str(tmp_path / "demo")]) == 0
    out = capsys.readouterr().out
    assert "rendered 151 frames x 2 sensors" in out
    # the report: tracked frames all ok, acquired frames honestly ambiguous (plain grid)
    assert "151 ok, 0 ambiguous, 0 lost" in out and "0 ok, 151 ambiguous" in out


def test_renderer_refuses_a_sensor_too_big_for_memory(monkeypatch):
    import dataclasses
    import tracemalloc

    from gridvision.core import resources as _resources
    from gridvision.render import RigRenderer

    base = preset("patent-single")
    rig = dataclasses.replace(base, sensors=(dataclasses.replace(base.sensors[0], width_px=4096, height_px=4096),))
    need = _resources.render_bytes(rig)
    assert need > 4096 * 4096 * 4 * 300  # several GiB: hundreds of bytes per sample
    monkeypatch.setattr(_resources, "available_memory_bytes", lambda: 2 << 30)
    tracemalloc.start()
    try:
        with pytest.raises(_resources.ResourceError) as exc:
            RigRenderer(rig)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20  # refused before allocating
    assert f"about {_resources.format_bytes(need)} of memory; 2.0 GiB is available" in str(exc.value)
    assert "Q1 4096 x 4096 px, 4 samples per pixel" in str(exc.value)
    # a window is what gets rendered: a small one fits
    RigRenderer(rig, windows={"Q1": Window(0, 99, 0, 99)}).close()


def test_render_workers_are_clamped_to_cpus_chunks_and_memory(tmp_path, monkeypatch):
    from gridvision.core import resources as _resources

    rig = preset("patent-single")
    monkeypatch.setattr(_resources, "usable_cpus", lambda: 2)
    s = render_dataset(rig, random_cone(5, 45, seed=1), tmp_path / "a", workers=1000)
    assert s.workers == 1  # 5 frames are one chunk of 16
    monkeypatch.setattr(_resources, "usable_cpus", lambda: 64)
    one = _resources.render_bytes(rig, {"Q1": Window.full(192, 165)})
    monkeypatch.setattr(_resources, "available_memory_bytes", lambda: int(2.5 * one))
    assert render_workers(rig, {}, 1000, 3) == 2  # 3 chunks, but memory for 2 renderers
    assert render_workers(rig, {}, 1000, 1) == 1
    monkeypatch.setattr(_resources, "available_memory_bytes", lambda: int(10.5 * one))
    assert render_workers(rig, {}, 1000, 40) == 10
    monkeypatch.setattr(_resources, "usable_cpus", lambda: 4)
    assert render_workers(rig, {}, 1000, 40) == 4
