"""A cluster whose scheduler and workers run in other directories (issue 21): ``recover
--scheduler tcp://...`` with the recording and the rig given as relative paths gives the frames
and poses of one process.  The scheduler and two worker processes are started as a user starts
them (``dask scheduler``, ``dask worker``), on the loopback interface only, and stopped at the
end whatever happens."""

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import gridvision
from gridvision.cli import main
from gridvision.core import conventions as cv
from gridvision.motion.trajectory import table2
from gridvision.render.dataset import render_dataset
from gridvision.rig import NoiseSpec, preset, rig_to_toml

pytest.importorskip("distributed")

#: how long the scheduler and the workers may take to come up (s)
START_S = 60.0


def _dask():
    exe = Path(sys.executable).with_name("dask")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "dask"]


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=15)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """``dask scheduler`` and ``dask worker --nworkers 2`` started in a directory of their own;
    yields the scheduler's address."""
    elsewhere = tmp_path_factory.mktemp("cluster-cwd")
    sched_file = elsewhere / "scheduler.json"
    env = dict(os.environ)
    # the workers import the gridvision under test (not whatever the venv's editable install names)
    env["PYTHONPATH"] = str(Path(gridvision.__file__).resolve().parent.parent)
    env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    common = dict(
        cwd=elsewhere,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=open(elsewhere / "dask.log", "w"),
        start_new_session=True,
    )
    procs = [
        subprocess.Popen(
            [
                *_dask(),
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sched_file),
            ],
            **common,
        )
    ]
    try:
        t0 = time.monotonic()
        while not sched_file.exists() and time.monotonic() - t0 < START_S:
            assert procs[0].poll() is None, (elsewhere / "dask.log").read_text()
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(
            subprocess.Popen(
                [
                    *_dask(),
                    "worker",
                    "--scheduler-file",
                    str(sched_file),
                    "--nworkers",
                    "2",
                    "--nthreads",
                    "1",
                    "--host",
                    "127.0.0.1",
                    "--no-dashboard",
                    "--local-directory",
                    str(elsewhere / "work"),
                ],
                **common,
            )
        )
        from distributed import Client

        with Client(address, timeout=START_S) as c:
            c.wait_for_workers(2, timeout=START_S)
            # the workers really run elsewhere, and import this tree's gridvision
            cwds = c.run(os.getcwd)
            assert all(Path(d).resolve() == elsewhere.resolve() for d in cwds.values()), cwds
            files = c.run(lambda: __import__("gridvision").__file__)
            assert all(f == gridvision.__file__ for f in files.values()), files
        yield address
    finally:
        _stop(procs[::-1])


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory):
    """The user's directory: a recording ``rec/`` (Table 2 X and XYz, 30 fps, noisy) and ``my-rig.toml``."""
    d = tmp_path_factory.mktemp("user")
    rig = dataclasses.replace(preset("patent-dual"), noise=NoiseSpec(read_noise_dn=2.0, seed=4))
    render_dataset(rig, table2(("X", "XYz"), frame_rate_hz=30.0, dwell_s=0.2, transition_s=0.6), d / "rec")
    (d / "my-rig.toml").write_text(rig_to_toml(preset("patent-dual")))
    return d


def _rows(path):
    return list(csv.DictReader(open(path)))


@pytest.mark.slow
def test_recover_with_relative_paths_on_workers_elsewhere_equals_one_process(cluster, user_dir, monkeypatch, capsys):
    monkeypatch.chdir(user_dir)
    args = ["recover", "rec", "--rig", "my-rig.toml", "--init", "truth", "--no-progress", "--force"]
    assert main([*args, "--out", "dask.csv", "--scheduler", cluster]) == 0
    err = capsys.readouterr().err
    assert "on Dask" in err and "2 workers" in err, err
    assert main([*args, "--out", "one.csv", "--scheduler", "none"]) == 0
    dask, one = _rows("dask.csv"), _rows("one.csv")
    n = len(one)
    assert n > 60
    assert [r["frame"] for r in dask] == [r["frame"] for r in one] == [str(i) for i in range(n)]
    assert [r["status"] for r in dask] == [r["status"] for r in one] == ["ok"] * n, {
        r["reason"] for r in dask if r["status"] != "ok"
    }
    q = lambda r: cv.matrix_from_quat_wxyz(np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")]))  # noqa: E731
    diff = np.array([np.rad2deg(cv.angle_between_rotations(q(a), q(b))) for a, b in zip(dask, one)])
    # two workers: two chunks (batch.recover_folder's bounds); the first chunk is one process's own run
    boundary = int(np.linspace(0, n, 3).astype(int)[1])
    assert np.all(diff[:boundary] == 0.0)
    # the second chunk starts from an acquisition, so its first frames sample the images at other
    # predicted sites: the poses differ by a fraction of either's protection level (measured
    # 2.6e-3 deg here, at a transition of the XYz motion; docs/cluster-paths.md)
    prot = np.minimum([float(r["protection_deg"]) for r in dask], [float(r["protection_deg"]) for r in one])
    print(
        f"chunk boundary at frame {boundary} of {n}: largest pose difference {diff.max():.3g} deg "
        f"(frame {int(np.argmax(diff))}), largest difference / protection level {np.max(diff / prot):.3g}"
    )
    assert diff[boundary:].max() > 0.0  # there was a boundary to measure
    assert np.all(diff <= 0.5 * prot)
