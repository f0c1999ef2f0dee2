"""``gridvision live`` as a user runs it: SIGINT/SIGTERM mid-run in a subprocess, one-line
errors, the output file refused without --force."""

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

SRC = str(Path(__file__).resolve().parents[2] / "src")


def _run_cli(args, **kw):
    env = {**os.environ, "PYTHONPATH": SRC}
    return subprocess.Popen(
        [sys.executable, "-m", "gridvision", "live", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


@pytest.mark.slow
def test_sigint_mid_run_ends_cleanly(demo_dir, tmp_path):
    sig = signal.SIGINT
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(60.0)
    out = tmp_path / "poses.csv"
    p = _run_cli(
        [
            "--rig",
            "patent-dual",
            "--source",
            f"Q1=replay:{demo_dir}",
            "--source",
            f"Q2=replay:{demo_dir}",
            "--init",
            "1,0,0,0",
            "--on-source-end",
            "retry",
            "--out",
            str(out),
            "--no-progress",
            "--stream",
            f"udp://127.0.0.1:{rx.getsockname()[1]}",
        ]
    )
    try:
        got = [json.loads(rx.recv(65536)) for _ in range(10)]  # the run is under way
        time.sleep(1.2)  # ... and has flushed its file once
        assert (tmp_path / "poses.csv.partial").exists() and not out.exists()
        p.send_signal(sig)
        stdout, stderr = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
        rx.close()
    assert p.returncode == 0, stderr
    assert f"stopped by {sig.name}" in stdout
    assert "frame sets in" in stdout and "latency t_sent - t_capture: p50" in stdout
    assert f"wrote {out}" in stdout
    # the file is complete and in place; its rows hold at least what was streamed
    assert out.exists() and not (tmp_path / "poses.csv.partial").exists()
    rows = list(csv.DictReader(open(out)))
    assert len(rows) >= len(got) and all(r["status"] in ("ok", "ambiguous", "lost", "bad-image") for r in rows)
    assert [int(r["frame"]) for r in rows[:10]] == [m["frame"] for m in got]
    n = int(stdout.split("frame sets in")[0].split("live: ")[-1])
    assert n == len(rows)


def test_sigterm_mid_run_ends_cleanly_in_process(demo_dir, tmp_path, capsys):
    """The same handler in this process: SIGTERM from a timer thread while ``main`` runs."""
    import threading

    from gridvision.cli import main

    out = tmp_path / "p.parquet"
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(60.0)

    got = []

    def kill_after_five():  # SIGTERM once the run is under way
        try:
            for _ in range(5):
                got.append(json.loads(rx.recv(65536)))
        finally:
            os.kill(os.getpid(), signal.SIGTERM)

    killer = threading.Thread(target=kill_after_five, daemon=True)
    old = signal.getsignal(signal.SIGTERM)
    killer.start()
    try:
        rc = main(
            [
                "live",
                "--rig",
                "patent-dual",
                "--source",
                f"Q1=replay:{demo_dir}@60",
                "--on-source-end",
                "retry",
                "--out",
                str(out),
                "--no-progress",
                "--stream",
                f"udp://127.0.0.1:{rx.getsockname()[1]}",
                "--fields",
                "points_Q1,t_s",
                "--fields",
                "nodes_Q1",
            ]
        )
    finally:
        killer.join(5)
        rx.close()
    stdout = capsys.readouterr().out
    assert rc == 0 and "stopped by SIGTERM" in stdout
    # the selected poses-CSV columns ride in every datagram, after the record's own
    assert len(got) == 5 and all(list(m)[-3:] == ["points_Q1", "t_s", "nodes_Q1"] for m in got)
    assert all(isinstance(m["points_Q1"], int) and m["t_s"] >= 0 for m in got)
    assert signal.getsignal(signal.SIGTERM) is old  # the handler is given back
    import pyarrow.parquet as pq

    n = int(stdout.split("frame sets in")[0].split("live: ")[-1])
    assert n > 0 and pq.read_table(out).num_rows == n


def _one_line_error(args, expect: str, capsys):
    from gridvision.cli import main

    rc = main(["live", *args])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("gridvision: error: "), err
    assert expect in lines[0], lines[0]


def test_one_line_errors(demo_dir, tmp_path, capsys):
    base = ["--rig", "patent-dual"]

    def check(args, expect):
        _one_line_error([*base, *args], expect, capsys)

    check(["--source", "Q1=camera:0"], "source 'camera:0': expected KIND:ARGS")
    check(["--source", "Q3=sim:demo"], "--source Q3=...: the rig patent-dual has no sensor 'Q3'")
    check(["--source", "Q1"], "--source 'Q1': expected NAME=SPEC")
    check(["--source", "Q1=opencv:9"], "opencv:9: no such video file or camera")
    check(["--source", "Q1=replay:/nonexistent-gv"], "replay:/nonexistent-gv: /nonexistent-gv does not exist")
    check(["--source", "Q1=genicam:/nonexistent-gv.cti"], "genicam:/nonexistent-gv.cti: no GenTL producer")
    check(
        ["--source", f"Q1=replay:{demo_dir}", "--stream", "serial:/dev/nonexistent-gv@115200"],
        "serial:/dev/nonexistent-gv@115200: no device /dev/nonexistent-gv",
    )
    check(["--source", f"Q1=replay:{demo_dir}", "--stream", "http://x:1"], "stream 'http://x:1': expected udp://")
    check(["--source", f"Q1=replay:{demo_dir}", "--init", "1,0,0"], "--init '1,0,0': expected")
    check(["--source", f"Q1=replay:{demo_dir}", "--fields", "points_Q1,pts"], "--fields 'pts': not a poses-CSV column")
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        check(
            ["--source", f"Q1=replay:{demo_dir}", "--stream", f"zmq+tcp://127.0.0.1:{port}"],
            f"zmq+tcp://127.0.0.1:{port}: port in use",
        )
    finally:
        busy.close()
    (tmp_path / "old.csv").write_text("x\n")
    check(
        ["--source", f"Q1=replay:{demo_dir}", "--out", str(tmp_path / "old.csv")],
        "old.csv: exists (use --force to replace it)",
    )
    assert (tmp_path / "old.csv").read_text() == "x\n"


def test_a_run_that_ends_with_no_frame_ok_exits_3(capsys):
    """A run where nothing worked is not a success: the committed sample, a plain grid, acquired
    with no start gives only ``ambiguous`` frames (spin modulo 5 deg), so the run exits 3."""
    from pathlib import Path

    from gridvision.cli import main

    sample = Path(__file__).resolve().parents[2] / "renders" / "sample"
    rc = main(
        [
            "live",
            "--rig",
            str(sample / "rig.toml"),
            "--source",
            f"Q1=replay:{sample}@200",
            "--source",
            f"Q2=replay:{sample}@200",
            "--init",
            "absolute",
            "--queue",
            "1000",
            "--no-progress",
        ]
    )
    captured = capsys.readouterr()
    assert rc == 3, captured.out
    assert "0 ok" in captured.out and "came back ok" in captured.err  # (70 frames, fewer if a stall skipped some)


def test_an_interlaced_rig_is_refused_before_the_run(demo_dir, tmp_path, capsys):
    """gridvision live does not split fields: an interlaced rig is refused up front, naming it."""
    from gridvision.io.fields import with_interlaced
    from gridvision.rig import load_rig
    from gridvision.rig.spec import rig_to_toml

    rig_path = tmp_path / "il.toml"
    rig_path.write_text(rig_to_toml(with_interlaced(load_rig("patent-dual"), "even-first")))
    _one_line_error(
        ["--rig", str(rig_path), "--source", f"Q1=replay:{demo_dir}"],
        "its sensors are interlaced (even-first), and gridvision live does not split frames",
        capsys,
    )
