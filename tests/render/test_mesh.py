"""pyrender backend: same nodes as the independent pinhole, close to the exact backend.

Needs an OpenGL context (OSMesa here; CI installs libosmesa6, so these run there)."""

import numpy as np
import pytest

from gridvision.render import RigRenderer
from gridvision.rig import Window, preset
from gridvision.trajectory import random_cone

from _geometry import node_errors
from tolerances import MESH_VS_EXACT_MEAN, NODE_PX

pytestmark = pytest.mark.opengl


def test_mesh_nodes_on_line_intersections():
    rig = preset("patent-dual")
    errs = node_errors(rig, "pyrender", random_cone(4, 45.0, seed=12).R_stator_from_rotor)
    assert len(errs) >= 40
    assert np.abs(errs).max() < NODE_PX


def test_mesh_matches_exact():
    rig = preset("patent-dual")
    ex, me = RigRenderer(rig, "exact"), RigRenderer(rig, "pyrender")
    try:
        for R in random_cone(3, 45.0, seed=13).R_stator_from_rotor:
            a, b = ex.reflectance(R), me.reflectance(R)
            for k in a:
                assert np.abs(a[k] - b[k]).mean() < MESH_VS_EXACT_MEAN
                # and the same pixels are dark (lines in the same places)
                assert ((a[k] < 0.5) == (b[k] < 0.5)).mean() > 0.98
    finally:
        me.close()


def test_mesh_window_is_a_crop():
    rig = preset("patent-single")
    w = Window(30, 100, 20, 150)
    full, win = RigRenderer(rig, "pyrender"), RigRenderer(rig, "pyrender", {"Q1": w})
    try:
        R = random_cone(1, 30.0, seed=14).R_stator_from_rotor[0]
        a, b = full.reflectance(R)["Q1"][w.slices], win.reflectance(R)["Q1"]
        assert b.shape == a.shape and np.abs(a - b).max() < 2 / 255
    finally:
        full.close()
        win.close()
