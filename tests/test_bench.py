"""The benchmark reports what an independent computation finds on the same frames."""

import csv
import dataclasses
import json
import tracemalloc

import numpy as np
from scipy.spatial.transform import Rotation

from gridvision import io as gio
from gridvision.batch import recover_folder
from gridvision.bench import ErrorAccumulator, run_case
from gridvision.cli import main
from gridvision.dataset import render_dataset
from gridvision.rig import NoiseSpec, preset
from gridvision.trajectory import random_cone, table2


def test_case_statistics_match_an_independent_pipeline(tmp_path):
    rig = dataclasses.replace(preset("patent-dual"), noise=NoiseSpec(read_noise_dn=2.0, seed=9))
    traj = table2(("XY",), frame_rate_hz=30.0, dwell_s=0.2, transition_s=0.6)
    case = run_case("t", "c", rig, traj).as_dict()
    # independent: dataset on disk, batch recovery to CSV, errors from quaternions with scipy
    render_dataset(rig, traj, tmp_path / "ds")
    recover_folder(tmp_path / "ds", rig, tmp_path / "p.csv", init="truth")
    rows = list(csv.DictReader(open(tmp_path / "p.csv")))
    _, _, R_true = gio.read_truth(tmp_path / "ds" / "truth.csv")
    q = np.array([[float(r[k]) for k in ("qx", "qy", "qz", "qw")] for r in rows])     # scipy order
    rel = Rotation.from_quat(q) * Rotation.from_matrix(R_true).inv()
    rv = np.rad2deg(rel.as_rotvec())
    ang = np.rad2deg(rel.magnitude())     # (2 acos |q1 . q2| loses digits near 0)
    assert case["frames"] == len(rows) and case["ok"] == sum(r["status"] == "ok" for r in rows)
    assert np.isclose(case["max_deg"][0], ang.max(), atol=1e-6)
    assert np.isclose(case["rms_deg"][0], np.sqrt(np.mean(ang**2)), atol=1e-6)
    assert np.allclose(case["max_deg"][1:], np.abs(rv).max(axis=0), atol=1e-6)
    assert np.allclose(case["rms_deg"][1:], np.sqrt(np.mean(rv**2, axis=0)), atol=1e-6)
    # p99 from the histogram brackets the exact percentile within one bin (~1 %)
    p99 = np.percentile(ang, 99)
    assert p99 <= case["p99_deg"][0] <= p99 * 1.03 + 1e-7


def test_accumulator_percentile_and_bounded_memory():
    acc = ErrorAccumulator()
    e = np.abs(np.random.default_rng(0).normal(scale=0.01, size=(20000, 4)))
    acc.add(e)
    assert np.allclose(acc.summary()["max"], e.max(axis=0))
    p = np.percentile(e[:, 0], 99)
    assert p <= acc.percentile(99)[0] <= 1.03 * p
    # memory does not grow with the number of frames streamed through a case
    rig = preset("patent-single")

    def peak(n):
        traj = random_cone(n, 30.0, seed=1)
        tracemalloc.start()
        run_case("m", "m", rig, traj, init="each", window="full")
        _, pk = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return pk

    small, large = peak(4), peak(40)
    assert large < small + 2_000_000


def test_bench_cli_writes_report(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["bench", "--quick", "--suite", "table2", "--suite", "solver", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    data = json.loads((out / "results.json").read_text())
    assert {c["suite"] for c in data["cases"]} == {"table2", "solver"}
    assert data["peak_memory_mb"] > 0 and data["versions"]["gridvision"] and data["machine"]["cores"]
    assert len(data["table2"]) == 32 and all(np.isfinite(r["gridvision_max_err"]) for r in data["table2"]
                                              if r["group"] in ("X", "XYz"))
    md = (out / "report.md").read_text()
    assert "## The paper's Table 2 beside gridvision" in md and "[[sensor]]" in md
    assert (out / "plots" / "motion_fig7.png").stat().st_size > 10_000
    for c in data["cases"]:
        assert c["ok_above_0.5deg"] == 0
        assert f"| {c['suite']} | {c['case']} | {c['frames']} |" in text
    assert main(["bench", "--suite", "nope", "--out", str(tmp_path / "x")]) == 2
