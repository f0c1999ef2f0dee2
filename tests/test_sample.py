"""The committed sample dataset (renders/sample) is what the code renders today."""

from pathlib import Path

import numpy as np

from gridvision import io as gio
from gridvision.render import RigRenderer
from gridvision.rig import load_rig

SAMPLE = Path(__file__).resolve().parents[1] / "renders" / "sample"


def test_sample_dataset_is_current():
    meta = gio.read_dataset_meta(SAMPLE)
    rig = load_rig(SAMPLE / "rig.toml")
    frame, t, R = gio.read_truth(SAMPLE / "truth.csv")
    assert meta["frames"] == len(frame) == 14
    r = RigRenderer(rig, meta["backend"])
    for i in frame:
        new = r.render(R[i], frame_index=int(i))
        for s in meta["sensors"]:
            old = gio.read_frame(SAMPLE / s["frame_pattern"].format(frame=i), (s["height_px"], s["width_px"]))
            # identical up to float rounding on another CPU: at most 1 DN on a few edge pixels
            d = np.abs(old.astype(int) - new[s["name"]].astype(int))
            assert d.max() <= 1 and (d > 0).mean() < 0.01
