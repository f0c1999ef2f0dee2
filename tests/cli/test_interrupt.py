"""Ctrl-C is clean everywhere (issue 21): ``render``, ``recover`` and ``calibrate`` interrupted
at several points of their work -- compiled kernels included -- end with exit 130, one line on
stderr and no traceback, and leave nothing partial behind.

Each command runs as a user runs it (a subprocess in its own process group, as a terminal's
foreground job) and gets SIGINT, as a terminal's Ctrl-C sends it, once the process has used a
given amount of CPU time (read from /proc: past the interpreter's start and the imports, and
the same point of the work whatever the machine's load)."""

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import gridvision

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads CPU time from /proc"),
]

SRC = str(Path(gridvision.__file__).resolve().parent.parent)
TICK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (its threads included)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def _due(pid: int, cwd, at) -> bool:
    """``at``: CPU seconds of the process (a number), ``(GLOB, N)``: N files matching GLOB under
    ``cwd``, or ``(GLOB, "bytes", N)``: N bytes in them (how far the work has come, whatever the
    machine's speed)."""
    if isinstance(at, tuple) and len(at) == 3:
        pattern, _, n = at
        return sum(f.stat().st_size for f in Path(cwd).glob(pattern) if f.is_file()) >= n
    if isinstance(at, tuple):
        pattern, n = at
        return sum(1 for _ in Path(cwd).glob(pattern)) >= n
    return _cpu_s(pid) >= at


def _interrupt(args, cwd, at_cpu_s, timeout_s: float = 600.0):
    """Run ``gridvision ARGS`` in ``cwd`` and send SIGINT to its process group once it has used
    ``at_cpu_s`` CPU seconds (or made the files :func:`_due` names).  Returns (returncode, stderr,
    whether it was still running)."""
    env = dict(os.environ, PYTHONPATH=SRC, PYOPENGL_PLATFORM="osmesa")
    # SIGINT back to its default in the child: a shell's background job would ignore it, and a
    # Python started with SIGINT ignored never raises KeyboardInterrupt
    p = subprocess.Popen(
        [sys.executable, "-m", "gridvision", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    t0 = time.monotonic()
    try:
        while p.poll() is None and not _due(p.pid, cwd, at_cpu_s) and time.monotonic() - t0 < timeout_s:
            time.sleep(0.02)
        running = p.poll() is None
        if running:
            os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return p.returncode, err, running


def _check_clean(rc, err, running, before, after, at):
    assert running, f"the command ended before {at} CPU s: nothing was interrupted"
    assert rc == 130, (at, rc, err[-2000:])
    assert "Traceback" not in err and "Error" not in err, (at, err[-2000:])
    assert err.strip().splitlines()[-1] == "gridvision: interrupted; nothing partial was left in place"
    assert after == before, (at, sorted(set(after) ^ set(before)))  # nothing new, nothing half-written


def _listing(d: Path) -> set:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """The paper's Table 2 at 60 fps (2,822 frames x 2 sensors), noisy: what recover and
    calibrate read."""
    from gridvision.motion.trajectory import table2
    from gridvision.render.dataset import render_dataset
    from gridvision.rig import NoiseSpec, preset

    d = tmp_path_factory.mktemp("intr")
    rig = dataclasses.replace(preset("patent-dual"), noise=NoiseSpec(read_noise_dn=2.0, seed=4))
    render_dataset(rig, table2(frame_rate_hz=60.0), d / "rec")
    return d


# CPU seconds at which to interrupt: just past the imports, and twice in the work (the
# renderer's and the tracker's compiled kernels); render also on a LocalCluster (2,822 frames:
# --scheduler auto starts one), whose worker processes must not print tracebacks either
# the later points by the frames written so far (of 2,822 x 2): CPU time at the end of the work
# differs between machines, and a SIGINT after it lands in the interpreter's exit
@pytest.mark.parametrize(
    "scheduler,at",
    [
        ("none", 2.5),
        ("none", (".out.partial-*/Q1/*.png", 300)),
        ("none", (".out.partial-*/Q1/*.png", 2000)),
        # on the cluster by the frames written too: this process's own CPU time stays low while
        # the workers render, and a quiet machine finished the render before it reached 3 s
        ("auto", (".out.partial-*/Q1/*.png", 200)),
    ],
)
def test_render_interrupted_is_clean(tmp_path, scheduler, at):
    before = _listing(tmp_path)
    rc, err, running = _interrupt(
        ["render", "--out", "out", "--trajectory", "table2", "--fps", "60", "--no-progress", "--scheduler", scheduler],
        tmp_path,
        at,
    )
    _check_clean(rc, err, running, before, _listing(tmp_path), at)
    assert ("on Dask" in err) == (scheduler == "auto")
    assert not (tmp_path / "out").exists()


#: the tests reading :func:`recording` run on one worker, which renders it once (./run test:
#: --dist loadgroup), not once on each
ONE_RECORDING = pytest.mark.xdist_group("interrupt-recording")


#: recover on this recording takes about 5 CPU s (imports to 1): twice in the tracking, and once
#: rows are in the output's staging file (recover writes each chunk of 2,000 frames as it comes,
#: about 620 kB in one burst at 3.7 CPU s of 4.75; 100 kB is within it; the interrupt must take
#: the half-written file away).  The recording must stay longer than one chunk for this point.
@ONE_RECORDING
@pytest.mark.parametrize("at", [2.5, 3.5, (".poses.csv.*.tmp", "bytes", 100_000)])
def test_recover_interrupted_is_clean(recording, at):
    before = _listing(recording)
    # in this process (--scheduler none): with 2,822 frames auto would track on Dask workers, whose
    # CPU time this process does not see, so the interrupt could land after the work, at exit
    rc, err, running = _interrupt(
        [
            "recover",
            "rec",
            "--rig",
            "patent-dual",
            "--init",
            "truth",
            "--out",
            "poses.csv",
            "--no-progress",
            "--scheduler",
            "none",
        ],
        recording,
        at,
    )
    _check_clean(rc, err, running, before, _listing(recording), at)
    assert not (recording / "poses.csv").exists()


#: calibrate's stages on this recording, in CPU s of the command (./run test's one BLAS thread, a
#: 2-CPU AMD EPYC VM): the first association 0.9-7.3, the adjustment 7.7-10.0, the second
#: association 10.0-16.3, the blur estimate 16.8-19.1, the report 19.1-20.9 (of about 21): one
#: point in each of the first three, the last well before the end on a faster machine
@ONE_RECORDING
@pytest.mark.parametrize("at", [3.0, 8.0, 12.0])
def test_calibrate_interrupted_is_clean(recording, at):
    before = _listing(recording)
    rc, err, running = _interrupt(
        ["calibrate", "rec", "--rig", "patent-dual", "--out", "cal.toml", "--report", "cal-report", "--passes", "1"],
        recording,
        at,
    )
    _check_clean(rc, err, running, before, _listing(recording), at)
    assert not (recording / "cal.toml").exists() and not (recording / "cal-report").exists()
