"""The limit suite (gridvision.tools.limitbench): the tracker against the bound, and the bias curve."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gridvision.rig import preset
from gridvision.tools import limitbench as lb


def test_efficiency_is_at_least_one():
    """No estimator beats the bound (an efficiency well below 1 would mean the bound is too high,
    or the errors are measured in another frame)."""
    r = lb.efficiency_case(lb.noisy_rig(preset("patent-dual"), 2.0, 0.7), "full", 20.0, frames=6)
    assert r["ok"] == r["frames"] == 7
    assert 1.0 < r["efficiency"] < 20.0
    assert 5e-5 < r["bound_deg"] < 2e-4  # the docs' 0.00009 deg for this case


def test_bias_curve_of_the_centroid_is_odd_and_pulls_to_pixel_centres():
    """The measured bias curve's shape: zero at phase 0, towards the pixel centre either side."""
    b = lb.line_bias_curve(lb.noisy_rig(preset("patent-dual"), 0.0, 0.7), steps=6, bins=10)
    m, ph = b["mean_px"], b["phase"]
    assert np.all(np.isfinite(m)) and b["count"].min() > 20
    assert np.all(m[ph < -0.1] > 0) and np.all(m[ph > 0.1] < 0)  # pulled towards phase 0
    assert 0.005 < b["peak_bias_px"] < 0.05


@pytest.mark.slow
def test_bench_suite_limit_writes_its_table_and_plot(tmp_path):
    from gridvision.cli import main

    out = tmp_path / "b"
    assert main(["bench", "--quick", "--suite", "limit", "--out", str(out), "--no-progress"]) == 0
    data = json.loads((out / "results.json").read_text())
    cases = [c for c in data["cases"] if c["suite"] == "limit"]
    assert len(cases) == 8 and {c["window"] for c in cases} == {"quarter", "full"}
    assert sorted(c["refine"] for c in cases) == ["none"] * 4 + ["photometric"] * 4
    for c in cases:
        assert c["efficiency"] == pytest.approx(c["rms_deg"][0] / c["bound_deg"], rel=0.02)
        assert c["wrong_ok"] == 0
        # the refinement reaches the bound (issue 20's goal: <= 1.5)
        if c["refine"] == "photometric":
            assert c["efficiency"] <= 1.5, c
    text = (out / "report.md").read_text()
    assert "## The physical limit" in text and "plots/limit.png" in text
    assert "lines + photometric refinement" in text
    assert (out / "plots" / "limit.png").stat().st_size > 10_000


def test_sweep_ranks_rigs_by_their_bound(tmp_path):
    """``suites = ["bound"]``: a bound_deg column per point and the bound as an objective; read
    noise x4 (no shot noise) raises the bound by sqrt((16 + 1/12) / (1 + 1/12))."""
    pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    from gridvision.cli import main

    f = tmp_path / "s.toml"
    f.write_text(
        '[sweep]\nname = "b"\nrig = "patent-dual"\nsuites = ["bound"]\n[parameters]\n'
        '"noise.read_noise_dn" = [1.0, 4.0]\n"blur.defocus_sigma_px" = [0.7]\n'
    )
    assert main(["sweep", str(f), "--out", str(tmp_path / "o"), "--workers", "1"]) == 0
    rows = sorted(pq.read_table(tmp_path / "o" / "results.parquet").to_pylist(), key=lambda r: r["noise.read_noise_dn"])
    assert rows[1]["bound_deg"] / rows[0]["bound_deg"] == pytest.approx(np.sqrt((16 + 1 / 12) / (1 + 1 / 12)), rel=1e-3)
    assert [r["pareto"] for r in rows] == [True, False]
    assert "Cramér-Rao bound (deg)" in (tmp_path / "o" / "report.md").read_text()
