"""Configurations refused up front with the figure, naming the file (issue 19)."""

from __future__ import annotations

import pytest

from gridvision.cli import main
from gridvision.core import resources as _resources
from gridvision.core.config import ConfigError
from gridvision.rig import load_rig
from gridvision.rig.spec import MAX_CODE_WORDS


def test_a_code_too_large_to_build_per_frame_is_refused_with_its_figure(tmp_path):
    p = tmp_path / "codes.toml"
    p.write_text('[grid.coding]\nkind = "grey"\nlevels = 8\nwindow = 8\n\n[[sensor]]\nname = "Q1"\n')
    with pytest.raises(ConfigError) as e:
        load_rig(p)
    msg = str(e.value)
    # independent figures: 8^8 words, 3.3 us and 16 bytes each (measured at B(8, 6))
    assert str(p) in msg and f"{8**8} words" in msg and "55.4 s" in msg and "268 MB" in msg
    assert "window = 3 with 8 levels" in msg  # 8^3 = 512 >= 72 beta lines
    # 8^4 = 4096 words is within the limit; 8^5 is not
    p.write_text('[grid.coding]\nkind = "grey"\nlevels = 8\nwindow = 4\n\n[[sensor]]\nname = "Q1"\n')
    assert load_rig(p).grid.coding.window == 4 and 8**4 <= MAX_CODE_WORDS < 8**5
    p.write_text('[grid.coding]\nkind = "coarse_fine"\nlevels = 8\nwindow = 8\n\n[[sensor]]\nname = "Q1"\n')
    assert load_rig(p).grid.coding.kind == "coarse_fine"  # builds no de Bruijn code


def test_a_render_too_large_names_the_rig_file(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(_resources, "available_memory_bytes", lambda: 4 << 30)
    big = tmp_path / "big.toml"
    big.write_text("[[sensor]]\nname = 'Q1'\nwidth_px = 4096\nheight_px = 4096\n")
    assert main(["render", "--rig", str(big), "--out", str(tmp_path / "a"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{big}: rendering rig" in err and "4.0 GiB is available" in err


def _folder(tmp_path, numbers):
    """A numbered folder per sensor (no dataset.json, no truth.csv) of rendered frames."""
    import numpy as np

    from gridvision import io as gio
    from gridvision.tools import hostile

    dual = hostile._dual()
    traj = hostile._motion(max(numbers) + 1, 20.0, seed=2)
    frames = hostile._render(dual, traj.R_stator_from_rotor)
    root = tmp_path / "rec"
    for n in numbers:
        for name, img in frames[n].items():
            (root / name).mkdir(parents=True, exist_ok=True)
            gio.write_frame(root / name / f"img{n:04d}.png", np.asarray(img))
    return dual, root


def test_a_frame_number_missing_from_every_folder_is_its_own_row(tmp_path):
    import csv

    from gridvision.encoder.batch import recover_folder
    from gridvision.io.sources import _numbering_gaps, open_frames

    dual, root = _folder(tmp_path, [0, 1, 2, 4, 5])
    fs = open_frames(root, dual, fps=30.0)
    assert list(fs.frames) == [0, 1, 2, 3, 4, 5]
    out = tmp_path / "p.csv"
    recover_folder(root, dual, out, init="absolute", frame_rate_hz=30.0)
    rows = list(csv.DictReader(open(out)))
    assert [int(r["frame"]) for r in rows] == [0, 1, 2, 3, 4, 5]
    assert rows[3]["status"] == "bad-image" and "frame file missing" in rows[3]["reason"]
    assert "Q1" in rows[3]["reason"] and "Q2" in rows[3]["reason"]
    # every other frame recorded is no gap; nor is a numbering with more missing than found
    src = fs.sources
    assert _numbering_gaps({0, 2, 4, 6}, src, 0) == set()
    assert _numbering_gaps({0, 1, 50}, src, 0) == set()
    assert _numbering_gaps({0, 1, 3}, src, 4) == set()  # dataset.json says how many
    assert _numbering_gaps({0, 1, 3, 4}, src, 0) == {2}
