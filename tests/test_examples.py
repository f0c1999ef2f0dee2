"""The examples run in order: every ```bash block of the README and of each tutorial, in
sequence, as a new user would type them from the repository root.

- Each page runs in a fresh folder of its own that starts with what the repository ships that
  the examples read (``renders/sample``); everything else is made by an earlier block of the same
  page (each page stands alone: a reader may start at any tutorial, and the pages run side by
  side under pytest-xdist).
- ``gridvision`` is the venv's command (its bin folder first on PATH), importing this checkout's
  ``src`` (PYTHONPATH), so the tree under test is what runs.
- A block whose first line is ``# not run by tests/test_examples.py: WHY`` is skipped (a real
  camera, the whole test suite); every other block must exit 0 within :data:`BLOCK_LIMIT_S`.
- The tutorials are the pages of the ``Tutorials`` section of ``mkdocs.yml``'s nav, in nav order,
  so a tutorial page added there joins the test.
- Figures the pages state for these commands are read back from the outputs and compared within
  the tolerances given in the page's check (:data:`CHECKS`; stated on the pages).
"""

import csv
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP = "# not run by tests/test_examples.py:"
#: seconds one block may take (the slowest, the calibration tutorial's, took 128 s wall at a load average
#: of 12 on this 2-core machine, 20 s of CPU)
BLOCK_LIMIT_S = 240


def tutorial_pages() -> list[Path]:
    """The pages of the nav's Tutorials section, in order (commented-out entries left out)."""
    lines = (ROOT / "mkdocs.yml").read_text().splitlines()
    out, inside = [], False
    for line in lines:
        if re.match(r"^  - Tutorials:\s*$", line):
            inside = True
            continue
        if inside:
            if re.match(r"^  - ", line):
                break
            m = re.match(r"^      - [^#]*?:\s*(\S+\.md)\s*$", line)
            if m:
                out.append(ROOT / "docs" / m.group(1))
    return out


def bash_blocks(path: Path) -> list[str]:
    return re.findall(r"^```bash\n(.*?)^```", path.read_text(), flags=re.S | re.M)


def runnable(blocks: list[str]) -> list[str]:
    return [b for b in blocks if not b.lstrip().startswith(SKIP)]


def test_the_extractor_reads_pages_and_skips_marked_blocks(tmp_path):
    page = tmp_path / "p.md"
    page.write_text(
        "text\n```bash\necho one\n```\n\n```bash\n" + SKIP + " a camera\ncam\n```\n"
        "```python\nprint()\n```\n```bash\necho two \\\n  three\n```\n"
    )
    blocks = bash_blocks(page)
    assert len(blocks) == 3
    assert runnable(blocks) == ["echo one\n", "echo two \\\n  three\n"]
    pages = tutorial_pages()
    assert [p.name for p in pages[:3]] == ["design-study.md", "real-rig.md", "motor.md"]
    assert all(p.exists() for p in pages)
    assert not any(p.parent.name in ("guide", "api") or p.name == "index.md" for p in pages)  # Tutorials only
    # every skipped block says why
    for p in [ROOT / "README.md", *pages]:
        for b in bash_blocks(p):
            if b.lstrip().startswith(SKIP):
                assert len(b.lstrip()[len(SKIP) :].splitlines()[0].strip()) > 10, f"{p.name}: a skip without a reason"


def _stdout(timings, page: str, block: int) -> str:
    return next(out for name, k, _, out in timings if name == page and k == block)


def _stats(path: Path, status: str = "ok") -> dict:
    return json.loads(path.read_text())["by_status"][status]


def _run_page(page: Path, work: Path) -> list:
    """Every runnable block of ``page``, in order, in ``work``: [(page, block, seconds, stdout)]."""
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["PYTHONPATH"] = str(ROOT / "src") + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    env["MPLBACKEND"] = "Agg"
    timings = []
    for k, block in enumerate(runnable(bash_blocks(page))):
        t0 = time.perf_counter()
        try:
            r = subprocess.run(
                ["bash", "-euo", "pipefail", "-c", block],
                cwd=work,
                env=env,
                capture_output=True,
                text=True,
                timeout=BLOCK_LIMIT_S,
            )
        except subprocess.TimeoutExpired:
            pytest.fail(f"{page.name} block {k + 1} ran past {BLOCK_LIMIT_S} s:\n{block}")
        timings.append((page.name, k + 1, time.perf_counter() - t0, r.stdout))
        assert r.returncode == 0, (
            f"{page.name} block {k + 1} exited {r.returncode}:\n{block}\nstderr: {r.stderr[-3000:]}"
        )
    print("\n".join(f"{name} block {k}: {s:.1f} s" for name, k, s, _ in timings))
    return timings


PAGES = [ROOT / "README.md", *tutorial_pages()]


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_examples_run_in_order(tmp_path, page):
    """One page's blocks in order, in a fresh folder holding only what the repository ships
    (each page stands alone: a reader may start at any tutorial; pages run side by side)."""
    work = tmp_path / "clone"
    (work / "renders").mkdir(parents=True)
    shutil.copytree(ROOT / "renders" / "sample", work / "renders" / "sample")
    timings = _run_page(page, work)
    CHECKS.get(page.name, _no_figures)(work, timings)


def _no_figures(work, timings):
    """A page with no figures to read back: its blocks ran, that is all it promises."""


def _readme(work, timings):
    # README's tour: renders/sample tracked from its start (README, docs/index.md): 70 of 70 ok,
    # largest error 0.0032 deg, RMS 0.0010, 0 wrong-ok, largest error / protection 0.17
    ok = _stats(work / "renders" / "tour-errors.json")
    assert ok["rows"] == 70 and ok["wrong_ok"] == 0
    assert ok["err_total_deg"]["max"] == pytest.approx(0.0032, abs=0.0005)
    assert ok["err_total_deg"]["rms"] == pytest.approx(0.0010, abs=0.0005)
    assert ok["max_error_over_protection"] == pytest.approx(0.17, abs=0.05)
    assert (work / "renders" / "tour-compare" / "errors_over_time.png").stat().st_size > 10_000


def _design_study(work, timings):
    # the design study (docs/tutorials/design-study.md): 70 of 70 ok for both designs, 0 wrong-ok;
    # largest error 0.0032 deg (RMS 0.0010) with two sensors, 0.034 (RMS 0.011) with one; within 20 %
    study = work / "renders" / "study"
    for name, mx, rms in (("dual", 0.0032, 0.0010), ("single", 0.034, 0.011)):
        s = _stats(study / f"errors-{name}.json")
        assert s["rows"] == 70 and s["wrong_ok"] == 0, name
        assert s["err_total_deg"]["max"] == pytest.approx(mx, rel=0.2), name
        assert s["err_total_deg"]["rms"] == pytest.approx(rms, rel=0.2), name
    # its bench: error about Y 0.0089 deg with the first sensor alone, 0.0006 with both
    cases = {c["case"]: c for c in json.loads((study / "bench" / "results.json").read_text())["cases"]}
    one, both = cases["single (first sensor)"], cases["all 2"]
    assert one["ok"] == one["frames"] and both["ok"] == both["frames"] and one["wrong_ok"] == both["wrong_ok"] == 0
    assert one["max_deg"][2] > 0.004 and both["max_deg"][2] < 0.002
    # its sweep: both points finished
    sweep_out = _stdout(timings, "design-study.md", 5)
    assert "2 points: 2 run now" in sweep_out and "0 failed" in sweep_out


def _real_rig(work, timings):
    # the real-rig tutorial (docs/tutorials/real-rig.md): nothing ok with the drawing, the
    # calibrated rig tracks the recording
    rig = work / "renders" / "rig"
    with open(rig / "poses-nominal.csv") as f:
        statuses = [row["status"] for row in csv.DictReader(f)]
    assert len(statuses) == 61 and "ok" not in statuses
    cal = _stats(rig / "errors-calibrated.json")
    assert cal["rows"] >= 58 and cal["wrong_ok"] == 0 and cal["err_total_deg"]["max"] < 0.01
    assert (rig / "calreport" / "report.md").exists() and len(list((rig / "inspect" / "Q1").glob("*.png"))) == 3


def _motor(work, timings):
    # the motor tutorial (docs/tutorials/motor.md)
    motor = work / "renders" / "motor"
    pat, ref = (json.loads((motor / f"{m}.json").read_text()) for m in ("patent", "reference"))
    for a in (pat, ref):
        assert a["ok"] and max(abs(x - y) for x, y in zip(a["torque_Nm"], (0.3, 0.2, -0.1))) < 1e-6
    assert 1.0 <= pat["energy_At2"] / ref["energy_At2"] <= 1.1
    runs = json.loads((motor / "slew" / "summary.json").read_text())["runs"]
    assert runs["encoder"]["frame_counts"]["ok"] == runs["encoder"]["frames"] == 482
    assert runs["encoder"]["tracking_error_max_deg"] <= runs["truth"]["tracking_error_max_deg"] + 0.01
    assert runs["truth"]["tracking_error_rms_deg"] == pytest.approx(5.3e-5, rel=0.2)
    # its live block: every frame exposed accounted for (240 at 240 fps over the 1 s slew, less the
    # last frame whose pose would arrive after the run), the frames that came through ok
    live = json.loads((motor / "slew-live" / "summary.json").read_text())["runs"]["encoder"]
    with open(motor / "slew-live" / "frames_encoder.csv") as f:
        frames = list(csv.DictReader(f))
    assert live["encoder"] == "live" and live["frames"] == len(frames) == 240
    assert sorted(int(r["frame"]) for r in frames) == list(range(240))
    came = [r for r in frames if r["status"] != "dropped"]
    assert live["live"]["frames_tracked"] == len(came) > 0 and all(r["status"] == "ok" for r in came)


CHECKS = {"README.md": _readme, "design-study.md": _design_study, "real-rig.md": _real_rig, "motor.md": _motor}
