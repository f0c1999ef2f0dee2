"""The committed sample dataset (renders/sample) is what the code renders today, and it can be
tracked at its frame rate."""

from pathlib import Path

import numpy as np

from gridvision.encoder.batch import recover_folder
from gridvision.io import files as gio
from gridvision.motion.trajectory import load_trajectory
from gridvision.render import RigRenderer
from gridvision.rig.spec import load_rig

SAMPLE = Path(__file__).resolve().parents[1] / "renders" / "sample"


def test_sample_dataset_is_current():
    meta = gio.read_dataset_meta(SAMPLE)
    rig = load_rig(SAMPLE / "rig.toml")
    frame, t, R = gio.read_truth(SAMPLE / "truth.csv")
    assert meta["frames"] == len(frame) == 70
    assert meta["frame_rate_hz"] == 30.0  # written rounded, not 30.000000000000107
    # it is the built-in demo motion, as renders/README.md says
    demo = load_trajectory("demo")
    assert np.allclose(t, demo.t_s, atol=1e-9) and np.allclose(R, demo.R_stator_from_rotor, atol=1e-9)
    r = RigRenderer(rig, meta["backend"])
    for i in frame:
        new = r.render(R[i], frame_index=int(i))
        for s in meta["sensors"]:
            old = gio.read_frame(SAMPLE / s["frame_pattern"].format(frame=i), (s["height_px"], s["width_px"]))
            # identical up to float rounding on another CPU: at most 1 DN on a few edge pixels
            d = np.abs(old.astype(int) - new[s["name"]].astype(int))
            assert d.max() <= 1 and (d > 0).mean() < 0.01


def test_sample_is_trackable_from_the_truth(tmp_path):
    # the first thing a user runs: `gridvision recover renders/sample --init truth` -- every frame ok,
    # within its protection level and near the truth
    rig = load_rig(SAMPLE / "rig.toml")
    s, est = recover_folder(SAMPLE, rig, tmp_path / "poses.csv", init="truth")
    assert s.frames == 70 and s.counts["ok"] == 70, s.counts
    _, _, R_true = gio.read_truth(SAMPLE / "truth.csv")
    for e, Rt in zip(est, R_true):
        # angle of R_est R_true^T from its trace, computed here (not through gridvision)
        c = (np.trace(e.R_stator_from_rotor @ Rt.T) - 1.0) / 2.0
        err_deg = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
        assert err_deg <= e.protection_deg and err_deg < 0.01
