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
    code = command[len(".venv/bin/python -c "):].strip()
    assert code[0] == code[-1] == '"'
    r = subprocess.run([sys.executable, "-c", code[1:-1]], capture_output=True, text=True, timeout=120,
                       env={"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"})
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
    main(["recover", "renders/rot180", "--rig", "renders/rot180/rig.toml", "--init", "truth", "--out", "p.csv",
          "--min-ok", "0"])
    import csv

    with open(tmp_path / "p.csv") as f:
        status = {int(r["frame"]): r["status"] for r in csv.DictReader(f)}
    assert len(status) == 10 and status[3] == "ok" and status[4] == "lost"
