"""The benchmark reports what an independent computation finds on the same frames."""

import csv
import dataclasses
import json
import tracemalloc

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.cli import main
from gridvision.encoder.batch import recover_folder
from gridvision.io import files as gio
from gridvision.motion.trajectory import random_cone, table2
from gridvision.render.dataset import render_dataset
from gridvision.rig.spec import NoiseSpec, preset
from gridvision.tools.bench import CaseResult, ErrorAccumulator, case_table, run_bench, run_case, write_report


def test_case_statistics_match_an_independent_pipeline(tmp_path):
    rig = dataclasses.replace(preset("patent-dual"), noise=NoiseSpec(read_noise_dn=2.0, seed=9))
    traj = table2(("XY",), frame_rate_hz=30.0, dwell_s=0.2, transition_s=0.6)
    case = run_case("t", "c", rig, traj).as_dict()
    # independent: dataset on disk, batch recovery to CSV, errors from quaternions with scipy
    render_dataset(rig, traj, tmp_path / "ds")
    recover_folder(tmp_path / "ds", rig, tmp_path / "p.csv", init="truth")
    rows = list(csv.DictReader(open(tmp_path / "p.csv")))
    _, _, R_true = gio.read_truth(tmp_path / "ds" / "truth.csv")
    q = np.array([[float(r[k]) for k in ("qx", "qy", "qz", "qw")] for r in rows])  # scipy order
    rel = Rotation.from_quat(q) * Rotation.from_matrix(R_true).inv()
    rv = np.rad2deg(rel.as_rotvec())
    ang = np.rad2deg(rel.magnitude())  # (2 acos |q1 . q2| loses digits near 0)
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
    assert len(data["table2"]) == 32 and all(
        np.isfinite(r["gridvision_max_err"]) for r in data["table2"] if r["group"] in ("X", "XYz")
    )
    md = (out / "report.md").read_text()
    assert "## The paper's Table 2 beside gridvision" in md and "[[sensor]]" in md
    # the wrong-ok count and ok_above_0.5deg of every case: in results.json, the table, report.md
    assert "| wrong-ok | max err / prot | ok > 0.5 deg |" in text and "| wrong-ok |" in md
    assert all(isinstance(c["wrong_ok"], int) for c in data["cases"])
    assert (out / "plots" / "motion_fig7.png").stat().st_size > 10_000
    for c in data["cases"]:
        assert c["ok_above_0.5deg"] == 0
        assert f"| {c['suite']} | {c['case']} | {c['frames']} |" in text
    assert main(["bench", "--suite", "nope", "--out", str(tmp_path / "x")]) == 2


def test_wrong_ok_frames_are_counted():
    c = CaseResult("t", "deliberately wrong")
    # an ok frame 10 deg off that promised 0.01 deg: wrong-ok, and above 0.5 deg
    c.record("ok", [10.0, 6.0, 8.0, 0.0], protection_deg=0.01)
    assert (c.wrong_ok, c.ok_above_half_deg) == (1, 1)
    assert np.isclose(c.max_error_over_protection, 1000.0)
    # within its promise: not counted
    c.record("ok", [0.004, 0.002, 0.002, 0.002], protection_deg=0.01)
    # an ok frame without a protection level promises nothing: counted
    c.record("ok", [0.001, 0.001, 0.0, 0.0])
    # not ok: a big error is no broken promise
    c.record("ambiguous", [40.0, 40.0, 0.0, 0.0])
    c.record("lost")
    d = c.as_dict()
    assert (d["frames"], d["ok"], d["ambiguous"], d["lost"]) == (5, 3, 1, 1)
    assert (d["wrong_ok"], d["ok_above_0.5deg"], d["ok_without_protection"]) == (2, 1, 1)
    assert np.isinf(d["max_error_over_protection"]) and d["error_frames"] == 4
    row = case_table([c])[2]
    assert row.startswith("| t | deliberately wrong | 5 | 60.0 | 20.0 | 20.0 | 2 | inf | 1 |")


def test_run_case_judges_ok_frames_against_their_protection(monkeypatch):
    # a tracker that says ok, 3 deg off, promising 0.01 deg: every frame is wrong-ok
    import dataclasses

    from gridvision.core import conventions as cv
    from gridvision.encoder.tracking import PoseEstimate, Tracker

    traj = random_cone(3, 30.0, seed=4)
    off = cv.matrix_from_rotvec(np.deg2rad([0.0, 3.0, 0.0]))
    calls = iter(range(3))

    def lying_step(self, frames, t_s=0.0):
        return PoseEstimate("ok", R_stator_from_rotor=off @ traj.R_stator_from_rotor[next(calls)], protection_deg=0.01)

    monkeypatch.setattr(Tracker, "step", lying_step)
    res = run_case("t", "liar", preset("patent-single"), traj, init="each", window="full")
    assert (res.counts["ok"], res.wrong_ok, res.ok_above_half_deg) == (3, 3, 3)
    assert np.isclose(res.max_error_over_protection, 300.0, rtol=1e-6)
    honest = dataclasses.replace(res, wrong_ok=0)
    assert "| 3 | 300.00 | 3 |" in case_table([res])[2] and "| 0 | 300.00 |" in case_table([honest])[2]


def test_histogram_axis_reaches_gross_errors(tmp_path):
    from gridvision.motion import plots

    c = CaseResult("t", "gross")
    c.record("ok", [60.0, 60.0, 0.0, 0.0], protection_deg=0.1)
    c.record("ok", [0.001, 0.001, 0.0, 0.0], protection_deg=0.1)
    lo, hi = plots.histogram_range([c])
    assert lo <= 0.001 and hi >= 60.0
    c.record("ok", [179.0, 179.0, 0.0, 0.0], protection_deg=0.1)
    assert plots.histogram_range([c])[1] >= 179.0
    assert plots.error_histograms([c], tmp_path / "h.png").stat().st_size > 5_000


@pytest.mark.slow
def test_integrity_suite_reports_availability_and_wrong_ok_per_class(tmp_path):
    from gridvision.tools import hostile

    rig = preset("patent-dual")
    result = run_bench(rig, ("integrity",), quick=True)
    cases = result["cases"]
    assert {c.case for c in cases} == set(hostile.CLASSES) - set(hostile.FILE_CLASSES)
    n_cases = len(hostile.corpus(quick=True, include_files=False))
    assert sum(c.extra["cases"] for c in cases) == n_cases
    for c in cases:
        assert c.suite == "integrity" and c.frames == sum(p["frames"] for p in c.extra["per_case"])
        assert np.isclose(c.extra["availability"], c.counts["ok"] / c.frames)
        assert isinstance(c.wrong_ok, int) and c.wrong_ok == sum(p["wrong_ok"] for p in c.extra["per_case"])
        assert c.ok_above_half_deg <= c.counts["ok"]
        for p in c.extra["per_case"]:
            assert len(p["statuses"]) == p["frames"] and p["expect"]
    table = "\n".join(case_table(cases))
    for c in cases:
        assert f"| integrity | {c.case} | {c.frames} | {100 * c.counts['ok'] / c.frames:.1f} |" in table
    data = write_report(result, rig, tmp_path, "test", 1.0)
    md = (tmp_path / "report.md").read_text()
    assert "## Integrity: the hostile-input corpus" in md and "| control | control-tracked |" in md
    assert {c["case"] for c in data["cases"]} == {c.case for c in cases}
    assert all("wrong_ok" in c and "availability" in c and "per_case" in c for c in data["cases"])
    assert (tmp_path / "plots" / "integrity.png").exists()


def test_bench_runs_the_rig_as_given_unless_a_noise_preset_is_named():
    import dataclasses

    from gridvision.rig.spec import CodingSpec, preset
    from gridvision.tools.bench import rig_as_run, run_bench

    rig = preset("patent-dual")
    assert rig_as_run(rig) is rig
    noisy = rig_as_run(rig, "realistic")
    assert noisy.noise.read_noise_dn == 2.0 and noisy.blur.defocus_sigma_px == 0.7
    # a grey-coded rig: the random suite's "plain" case really is plain (its acquisitions are
    # ambiguous in spin), the grey-coded one absolute
    grey = dataclasses.replace(rig, grid=dataclasses.replace(rig.grid, coding=CodingSpec(kind="grey")))
    res = run_bench(grey, ("random",), quick=True)
    assert res["rig_as_run"] is grey
    plain, coded = res["cases"]
    assert "plain" in plain.case and "grey" in coded.case
    assert plain.counts.get("ambiguous", 0) > coded.counts.get("ambiguous", 0)


# --------------------------------------------------------------------------- issue 21: only what each path has


def test_status_columns_read_na_where_a_path_has_no_status():
    from gridvision.tools.bench import CaseResult

    judged = CaseResult("table2", "judged", readout_fps=480.0)
    for st in ("ok", "ok", "ok", "lost"):
        judged.record(st, [0.01, 0.005, 0.005, 0.005] if st == "ok" else None, 0.05)
    poses_only = CaseResult("fusion", "incremental alone (so3 integration), 8 s", wrong_ok=None, has_status=False)
    poses_only.frames = 3
    poses_only.errors.add(np.array([[1.0, 0.5, 0.5, 0.5], [33.7, 20.0, 20.0, 10.0], [2.0, 1.0, 1.0, 1.0]]))
    empty = CaseResult("motor", "truth feedback", wrong_ok=None)
    rows = case_table([judged, poses_only, empty])[2:]
    cells = [[x.strip() for x in r.strip("|").split("|")] for r in rows]
    assert cells[0][3:9] == ["75.0", "0.0", "25.0", "0", "0.20", "0"]
    assert cells[1][2] == "3" and cells[1][3:9] == ["n/a"] * 6
    assert cells[1][9].startswith("20.0000")  # its errors are still reported
    assert cells[2][2] == "0" and cells[2][3:9] == ["n/a"] * 6
    d = poses_only.as_dict()
    assert d["has_status"] is False and d["ok"] is None and d["lost"] is None
    assert judged.as_dict()["has_status"] is True and judged.as_dict()["ok"] == 3


def test_fusion_rows_without_a_status_count_no_ok_frames():
    from gridvision.tools.bench import fusion_cases

    rig = preset("patent-dual")
    cases = fusion_cases(rig, 1.0, grid_rate_hz=10.0)
    by = {c.case.split(",")[0].split(" (")[0]: c for c in cases}
    assert set(by) == {"incremental alone", "grid encoder alone", "fused"}
    for c in cases:
        if c.case.startswith(("incremental", "fused")):
            assert not c.has_status and c.counts["ok"] == 0 and c.frames > 100 and c.errors.n == c.frames
            row = case_table([c])[2]
            assert row.count("| n/a ") >= 6
        else:
            assert c.has_status and c.frames >= 10 and sum(c.counts.values()) == c.frames


def test_motor_rows_with_no_frames_read_na():
    from gridvision.tools.bench import CaseResult
    from gridvision.tools.report import motor_table

    c = CaseResult(
        "motor",
        "truth",
        wrong_ok=None,
        extra={
            "feedback": "truth",
            "window": "",
            "frame_rate_hz": float("nan"),
            "latency_ms": float("nan"),
            "tracking_rms_deg": 1e-4,
            "tracking_max_deg": 2e-4,
            "energy_A2_s": 1.0,
            "current_step_rms_A": 0.1,
            "clamped_fraction": 0.0,
            "allocation_fallbacks": 0,
            "coast_ticks": 0,
        },
    )
    row = motor_table([c])[2]
    assert "| n/a |" in row
    assert "| ok % 0.0" not in case_table([c])[2] and case_table([c])[2].count("n/a") >= 6


def test_the_integrity_suite_runs_the_rig_it_is_given(monkeypatch):
    from gridvision.rig import rig_to_toml, with_sensor_noise
    from gridvision.tools import bench, hostile

    base = preset("patent-dual")
    other = dataclasses.replace(
        base, sensors=tuple(dataclasses.replace(s, focal_length_mm=9.0) for s in base.sensors), name="other-dual"
    )
    default = {c.name: c for c in hostile.corpus(quick=True, include_files=False)}
    given = {c.name: c for c in hostile.corpus(quick=True, include_files=False, rig=other)}
    assert default.keys() == given.keys()
    moved = [n for n in given if given[n].rig.name == "other-dual"]
    assert "control-tracked" in moved and len(moved) >= len(given) // 2
    for n in moved:
        assert all(s.focal_length_mm == 9.0 for s in given[n].rig.sensors)
        assert given[n].rig.noise == with_sensor_noise(other).noise  # the corpus's realistic sensor
        assert default[n].rig.name == "patent-dual"
        assert rig_to_toml(given[n].rig) != rig_to_toml(default[n].rig)
    # the README rig's reproductions keep their own rig
    assert all(given[n].rig.name == default[n].rig.name for n in given if n not in moved)
    # and the bench hands its rig (as run) to the suite
    seen = {}
    monkeypatch.setattr(bench, "integrity_cases", lambda quick, rig=None: seen.setdefault("rig", rig) and [])
    run_bench(other, ("integrity",), quick=True)
    assert seen["rig"] is other
    # the rows differ for the two rigs (one class, so that it stays cheap)
    monkeypatch.undo()
    rows = [bench.integrity_cases(True, classes=("control",), rig=r)[0].extra["per_case"] for r in (base, other)]
    strip = [[{k: v for k, v in p.items() if k != "note"} for p in r] for r in rows]
    assert [p["case"] for p in strip[0]] == [p["case"] for p in strip[1]]
    assert strip[0] != strip[1]
