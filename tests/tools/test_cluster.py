"""The Dask engine (gridvision.tools.cluster): --scheduler, results in order and equal to one process's,
retries, a worker killed mid-run, render / recover / bench on a LocalCluster of 2 worker processes."""

import csv
import dataclasses
import io
import os
import signal
import sys
import threading
import time

import numpy as np
import pytest

from gridvision.cli import main
from gridvision.core import conventions as cv
from gridvision.encoder.batch import recover_folder
from gridvision.io import files as gio
from gridvision.motion.trajectory import random_cone, table2
from gridvision.render.dataset import render_dataset
from gridvision.rig.spec import NoiseSpec, preset
from gridvision.tools.cluster import (
    AUTO_MIN_ITEMS,
    ClusterError,
    Engine,
    InProcess,
    open_engine,
    parse_scheduler,
    resolve,
)

from tolerances import CHUNK_VS_ONE_WORKER_DEG

pytest.importorskip("distributed")
cloudpickle = pytest.importorskip("cloudpickle")
# the helper tasks below travel to the workers by value (the workers cannot import this file)
cloudpickle.register_pickle_by_value(sys.modules[__name__])


#: one worker runs this file: it starts the LocalCluster (two worker processes) and renders the
#: dataset once, rather than each pytest worker starting its own cluster beside the other's
pytestmark = pytest.mark.xdist_group("cluster-engine")


@pytest.fixture(scope="module")
def engine():
    """A LocalCluster of two single-threaded worker processes (processes=True)."""
    with Engine.open("local", workers=2) as eng:
        assert eng.workers == 2 and eng.cluster is not None
        yield eng


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """The paper's Table 2 XY group at 30 fps (196 frames x 2 sensors), noisy."""
    root = tmp_path_factory.mktemp("cl") / "xy"
    rig = dataclasses.replace(preset("patent-dual"), noise=NoiseSpec(read_noise_dn=2.0, seed=4))
    render_dataset(rig, table2(("XY",), frame_rate_hz=30.0), root)
    return root


def rows_of(path):
    return list(csv.DictReader(open(path)))


# --------------------------------------------------------------------------- --scheduler


def test_scheduler_values_are_checked():
    assert [
        parse_scheduler(s)
        for s in ("auto", "none", "local", "tcp://10.0.0.5:8786", "tls://[::1]:8786", "tcp://sched-1.lab:1")
    ] == ["auto", "none", "local", "tcp://10.0.0.5:8786", "tls://[::1]:8786", "tcp://sched-1.lab:1"]
    for bad in ("", "dask", "tcp://host", "tcp://host:0", "tcp://host:70000", "http://host:8786", "host:8786"):
        with pytest.raises(ValueError, match="expected auto, none, local or tcp://HOST:PORT"):
            parse_scheduler(bad)


def test_auto_stays_in_this_process_for_small_jobs(monkeypatch):
    from gridvision.core import resources as _resources

    monkeypatch.setattr(_resources, "usable_cpus", lambda: 8)
    n = AUTO_MIN_ITEMS["recover"]
    assert resolve("auto", None, n - 1, "recover") == "none"  # too small to repay a cluster's start
    assert resolve("auto", None, n, "recover") == "local"
    assert resolve("auto", 1, 10 * n, "recover") == "none"  # --workers 1: this process
    assert resolve("auto", 4, n, "recover") == "local"
    assert resolve("none", None, 10 * n, "recover") == "none"
    assert resolve("local", None, 1, "recover") == "local"  # asked for: always
    assert resolve("tcp://h:8786", None, 1, "render") == "tcp://h:8786"
    assert open_engine("auto", None, 10, "render") is None
    monkeypatch.setattr(_resources, "usable_cpus", lambda: 1)
    assert resolve("auto", None, 10 * n, "recover") == "none"  # one CPU: nothing to spread over


def test_cli_refuses_a_bad_scheduler(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["recover", "x", "--rig", "patent-dual", "--out", "p.csv", "--scheduler", "tcp://nohost"])
    assert exc.value.code == 2
    assert (
        "argument --scheduler: expected auto, none, local or tcp://HOST:PORT, got 'tcp://nohost'"
        in capsys.readouterr().err
    )


def test_an_unreachable_scheduler_is_one_clear_error():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    t0 = time.perf_counter()
    with pytest.raises(ClusterError, match=f"tcp://127.0.0.1:{port}: no Dask scheduler answered"):
        Engine.open(f"tcp://127.0.0.1:{port}", timeout_s=1.0)
    assert time.perf_counter() - t0 < 15


def test_an_existing_cluster_by_its_address(engine):
    with Engine.open(engine.cluster.scheduler_address) as other:
        assert other.cluster is None and other.workers == 2
        assert list(other.map_ordered(pow, [(2, k) for k in range(6)], name="pow")) == [1, 2, 4, 8, 16, 32]
    assert engine.workers == 2  # closing the client left the cluster alone


# --------------------------------------------------------------------------- map_ordered


def _slow_square(i):
    import random
    import time

    time.sleep(random.Random(i).uniform(0.0, 0.05))  # finish out of order
    return i * i


def _flaky(flag_dir, i):
    """Raises on its first run (a file marks it), then returns i."""
    import pathlib

    mark = pathlib.Path(flag_dir) / f"{i}.tried"
    if not mark.exists():
        mark.write_text("x")
        raise RuntimeError(f"transient failure of task {i}")
    return i


def _always_fails(i):
    raise ValueError(f"task {i}: bad input")


def test_results_come_in_job_order(engine):
    assert list(engine.map_ordered(_slow_square, [(i,) for i in range(40)], name="sq")) == [i * i for i in range(40)]
    done = list(engine.map_ordered(_slow_square, [(i,) for i in range(40)], name="sq", ordered=False))
    assert sorted(done) == [i * i for i in range(40)]
    # submitted a few at a time (what the scheduler holds stays bounded): the same results
    jobs = ((i,) for i in range(45))  # a generator: taken as the batches go in
    assert list(engine.map_ordered(_slow_square, jobs, name="sq", batch=7)) == [i * i for i in range(45)]
    done = list(engine.map_ordered(_slow_square, [(i,) for i in range(45)], name="sq", ordered=False, batch=7))
    assert sorted(done) == [i * i for i in range(45)]
    assert list(InProcess().map_ordered(_slow_square, [(i,) for i in range(5)])) == [0, 1, 4, 9, 16]


def test_a_failing_task_is_retried_and_a_lasting_error_raised(engine, tmp_path):
    assert list(engine.map_ordered(_flaky, [(i,) for i in range(4)], shared=(str(tmp_path),), retries=1)) == [
        0,
        1,
        2,
        3,
    ]
    assert len(list(tmp_path.glob("*.tried"))) == 4  # each failed once, then ran again
    with pytest.raises(ValueError, match=r"task \d: bad input"):
        list(engine.map_ordered(_always_fails, [(i,) for i in range(3)], retries=1))
    assert engine.workers == 2  # the cluster goes on


def test_dask_progress_is_drawn(engine):
    from gridvision.tools.cluster import _StderrBar

    buf = io.StringIO()
    futs = [engine.client.submit(_slow_square, i, pure=False) for i in range(6)]
    bar = _StderrBar(engine.client, futs, "squares", buf)
    engine.client.gather(futs)
    bar.wait(5.0)
    assert "squares [" in buf.getvalue() and "100% (6/6 tasks" in buf.getvalue()


# --------------------------------------------------------------------------- recover, render, bench


@pytest.mark.slow
def test_recover_on_the_cluster_equals_one_process(engine, dataset, tmp_path):
    rig = preset("patent-dual")
    # the same chunks, tracked on the cluster and one after another here: the same file, byte for byte
    a, ea = recover_folder(dataset, rig, tmp_path / "a.csv", init="truth", engine=engine, chunk_frames=40)
    b, eb = recover_folder(dataset, rig, tmp_path / "b.csv", init="truth", engine=InProcess(), chunk_frames=40)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert a.counts == b.counts and len(ea) == len(eb) == a.frames
    # two workers: two chunks, as the process pool of --workers 2 cuts them
    c, _ = recover_folder(dataset, rig, tmp_path / "c.csv", init="truth", engine=engine, keep=False)
    d, _ = recover_folder(dataset, rig, tmp_path / "d.csv", init="truth", workers=2)
    assert (tmp_path / "c.csv").read_bytes() == (tmp_path / "d.csv").read_bytes()
    # against one tracker over every frame: what the stitch may change (how the identity was
    # settled), and the poses within the chunk tolerance
    one, _ = recover_folder(dataset, rig, tmp_path / "one.csv", init="truth")
    ra, r1 = rows_of(tmp_path / "a.csv"), rows_of(tmp_path / "one.csv")
    assert [r["frame"] for r in ra] == [r["frame"] for r in r1] == [str(i) for i in range(one.frames)]
    assert [r["status"] for r in ra] == [r["status"] for r in r1] == ["ok"] * one.frames
    assert any(r["identity"] == "continuity" for r in ra)
    for x, y in zip(ra, r1):
        qa, qb = (cv.matrix_from_quat_wxyz(np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")])) for r in (x, y))
        assert np.rad2deg(cv.angle_between_rotations(qa, qb)) < CHUNK_VS_ONE_WORKER_DEG


@pytest.mark.slow
def test_a_worker_killed_mid_run_loses_and_doubles_no_frame(engine, dataset, tmp_path):
    """SIGKILL one worker process while it tracks a chunk: its chunks are run again elsewhere
    (the nanny starts a new worker); every frame is written once, in order, as one process
    writes it."""
    rig = preset("patent-dual")
    ref, _ = recover_folder(dataset, rig, tmp_path / "ref.csv", init="truth", engine=InProcess(), chunk_frames=8)
    pids_before = engine.worker_pids()
    seen = {}

    def killer():
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and "pid" not in seen:
            busy = {
                w: ks
                for w, ks in engine.client.processing().items()
                if any(str(k).startswith("recover-chunk-") for k in ks)
            }
            if busy:
                w = sorted(busy)[0]
                seen.update(worker=w, tasks=list(busy[w]), pid=pids_before[w])
                os.kill(pids_before[w], signal.SIGKILL)
                seen["t"] = time.monotonic()
                return
            time.sleep(0.002)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    s, _ = recover_folder(dataset, rig, tmp_path / "run.csv", init="truth", engine=engine, chunk_frames=8, keep=False)
    t_done = time.monotonic()
    th.join(5)
    assert "pid" in seen and seen["tasks"], "no chunk was running to be killed"
    assert seen["t"] < t_done  # the kill came before the run ended
    rows = rows_of(tmp_path / "run.csv")
    assert [int(r["frame"]) for r in rows] == list(range(ref.frames))  # each frame once, in order
    assert (tmp_path / "run.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()
    assert s.counts == ref.counts
    # the killed process is gone and the cluster is back to two workers
    t_end = time.monotonic() + 30
    while engine.workers < 2 and time.monotonic() < t_end:
        time.sleep(0.1)
    assert engine.workers == 2 and seen["pid"] not in engine.worker_pids().values()


def test_render_on_the_cluster_writes_the_same_files(engine, tmp_path):
    rig = dataclasses.replace(preset("patent-dual"), noise=NoiseSpec(read_noise_dn=2.0, seed=3))
    tr = random_cone(70, 45, seed=2)
    render_dataset(rig, tr, tmp_path / "a")
    s = render_dataset(rig, tr, tmp_path / "b", engine=engine)
    assert s.workers == 2 and s.frames == 70
    for name in ("Q1", "Q2"):
        for i in range(70):
            assert (
                gio.frame_path(tmp_path / "a", name, i).read_bytes()
                == gio.frame_path(tmp_path / "b", name, i).read_bytes()
            )
    for f in ("truth.csv", "rig.toml", "dataset.json"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()


@pytest.mark.slow
def test_bench_on_the_cluster_gives_the_cases_of_one_process(engine):
    from gridvision.tools.bench import run_bench
    from gridvision.tools.cluster import bench_on

    rig = preset("patent-dual")
    suites = ("sensors", "window")
    here = run_bench(rig, suites, quick=True)
    there = bench_on(engine, rig, suites, quick=True)
    timing = ("render_fps", "recover_fps")

    def strip(cases):
        return [{k: v for k, v in c.as_dict().items() if k not in timing} for c in cases]

    assert [(c.suite, c.case) for c in there["cases"]] == [(c.suite, c.case) for c in here["cases"]]
    assert strip(there["cases"]) == strip(here["cases"])


@pytest.mark.slow
def test_cli_recover_and_render_with_a_local_cluster(dataset, tmp_path, capsys):
    args = ["recover", str(dataset), "--rig", "patent-dual", "--init", "truth", "--no-progress", "--workers", "2"]
    assert main(args + ["--out", str(tmp_path / "dask.csv"), "--scheduler", "local"]) == 0
    assert "recover on Dask (local, 2 workers)" in capsys.readouterr().err
    assert main(args + ["--out", str(tmp_path / "pool.csv"), "--scheduler", "none"]) == 0
    assert "on Dask" not in capsys.readouterr().err
    assert (tmp_path / "dask.csv").read_bytes() == (tmp_path / "pool.csv").read_bytes()
    assert (
        main(["render", "--out", str(tmp_path / "r"), "--no-progress", "--scheduler", "local", "--workers", "2"]) == 0
    )
    assert "render on Dask (local, 2 workers)" in capsys.readouterr().err
    assert len(list((tmp_path / "r" / "Q1").glob("*.png"))) == len(rows_of(tmp_path / "r" / "truth.csv"))
