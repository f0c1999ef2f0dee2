"""pyrender backend: same nodes as the independent pinhole, close to the exact backend.

Needs an OpenGL context (OSMesa here; CI installs libosmesa6, so these run there)."""

import dataclasses

import numpy as np
import pytest

from gridvision.motion.trajectory import random_cone
from gridvision.render import RigRenderer
from gridvision.rig.spec import BlurSpec, NoiseSpec, Window, preset

from _geometry import node_errors
from tolerances import MESH_VS_EXACT_MEAN, NODE_PX

pytestmark = pytest.mark.opengl


@pytest.mark.slow
def test_mesh_nodes_on_line_intersections():
    rig = preset("patent-dual")
    errs = node_errors(rig, "pyrender", random_cone(4, 45.0, seed=12).R_stator_from_rotor)
    assert len(errs) >= 40
    assert np.abs(errs).max() < NODE_PX


@pytest.mark.slow
def test_mesh_renders_lens_distortion_and_mounting():
    rig = dataclasses.replace(preset("patent-dual-misbuilt"), noise=NoiseSpec(), blur=BlurSpec())
    errs = node_errors(rig, "pyrender", random_cone(3, 45.0, seed=22).R_stator_from_rotor)
    assert len(errs) >= 30
    assert np.abs(errs).max() < NODE_PX
    ex, me = RigRenderer(rig, "exact"), RigRenderer(rig, "pyrender")
    try:
        R = random_cone(1, 45.0, seed=23).R_stator_from_rotor[0]
        a, b = ex.reflectance(R), me.reflectance(R)
        for k in a:
            assert np.abs(a[k] - b[k]).mean() < MESH_VS_EXACT_MEAN
    finally:
        me.close()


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


def _with_render(rig, **kw):
    import dataclasses

    return dataclasses.replace(rig, render=dataclasses.replace(rig.render, **kw))


def test_lit_scene_matches_flat_at_centre_and_darkens_edges():
    base = preset("patent-single")
    flat = RigRenderer(base, "pyrender")
    lit = RigRenderer(_with_render(base, mesh_lighting="lit"), "pyrender")
    try:
        a, b = flat.reflectance(np.eye(3))["Q1"], lit.reflectance(np.eye(3))["Q1"]
        bg = a > 0.8
        centre = np.zeros_like(bg)
        centre[60:105, 70:122] = True
        assert abs(np.median(b[bg & centre]) - np.median(a[bg & centre])) < 0.01
        corner = np.zeros_like(bg)
        corner[:20, :20] = True
        assert np.median(b[bg & corner]) < np.median(b[bg & centre]) - 0.005  # Lambert fall-off
    finally:
        flat.close()
        lit.close()


def test_shaft_and_opening_appear_when_P_faces_the_sensor():
    from gridvision.core.conventions import matrix_from_rotvec

    base = preset("patent-single")
    R = matrix_from_rotvec([0.0, 0.0, np.deg2rad(90.0)])  # shaft u swung onto +Y, towards Q1
    plain = RigRenderer(base, "pyrender")
    scene = RigRenderer(_with_render(base, mesh_shaft_radius_mm=3.0, mesh_opening_deg=10.0), "pyrender")
    try:
        a, b = plain.reflectance(R)["Q1"], scene.reflectance(R)["Q1"]
        # at the optical centre P is seen: the plain grid shows its converging lines, the scene
        # shows the black shaft end inside the black opening
        assert b[70:95, 80:112].max() < 0.05 < a[70:95, 80:112].max()
    finally:
        plain.close()
        scene.close()
