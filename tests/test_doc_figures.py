"""Figures the docs state, rerun from the commands the docs give for them (those that take under
about 20 s; the README's tour and the tutorials' figures are rerun by tests/test_examples.py).
Each test names the page and says the tolerance.  The figures whose commands take longer are
listed in docs/guide/figures.md ("Which figures are rerun by the tests")."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from gridvision.cli import main

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "guide"


def test_readout_rates_one_liner_prints_what_the_page_says():
    # docs/guide/figures.md: the readout model's quarter / full frame rates, nominal and at the
    # patent's 25 MHz ADC clock; the block's command runs as written (.venv/bin/python -> this
    # interpreter) and must print the comment under it exactly
    text = (GUIDE / "figures.md").read_text()
    block = next(b for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S) if "readout as r" in b)
    command, expected = block.strip().splitlines()
    assert command.startswith(".venv/bin/python -c ") and expected.startswith("# ")
    code = command[len(".venv/bin/python -c ") :].strip()
    assert code[0] == code[-1] == '"'
    r = subprocess.run(
        [sys.executable, "-c", code[1:-1]],
        capture_output=True,
        text=True,
        timeout=120,
        env={"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == expected[2:].strip() == "(482, 173) (893, 519) (3176, 789)"


@pytest.mark.slow
def test_incremental_compare_figure(tmp_path, monkeypatch, capsys):
    # docs/guide/comparing.md: the incremental encoder on the demo motion (kinematic counts, so3
    # integration, no missed counts): 492 computer cycles against 3,451 sensor frames, every cycle
    # ending on a sensor frame; largest error 0.10 deg (RMS 0.046); to the digits stated
    monkeypatch.chdir(tmp_path)
    assert main(["incremental", "simulate", "--trajectory", "demo", "--out", "inc", "--no-progress"]) == 0
    assert main(["incremental", "recover", "inc/counts.csv", "--out", "inc/poses.csv"]) == 0
    assert main(["compare", "inc/poses.csv", "inc/truth.csv", "--json", "inc.json"]) == 0
    d = json.loads((tmp_path / "inc.json").read_text())
    assert (d["poses_rows"], d["truth_rows"], d["compared"], d["interpolated"]) == (492, 3451, 492, 0)
    e = d["by_status"]["all"]["err_total_deg"]
    assert round(e["max"], 2) == 0.10 and round(e["rms"], 3) == 0.046
    text = " ".join((GUIDE / "comparing.md").read_text().split())
    assert "492 computer cycles against 3,451 sensor frames" in text and "largest error 0.10 deg (RMS 0.046)" in text


@pytest.mark.slow
def test_inspect_images_show_an_ok_and_a_lost_frame(tmp_path, monkeypatch):
    # docs/guide/inspecting.md: the two images are frames 3 (ok) and 4 (Q1 rotated 180 deg: lost)
    # of the hostile corpus' issue-rot180-default-rig case, recovered from the truth's start
    from gridvision.tools import hostile as h

    monkeypatch.chdir(tmp_path)
    h.write_case(next(c for c in h.corpus() if c.name == "issue-rot180-default-rig"), "renders/rot180")
    main(
        [
            "recover",
            "renders/rot180",
            "--rig",
            "renders/rot180/rig.toml",
            "--init",
            "truth",
            "--out",
            "p.csv",
            "--min-ok",
            "0",
        ]
    )
    import csv

    with open(tmp_path / "p.csv") as f:
        status = {int(r["frame"]): r["status"] for r in csv.DictReader(f)}
    assert len(status) == 10 and status[3] == "ok" and status[4] == "lost"


@pytest.mark.slow
def test_fusion_table_is_what_its_command_gives(tmp_path, monkeypatch):
    # docs/guide/incremental.md: the fusion table, attributed to
    # `gridvision bench --quick --suite fusion --noise-preset realistic` (noisy patent-dual, least
    # squares, quarter window; 8 s of wandering motion); every cell of the page's table against
    # the command's results.json, to within the page's rounding (0.6 of its last digit)
    text = (GUIDE / "incremental.md").read_text()
    assert "`gridvision bench --quick --suite fusion --noise-preset realistic --out DIR`" in text
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and " / " in cells[1] and cells[0] != "estimate":
            rows[cells[0]] = [c.split(" / ") for c in cells[1:]]
    cases = {
        "incremental alone, paper integration": "incremental alone (paper integration), 8 s",
        "incremental alone, SO(3) integration": "incremental alone (so3 integration), 8 s",
        "grid encoder alone (50 Hz)": "grid encoder alone, 50 Hz",
        "fused, at the 214 Hz cycle rate (7 sensor frames)": "fused (incremental so3 + grid at 50 Hz)",
    }
    assert set(cases) <= set(rows)
    monkeypatch.chdir(tmp_path)
    assert (
        main(["bench", "--quick", "--suite", "fusion", "--noise-preset", "realistic", "--out", "b", "--no-progress"])
        == 0
    )
    got = {c["case"]: c for c in json.loads((tmp_path / "b" / "results.json").read_text())["cases"]}
    for label, case in cases.items():
        for stated, key in zip(rows[label], ("max_deg", "rms_deg")):
            for s, v in zip(stated, got[case][key][1:]):  # about X, Y, Z
                unit = 10.0 ** -len(s.partition(".")[2])
                assert abs(v - float(s)) <= 0.6 * unit, f"{label} {key}: page {s}, command {v:.5f}"
