"""Exact renderer: grid nodes found where an independent pinhole puts them, windows, paths."""

import dataclasses

import numpy as np
import pytest

from gridvision.render import RigRenderer
from gridvision.render.exact import ExactRenderer, sample_offsets
from gridvision.rig import CodingSpec, Window, preset
from gridvision.trajectory import random_cone

from _geometry import measure_node, node_errors, visible_nodes
from tolerances import FAST_VS_GENERAL, NODE_PX


def test_nodes_on_line_intersections_random_poses_both_sensors():
    rig = preset("patent-dual")
    poses = random_cone(6, 45.0, seed=11).R_stator_from_rotor
    errs = node_errors(rig, "exact", poses)
    assert len(errs) >= 60  # both sensors see several nodes in every frame
    assert np.abs(errs).max() < NODE_PX


def test_node_finder_detects_a_shift():
    # the measurement itself is sensitive: a frame shifted by 0.3 px is caught
    from scipy.ndimage import shift

    rig = preset("patent-single")
    R = random_cone(1, 30.0, seed=2).R_stator_from_rotor[0]
    refl = RigRenderer(rig).reflectance(R)["Q1"]
    moved = shift(refl.astype(float), (0.0, 0.3), order=3, mode="nearest")
    s = rig.sensors[0]
    errs = np.array([e for a, b in zip(*visible_nodes(rig, s, R))
                     if (e := measure_node(moved, rig, s, R, a, b)) is not None])
    assert np.allclose(errs[:, 0], 0.3, atol=0.05) and np.abs(errs[:, 1]).max() < 0.05


def test_fast_path_equals_general_path():
    rig = preset("patent-dual")
    cam = rig.cameras[0]
    fast = ExactRenderer(rig, cam)
    general = ExactRenderer(rig, cam)
    general._fast = False
    assert fast._fast
    for R in random_cone(3, 45, seed=4).R_stator_from_rotor:
            assert np.abs(fast.reflectance(R) - general.reflectance(R)).max() < FAST_VS_GENERAL


def test_window_is_a_crop_of_the_full_frame():
    rig = preset("patent-dual")
    w = Window(41, 123, 48, 143)
    full = RigRenderer(rig)
    win = RigRenderer(rig, windows={"Q1": w})
    R = random_cone(1, 40, seed=5).R_stator_from_rotor[0]
    a = full.render(R)
    b = win.render(R)
    assert b["Q1"].shape == (83, 96)
    assert np.array_equal(b["Q1"], a["Q1"][w.slices])
    assert np.array_equal(b["Q2"], a["Q2"])


def test_rest_pose_symmetry():
    # at rest Q1 looks at alpha = 90 deg, beta = 0: an alpha-line (the equator) and a beta-line
    # cross exactly at the optical centre, so the centre pixel is dark and mirror-symmetric
    rig = dataclasses.replace(preset("patent-single"),
                              sensors=(dataclasses.replace(preset("patent-single").sensors[0],
                                                           width_px=191, height_px=165),))
    refl = RigRenderer(rig).reflectance(np.eye(3))["Q1"]
    assert refl[82, 95] < 0.2
    assert np.abs(refl - refl[:, ::-1]).max() < FAST_VS_GENERAL  # float32 rounding only
    assert np.abs(refl - refl[::-1, :]).max() < FAST_VS_GENERAL


def test_coded_and_textured_grids_render():
    base = preset("patent-single")
    for coding in ("grey", "width", "coarse_fine"):
        g = dataclasses.replace(base.grid, coding=CodingSpec(kind=coding))
        rig = dataclasses.replace(base, grid=g)
        refl = RigRenderer(rig).reflectance(np.eye(3))["Q1"]
        assert refl.min() < 0.5 < refl.max()
    g = dataclasses.replace(base.grid, texture_amplitude=0.1, defect_count=2000,
                            defect_radius_mm=0.5)
    rig = dataclasses.replace(base, grid=g)
    plain = RigRenderer(base).reflectance(np.eye(3))["Q1"]
    tex = RigRenderer(rig).reflectance(np.eye(3))["Q1"]
    assert np.abs(tex - plain).mean() > 0.01


def test_sample_offsets():
    o = sample_offsets(4)
    assert np.allclose(sorted(o[:, 0]), [-0.25, -0.25, 0.25, 0.25])
    with pytest.raises(ValueError):
        sample_offsets(3)
