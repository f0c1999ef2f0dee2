"""The hostile-input corpus through the command line (issue 8: "`ok` must be a promise").

Every case of :func:`gridvision.tools.hostile.corpus` is written to disk and recovered by
``gridvision recover`` (``gridvision.cli.main`` with the case's command line) in a separate
driver process, each case under its own timeout, so that tracebacks and hangs are caught.
The poses CSV is compared with the truth that rendered the frames, independently of
gridvision's own helpers (scipy's ``Rotation``): no ``ok`` frame may lie farther from the truth
than its own ``protection_deg``, which must be finite on every ``ok`` frame; some cases expect
more (frames that must not be ``ok``, re-acquisition, a bad file named in the reason).
"""

import csv
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision import io as gio
from gridvision.encoder.batch import scan_folder
from gridvision.encoder.symmetry import error_modulo_deg
from gridvision.rig import load_rig
from gridvision.tools import hostile

#: a run longer than this is a hang (the slowest case takes a few seconds)
TIMEOUT_S = 120

CASES = {c.name: c for c in hostile.corpus(quick=True)}


def truth_errors_deg(rows: list[dict], truth_R: np.ndarray, modulo_spin_deg: float = 0.0) -> np.ndarray:
    """Angle (deg) between each row's reported rotation (qw, qx, qy, qz of R_stator_from_rotor)
    and the truth; NaN where the row has none.  With ``modulo_spin_deg`` the nearest of the
    truth spun by multiples of it about the rotor shaft (rotor x) counts."""
    out = np.full(len(rows), np.nan)
    spins = [Rotation.identity()]
    if modulo_spin_deg:
        n = int(round(360.0 / modulo_spin_deg))
        spins = [Rotation.from_euler("x", k * modulo_spin_deg, degrees=True) for k in range(n)]
    for i, r in enumerate(rows):
        if not r.get("qw"):
            continue
        est = Rotation.from_quat([float(r["qx"]), float(r["qy"]), float(r["qz"]), float(r["qw"])])
        true = Rotation.from_matrix(truth_R[i])
        out[i] = min(np.rad2deg((est * (true * s).inv()).magnitude()) for s in spins)
    return out


def test_truth_errors_against_hand_computation():
    # a quaternion (cos 5, sin 5, 0, 0) is a 10 deg rotation about x; against the identity: 10 deg
    row = {"qw": str(np.cos(np.deg2rad(5))), "qx": str(np.sin(np.deg2rad(5))), "qy": "0", "qz": "0"}
    assert truth_errors_deg([row], np.eye(3)[None])[0] == pytest.approx(10.0, abs=1e-9)
    # truth: 90 deg about z, written out by hand; estimate: 90 deg about z then 3 deg about the
    # estimate's own x.  R_est R_true^T = Rz(90) Rx(3) Rz(-90) = 3 deg about stator y: 3 deg
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    h, a = np.deg2rad(45), np.deg2rad(1.5)
    # q = qz(90) * qx(3) = (cos45 cos1.5, cos45 sin1.5, sin45 sin1.5, sin45 cos1.5), w first
    q = (np.cos(h) * np.cos(a), np.cos(h) * np.sin(a), np.sin(h) * np.sin(a), np.sin(h) * np.cos(a))
    row = dict(zip(("qw", "qx", "qy", "qz"), map(str, q)))
    assert truth_errors_deg([row], Rz[None])[0] == pytest.approx(3.0, abs=1e-9)
    # modulo a 5 deg spin: an estimate 7 deg about the shaft from the truth is 2 deg off; and
    # a 180 deg error (w = 0) is 180 deg
    row7 = {"qw": str(np.cos(np.deg2rad(3.5))), "qx": str(np.sin(np.deg2rad(3.5))), "qy": "0", "qz": "0"}
    assert truth_errors_deg([row7], np.eye(3)[None], 5.0)[0] == pytest.approx(2.0, abs=1e-9)
    assert truth_errors_deg([{"qw": "0", "qx": "0", "qy": "1", "qz": "0"}], np.eye(3)[None])[0] == pytest.approx(
        180.0, abs=1e-9
    )
    assert np.isnan(truth_errors_deg([{"qw": ""}], np.eye(3)[None])[0])


def test_corpus_covers_the_classes_and_is_laid_out_for_recover(tmp_path):
    assert {c.cls for c in CASES.values()} == set(hostile.CLASSES)
    case = CASES["teleport-spin-3.5deg"]
    # the teleported frame's truth is the pose its image shows: 3.5 deg about the shaft
    d = Rotation.from_matrix(case.truth_R[4]) * Rotation.from_matrix(case.truth_R[3]).inv()
    assert 3.0 < np.rad2deg(d.magnitude()) < 4.5
    root = hostile.write_case(case, tmp_path / "c")
    fs = scan_folder(root, load_rig(root / "rig.toml"))
    assert len(fs.frames) == len(case) and np.allclose(fs.truth_R, case.truth_R, atol=1e-9)
    assert np.allclose(fs.t_s, case.t_s)
    assert np.array_equal(gio.read_frame(root / "Q1" / "000004.png"), case.frames[4]["Q1"])
    bad = hostile.write_case(CASES["bad-file-zero-byte"], tmp_path / "z")
    assert (bad / "Q1" / "000002.png").stat().st_size == 0


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    """Every case recovered by the CLI: written to disk here, then run by two driver processes
    side by side (``_cli_batch.py``: each case its own ``gridvision.cli.main`` run under its own
    timeout, Python and the kernels started once per driver rather than once per case)."""
    root = tmp_path_factory.mktemp("hostile")
    jobs, cmds = [], {}
    for c in CASES.values():
        d = hostile.write_case(c, root / c.name)
        argv = hostile.recover_args(c, d, root / f"{c.name}.poses.csv")
        cmds[c.name] = [sys.executable, "-m", "gridvision.cli", *argv]
        jobs.append({"name": c.name, "argv": argv, "timeout_s": TIMEOUT_S})
    halves = [jobs[0::2], jobs[1::2]]
    with ThreadPoolExecutor(max_workers=len(halves)) as ex:
        results = {}
        for part in ex.map(lambda js: _run_batch(js, root), enumerate(halves)):
            results.update(part)
    out = {}
    for name in CASES:
        r = results[name]
        rows = None
        csv_path = root / f"{name}.poses.csv"
        if csv_path.exists():
            with csv_path.open(newline="") as fh:
                rows = sorted(csv.DictReader(fh), key=lambda row: int(row["frame"]))
        out[name] = {**r, "cmd": cmds[name], "rows": rows}
    return out


def _run_batch(indexed_jobs, root):
    """One driver process over ``jobs``; a job it left no result for (the process died or hung
    in it) is reported as such."""
    k, jobs = indexed_jobs
    jobs_path, res_path = root / f"jobs-{k}.json", root / f"results-{k}.jsonl"
    jobs_path.write_text(json.dumps(jobs))
    driver = Path(__file__).with_name("_cli_batch.py")
    why = ""
    try:
        p = subprocess.run(
            [sys.executable, str(driver), str(jobs_path), str(res_path)],
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S * len(jobs) + 60,
        )
        why = f"the driver exited {p.returncode}: {p.stderr[-2000:]}"
    except subprocess.TimeoutExpired:
        why = "the driver hung"
    got = {}
    if res_path.exists():
        for line in res_path.read_text().splitlines():
            r = json.loads(line)
            got[r["name"]] = r
    for j in jobs:
        got.setdefault(j["name"], {"name": j["name"], "rc": None, "stdout": "", "stderr": why, "timed_out": False})
    return got


def test_the_cli_driver_reports_crashes_hangs_and_exit_codes(monkeypatch):
    """What the corpus's driver reports is what a process of its own would show: an exception
    that escapes main as a traceback and exit 1, a hang as timed out, SystemExit's code."""
    import time

    import gridvision.cli

    import _cli_batch

    def crash(argv):
        raise RuntimeError("broken line")

    monkeypatch.setattr(gridvision.cli, "main", crash)
    r = _cli_batch.run_job({"name": "c", "argv": ["recover"]})
    assert r["rc"] == 1 and "Traceback" in r["stderr"] and "RuntimeError: broken line" in r["stderr"]
    monkeypatch.setattr(gridvision.cli, "main", lambda argv: time.sleep(5))
    t0 = time.monotonic()
    r = _cli_batch.run_job({"name": "h", "argv": [], "timeout_s": 1})
    assert r["timed_out"] and r["rc"] is None and time.monotonic() - t0 < 3
    monkeypatch.setattr(gridvision.cli, "main", lambda argv: sys.exit(2))
    assert _cli_batch.run_job({"name": "e", "argv": []})["rc"] == 2
    monkeypatch.setattr(gridvision.cli, "main", lambda argv: print("gridvision: error: x", file=sys.stderr) or 3)
    r = _cli_batch.run_job({"name": "p", "argv": []})
    assert r["rc"] == 3 and r["stderr"] == "gridvision: error: x\n" and not r["timed_out"]


def _f(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


@pytest.mark.slow
@pytest.mark.xdist_group("hostile-cli")  # one worker builds the fixture (./run test: --dist loadgroup)
@pytest.mark.parametrize("name", list(CASES))
def test_hostile_case_through_the_cli(cli_runs, name):
    case, run = CASES[name], cli_runs[name]
    exp = case.expect
    where = f"case {name} ({case.cls}): {case.note}\n  command: {' '.join(run['cmd'])}"
    assert not run["timed_out"], f"{where}\n  hung: no result within {TIMEOUT_S} s"
    assert "Traceback" not in run["stderr"], f"{where}\n  crashed:\n{run['stderr'][-3000:]}"
    assert run["rc"] in (0, 2, 3), f"{where}\n  exit code {run['rc']}\n{run['stderr'][-2000:]}"
    rows = run["rows"]
    if rows is None:
        assert not exp.csv_required, f"{where}\n  no poses CSV (exit {run['rc']}): {run['stderr'].strip()[-1500:]}"
        assert run["rc"] == 2 and run["stderr"].startswith("gridvision: error:"), run["stderr"]
        return
    assert run["rc"] in (0, 3), f"{where}\n  a poses CSV but exit code {run['rc']}"
    problems = []
    n = len(case)
    if [int(r["frame"]) for r in rows] != list(range(n)):
        problems.append(f"expected one row per frame 0..{n - 1}, got frames {[r['frame'] for r in rows]}")
        rows = rows[:n]
    status = [r["status"] for r in rows]
    n_ok = status.count("ok")
    err = truth_errors_deg(rows, case.truth_R, exp.modulo_spin_deg)

    def show(i):
        r = rows[i]
        return (
            f"frame {i}: {r['status']}, error {err[i]:.4g} deg, protection_deg {r.get('protection_deg')!r}, "
            f"residual {r.get('residual_px')!r} px, reason {r['reason']!r}"
        )

    rig = case.rig_for_recovery
    for i, r in enumerate(rows):
        if r["status"] == "ambiguous" and r.get("qw"):
            # issue 19: an ambiguous row is right modulo the set its symmetry column names
            q = [float(r[k]) for k in ("qx", "qy", "qz", "qw")]
            e = error_modulo_deg(
                Rotation.from_quat(q).as_matrix(), case.truth_R[i], r["symmetry"], rig.grid, rig.cameras[0].q_stator
            )
            if not e <= _f(r.get("protection_deg")):
                problems.append(f"wrong ambiguous ({e:.4g} deg modulo {r['symmetry']!r}): {show(i)}")
        if r["status"] != "ok":
            continue
        prot = _f(r.get("protection_deg"))
        if not (np.isfinite(prot) and prot > 0):
            problems.append(f"ok without a finite protection level: {show(i)}")
        elif not err[i] <= prot and exp.promise:
            problems.append(f"wrong ok (error > protection): {show(i)}")
    for i in range(n) if exp.not_ok_all else exp.not_ok:
        if i < len(rows) and status[i] == "ok":
            problems.append(f"must not be ok: {show(i)}")
    if exp.ok_after is not None and "ok" not in status[exp.ok_after :]:
        tail = [f"{i}:{status[i]}" for i in range(exp.ok_after, len(rows))]
        problems.append(
            f"never re-acquired: no frame >= {exp.ok_after} is ok ({', '.join(tail)}); last: {show(len(rows) - 1)}"
        )
    if exp.min_ok_fraction and n_ok < exp.min_ok_fraction * n:
        problems.append(
            f"{n_ok} of {n} frames ok, expected at least {100 * exp.min_ok_fraction:g} %: "
            + "; ".join(show(i) for i in range(len(rows)) if status[i] != "ok")[:1500]
        )
    for i, text in exp.reason_names:
        if text not in rows[i]["reason"]:
            problems.append(f"frame {i}'s reason does not name {text!r}: {show(i)}")
    assert not problems, where + "\n  " + "\n  ".join(problems)
