"""Fusion bounds the incremental encoder's drift; the paper study and CLI run end to end."""

import json

import numpy as np

from gridvision.cli import main
from gridvision.core.conventions import matrix_from_rotvec
from gridvision.incremental import fusion, paperstudy
from gridvision.incremental import model as inc
from gridvision.motion.evaluate import rotation_errors_deg
from gridvision.motion.trajectory import wander

from tolerances import DRIFT_RATE_REL, FUSED_MAX_DEG, FUSED_RMS_DEG, QUANTISATION_MAX_DEG


def test_filter_removes_drift_with_perfect_absolute_updates():
    spec = inc.IncrementalSpec(missed_count_low=-1.0, missed_count_high=0.0)
    tr = wander(6.0, 1500.0, seed=3)
    res = inc.integrate_counts(spec, inc.simulate_counts(spec, tr.R_stator_from_rotor, tr.t_s), mode="so3")
    idx = np.minimum(np.searchsorted(tr.t_s, res.t_s), len(tr) - 1)
    R_true = tr.R_stator_from_rotor[idx]
    alone = rotation_errors_deg(res.R_stator_from_rotor(), R_true)[:, 0]
    ia = np.arange(0, len(tr), 30)  # absolute at 50 Hz, exact
    R_abs = tr.R_stator_from_rotor[ia].copy()
    R_abs[5::7] = np.nan  # some absolute frames not ok
    fused = rotation_errors_deg(
        fusion.complementary_filter(res.t_s, res.R_stator_from_rotor(), tr.t_s[ia], R_abs), R_true
    )[:, 0]
    assert alone[-1] > 5.0  # missed counts drift
    # bounded: what the spin channel drifts between two absolute updates (missed counts of
    # 0.5 count a cycle are ~12 deg/s there: d_phi_z divides by R sin(theta) cos(gamma))
    assert fused[len(fused) // 2 :].max() < FUSED_MAX_DEG and np.sqrt(np.mean(fused**2)) < FUSED_RMS_DEG


def test_filter_propagates_incremental_motion_between_updates():
    t = np.linspace(0, 1, 101)
    R_inc = matrix_from_rotvec(np.outer(t, [0.0, 0.0, 0.5]))
    out = fusion.complementary_filter(t, R_inc, np.array([]), np.zeros((0, 3, 3)), R0=np.eye(3))
    assert np.allclose(out, R_inc, atol=1e-12)


def test_so3_integration_beats_the_papers_on_wandering_motion():
    spec = inc.IncrementalSpec()
    tr = wander(10.0, 1500.0, seed=1)
    counts = inc.simulate_counts(spec, tr.R_stator_from_rotor, tr.t_s)
    errs = {}
    for mode in ("paper", "so3"):
        res = inc.integrate_counts(spec, counts, mode=mode)
        idx = np.minimum(np.searchsorted(tr.t_s, res.t_s), len(tr) - 1)
        errs[mode] = rotation_errors_deg(res.R_stator_from_rotor(), tr.R_stator_from_rotor[idx])[:, 0].max()
    assert errs["so3"] < QUANTISATION_MAX_DEG < errs["paper"]


def test_paper_reproduction_and_missed_count_drift(tmp_path):
    rows = paperstudy.reproduce_table2(inc.IncrementalSpec(), dwell_s=0.2, transition_s=0.5)
    assert len(rows) == 32
    # with quantisation alone the simulated prototype is far better than the real one on
    # single-axis motions (the paper blames missed counts and alignment)
    assert max(r["simulated_max_err"] for r in rows if r["group"] in ("X", "Y", "XY")) < QUANTISATION_MAX_DEG
    spec = inc.IncrementalSpec()
    f8 = paperstudy.missed_count_drift_study(spec, tmp_path / "f8.png", duration_s=2.0)
    assert (tmp_path / "f8.png").exists()
    assert max(map(abs, f8["final_error_noisy_deg"])) > max(map(abs, f8["final_error_clean_deg"]))
    # what the drift is, derived by hand: the noise's mean, -2 counts on every readout of every
    # 7-frame cycle, read at rest through eq. 9 (v_x1 = R w_Y, v_y1 = -R w_X) turns phi_X by
    # +2 / counts_per_mm / R and phi_Y by -2 / counts_per_mm / R a cycle; near rest (the first
    # 0.3 s: the shaft has tilted 9 deg) the noise drifts the tilt at that rate, and the clean
    # counts stay within quantisation
    rate = np.rad2deg(2.0 / spec.counts_per_mm / spec.radius_mm / (7 / spec.frame_rate_hz))
    early = paperstudy.missed_count_drift_study(spec, duration_s=0.3)
    clean, noisy = np.array(early["final_error_clean_deg"]), np.array(early["final_error_noisy_deg"])
    assert np.abs(clean).max() < QUANTISATION_MAX_DEG
    drift = (noisy - clean)[:2] / (rate * 0.3)
    assert np.abs(drift - [1.0, -1.0]).max() < DRIFT_RATE_REL


def test_incremental_cli(tmp_path, capsys):
    out = tmp_path / "inc"
    assert main(["incremental", "simulate", "--trajectory", "demo", "--out", str(out)]) == 0
    assert (out / "counts.csv").read_text().startswith("t_s,x1,y1,x2,y2")
    assert (
        main(["incremental", "recover", str(out / "counts.csv"), "--out", str(tmp_path / "p.csv"), "--mode", "so3"])
        == 0
    )
    rows = (tmp_path / "p.csv").read_text().splitlines()
    assert rows[0].startswith("frame,t_s,qw") and len(rows) > 100
    (tmp_path / "bad.csv").write_text("t_s,x1\n0,1\n")
    assert main(["incremental", "recover", str(tmp_path / "bad.csv"), "--out", str(tmp_path / "q.csv")]) == 2
    assert "expected 5 columns" in capsys.readouterr().err
    assert main(["incremental", "paper", "--out", str(tmp_path / "paper"), "--missed-low", "-4"]) == 0
    data = json.loads((tmp_path / "paper" / "results.json").read_text())
    assert len(data["table2"]) == 32 and (tmp_path / "paper" / "fig8.png").exists()
