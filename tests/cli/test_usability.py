"""The command line as a user meets it: help on every option, ``python -m gridvision``, words and
numbers as a person reads them (n/a, not nan; 30.0, not 30.000000000000107; 1 sensor), progress
bars, and the plots that show what they claim."""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gridvision.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[2]


def _options(parser, path=("gridvision",)):
    """(command path, action) of every option of every (sub)parser, -h/--help excepted."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _options(sub, (*path, name))
        elif not isinstance(a, argparse._HelpAction):
            yield path, a


def test_every_option_of_every_command_has_help_with_its_default():
    seen = list(_options(build_parser()))
    assert len(seen) > 100 and {p[1] for p, _ in seen if len(p) > 1} >= {"render", "recover", "compare", "bench"}
    missing = [f"{' '.join(p)} {'/'.join(a.option_strings) or a.dest}" for p, a in seen if not (a.help or "").strip()]
    assert missing == []
    # an option with a default other than off / none says what it is
    quiet = [
        f"{' '.join(p)} {'/'.join(a.option_strings)} (default {a.default!r})"
        for p, a in seen
        if a.option_strings
        and a.default not in (None, False, [], argparse.SUPPRESS)
        and not isinstance(a, argparse._VersionAction)
        and "default" not in a.help
    ]
    assert quiet == []


def test_the_checker_sees_an_option_without_help():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    sub.add_parser("x").add_argument("--quiet-one", default=3)
    assert [a.dest for _, a in _options(p) if not a.help] == ["quiet_one"]


def test_units_and_defaults_named_in_the_help_the_issue_lists():
    help_of = {
        (" ".join(p), a.option_strings[0] if a.option_strings else a.dest): a.help for p, a in _options(build_parser())
    }
    assert "(the default:" in help_of[("gridvision render", "--trajectory")]
    assert "30 fps" in help_of[("gridvision render", "--trajectory")]
    assert "exact (default" in help_of[("gridvision render", "--backend")]
    assert "lsq (default" in help_of[("gridvision recover", "--solver")]
    assert "in counts" in help_of[("gridvision incremental paper", "--missed-low")]
    assert "default renders/demo" in help_of[("gridvision demo", "--out")]
    assert "patent-dual" in help_of[("gridvision pattern export", "--rig")]


def test_python_dash_m_gridvision_and_the_description():
    r = subprocess.run([sys.executable, "-m", "gridvision", "--help"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.startswith("usage: gridvision")
    assert "``" not in r.stdout and "command line:" not in r.stdout
    assert "3-DOF orientation" in r.stdout and "compare" in r.stdout
    r = subprocess.run([sys.executable, "-m", "gridvision", "render"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "--out" in r.stderr


def test_one_sensor_is_singular_and_the_summary_is_printed_once(tmp_path, capsys):
    assert (
        main(
            ["render", "--rig", "patent-single", "--trajectory", "demo", "--out", str(tmp_path / "d"), "--no-progress"]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "70 frames x 1 sensor (Q1)" in out and "1 sensors" not in out
    meta = json.loads((tmp_path / "d" / "dataset.json").read_text())
    assert meta["frame_rate_hz"] == 30.0  # written rounded
    assert (
        main(
            [
                "recover",
                str(tmp_path / "d"),
                "--rig",
                "patent-single",
                "--out",
                str(tmp_path / "p.csv"),
                "--init",
                "truth",
                "--min-ok",
                "0",
            ]
        )
        == 0
    )  # with the progress bar on
    cap = capsys.readouterr()
    assert (cap.out + cap.err).count("70 frames") == 1, cap  # one summary, not two


def test_recover_with_workers_draws_one_bar(tmp_path, monkeypatch):
    # a parallel run reports every frame to one bar (tqdm's own output, forced on for a non-terminal)
    import gridvision.encoder.batch as batch
    from gridvision.core import resources as _resources
    from gridvision.rig.spec import preset

    monkeypatch.setattr(_resources, "usable_cpus", lambda: 2)
    seen = []

    class Bar:
        def __init__(self, total, **kw):
            self.total, self.n, self.desc = total, 0, kw.get("desc")
            seen.append(self)

        def update(self, k):
            self.n += k

        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

    import tqdm

    monkeypatch.setattr(tqdm, "tqdm", Bar)
    s, _ = batch.recover_folder(
        ROOT / "renders" / "sample", preset("patent-dual"), tmp_path / "p.csv", init="truth", workers=2, progress=True
    )
    assert s.frames == 70
    assert len(seen) == 1 and seen[0].total == 70 and seen[0].n == 70 and "2 processes" in seen[0].desc


def test_report_tables_say_n_a_not_nan():
    from gridvision.tools.bench import CaseResult
    from gridvision.tools.report import case_table

    c = CaseResult("fusion", "incremental alone", wrong_ok=None)
    c.frames, c.counts["ok"] = 10, 10
    c.errors.add(np.array([[0.1, 0.05, 0.05, 0.05]] * 10))
    row = case_table([c])[2]
    assert "nan" not in row and row.rstrip(" |").endswith("n/a | n/a | n/a")


def test_drift_study_errors_are_wrapped(tmp_path):
    from gridvision.incremental import model as inc
    from gridvision.incremental import paperstudy as ps

    d = ps.missed_count_drift_study(inc.IncrementalSpec(), tmp_path / "drift.png")
    wrapped, raw = np.array(d["final_error_noisy_deg"]), np.array(d["final_error_noisy_unwrapped_deg"])
    assert np.all(np.abs(wrapped) <= 180.0) and np.all(np.abs(np.array(d["max_error_noisy_deg"])) <= 180.0)
    assert np.abs(raw).max() > 360.0  # the integrated phi_z ran away by turns
    turns = (raw - wrapped) / 360.0  # the same angle, whole turns apart
    assert np.allclose(turns, np.round(turns), atol=1e-9)


def test_histogram_axis_adapts_and_reaches_the_gross_error():
    from gridvision.motion.plots import histogram_range
    from gridvision.tools.bench import CaseResult

    fine, gross = CaseResult("table2", "fine"), CaseResult("integrity", "teleport")
    fine.errors.add(np.array([[2e-4, 0, 0, 0], [1e-3, 0, 0, 0]]))
    gross.errors.add(np.array([[5e-4, 0, 0, 0], [170.0, 0, 0, 0]]))
    lo, hi = histogram_range([fine])
    assert 1e-4 < lo < 2e-4 and 1e-3 < hi <= 2e-3 + 1e-12 and hi / lo >= 10  # not a fixed 1e-5 .. 1
    lo, hi = histogram_range([fine, gross])
    assert hi >= 170.0 and lo < 2e-4


def test_lock_loss_plot_does_not_count_ambiguous_as_lost(tmp_path, monkeypatch):
    from gridvision.motion import plots
    from gridvision.tools.bench import CaseResult

    cases = []
    for d in (2.5, 5.0):
        for v in (180.0, 720.0, 2880.0):
            c = CaseResult("spacing", f"d {d:g}, {v:g}")
            c.frames, c.counts = 10, {"ok": 2, "ambiguous": 7, "lost": 1, "bad-image": 0}
            c.extra.update(spacing_deg=d, speed_deg_s=v)
            cases.append(c)
    drawn = {}
    real_save = plots.save

    def keep(fig, path):
        ax = fig.axes[0]
        drawn["lines"] = {ln.get_label(): ln.get_ydata().tolist() for ln in ax.get_lines()}
        drawn["ticks"] = [t.get_text() for t in ax.get_xticklabels()]
        return real_save(fig, path)

    monkeypatch.setattr(plots, "save", keep)
    plots.lock_loss_vs_speed(cases, tmp_path / "l.png")
    assert drawn["lines"]["d = 2.5 deg: lost"] == [0.1] * 3  # 1 lost of 10, not 8 "not ok"
    assert drawn["lines"]["d = 5 deg: ambiguous"] == [0.7] * 3
    assert drawn["ticks"] == ["180", "720", "2880"]  # the tested speeds


@pytest.mark.parametrize("bad", [("--missed-low", "1", "--missed-high", "0")])
def test_missed_count_range_is_checked_with_the_options_named(tmp_path, capsys, bad):
    assert main(["incremental", "paper", *bad, "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err
    assert "--missed-low 1 is above --missed-high 0" in err and not (tmp_path / "p").exists()


def test_quick_report_says_n_a_for_table2_steps_not_held(tmp_path):
    from gridvision.rig.spec import preset
    from gridvision.tools.bench import CaseResult
    from gridvision.tools.report import write_report

    c = CaseResult("table2", "paper motions, noisy")
    c.record("ok", np.array([1e-3, 5e-4, 5e-4, 5e-4]), 0.02)
    nan3 = [float("nan")] * 3
    rows = [
        {
            "group": "X",
            "step": 1,
            "spec": [10.0, 0.0, 0.0],
            "paper": [10.3, -0.09, 0.54],
            "paper_max_err": 0.54,
            "paper_printed_max_err": 0.54,
            "gridvision": [10.0001, 0.0, 0.0],
            "gridvision_max_err": 1e-4,
            "frames": 3,
        },
        {
            "group": "Y",
            "step": 1,
            "spec": [0.0, 10.0, 0.0],
            "paper": [0.22, 10.04, -0.32],
            "paper_max_err": 0.32,
            "paper_printed_max_err": 0.32,
            "gridvision": nan3,
            "gridvision_max_err": float("nan"),
            "frames": 0,
        },
    ]
    write_report({"cases": [c], "table2": rows}, preset("patent-dual"), tmp_path, "gridvision bench --quick", 1.0)
    md = (tmp_path / "report.md").read_text()
    import re

    assert "| Y | 1 |" in md and not re.search(r"\bnan\b", md, re.IGNORECASE)
    y_row = next(line for line in md.splitlines() if line.startswith("| Y | 1 |"))
    assert y_row.endswith("| n/a | n/a |")
