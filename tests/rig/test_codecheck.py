"""A coded rig whose code cannot be read in one frame of its window is warned about when
recover loads it, with the figures (issue 21: the README's example rig gave 30 of 30 frames
ambiguous in its quarter window, silently)."""

import dataclasses

import numpy as np
import pytest

from gridvision.cli import main
from gridvision.rig import CodingSpec, preset
from gridvision.rig.codecheck import code_window_warnings, lines_across
from gridvision.tools.hostile import README_RIG, readme_rig


def test_the_readme_rig_is_warned_about_in_its_quarter_window_with_the_figures():
    rig = readme_rig()
    s = rig.sensors[0]
    # independent figures: on the nominal axis the sphere is working_distance from the pinhole;
    # a 6 deg cell at R = 40 mm; fx = f / pitch_h, fy = f / pitch_v
    cell_mm = 40.0 * np.deg2rad(6.0)
    fx, fy = s.focal_length_mm / (s.pixel_pitch_h_um * 1e-3), s.focal_length_mm / (s.pixel_pitch_v_um * 1e-3)
    nu, nv = 96 * s.working_distance_mm / fx / cell_mm, 82 * s.working_distance_mm / fy / cell_mm
    assert lines_across(rig.cameras[0], rig.grid, 96, 82) == pytest.approx((nu, nv), rel=1e-9)
    (w,) = code_window_warnings(rig, "quarter")
    assert w.startswith(
        f"rig wrist-a: sensor Q1's quarter window (96 x 82 px) shows about {nu:.1f} x {nv:.1f} "
        f"grid lines, fewer than the 4 consecutive lines its grey code needs"
    )
    fu, fv = 192 * s.working_distance_mm / fx / cell_mm, 165 * s.working_distance_mm / fy / cell_mm
    assert f"the full frame (192 x 165 px) shows about {fu:.1f} x {fv:.1f} (recover --full-frame)" in w
    assert code_window_warnings(rig, "full") == []  # 4.7 lines: a word fits


def test_no_warning_for_a_plain_grid_or_a_short_code():
    assert code_window_warnings(preset("patent-dual")) == []
    rig = readme_rig()
    short = dataclasses.replace(rig, grid=dataclasses.replace(rig.grid, coding=CodingSpec(kind="grey", window=2)))
    assert code_window_warnings(short) == []
    bold = dataclasses.replace(rig, grid=dataclasses.replace(rig.grid, coding=CodingSpec(kind="coarse_fine", every=3)))
    (w,) = code_window_warnings(bold)
    assert "the 3 consecutive lines its coarse_fine code needs" in w and "[grid.coding] every" in w


def test_recover_warns_when_it_loads_such_a_rig(tmp_path, capsys):
    (tmp_path / "rig.toml").write_text(README_RIG)
    (tmp_path / "no-such-folder").mkdir()  # an empty recording: refused after the rig loads
    rc = main(
        [
            "recover",
            str(tmp_path / "no-such-folder"),
            "--rig",
            str(tmp_path / "rig.toml"),
            "--out",
            str(tmp_path / "p.csv"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "gridvision: warning: rig wrist-a: sensor Q1's quarter window (96 x 82 px)" in err
    main(
        [
            "recover",
            str(tmp_path / "no-such-folder"),
            "--rig",
            str(tmp_path / "rig.toml"),
            "--full-frame",
            "--out",
            str(tmp_path / "p.csv"),
        ]
    )
    assert "warning" not in capsys.readouterr().err
