"""Exact renderer: grid nodes found where an independent pinhole puts them, windows, paths."""

import dataclasses

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from gridvision.motion.trajectory import random_cone
from gridvision.render import RigRenderer
from gridvision.render.exact import ExactRenderer, sample_offsets
from gridvision.rig.spec import BlurSpec, CodingSpec, NoiseSpec, Window, preset

from _geometry import measure_node, node_errors, project, visible_nodes
from tolerances import CODE_INK_REL, FAST_VS_GENERAL, NODE_PX, NODE_SHIFT_PX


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
    errs = np.array(
        [e for a, b in zip(*visible_nodes(rig, s, R)) if (e := measure_node(moved, rig, s, R, a, b)) is not None]
    )
    assert np.allclose(errs[:, 0], 0.3, atol=NODE_SHIFT_PX) and np.abs(errs[:, 1]).max() < NODE_SHIFT_PX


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
    rig = dataclasses.replace(
        preset("patent-single"),
        sensors=(dataclasses.replace(preset("patent-single").sensors[0], width_px=191, height_px=165),),
    )
    refl = RigRenderer(rig).reflectance(np.eye(3))["Q1"]
    assert refl[82, 95] < 0.2
    assert np.abs(refl - refl[:, ::-1]).max() < FAST_VS_GENERAL  # float32 rounding only
    assert np.abs(refl - refl[::-1, :]).max() < FAST_VS_GENERAL


def line_ink_mm(refl, rig, sensor, R, family, index, at_rad):
    """Ink of one line across its width (reflectance deficit below the background x mm of
    surface) measured on a reflectance image where the independent pinhole puts the line:
    the profile is sampled along the image of the surface direction across the line and
    integrated, and px become mm with the pinhole's local scale along that direction."""
    g = rig.grid
    if family == "alpha":  # across an alpha-line: alpha varies, R mm per rad
        a, b = index * np.deg2rad(g.d_alpha_deg), at_rad
        step, mm_per_rad = (1e-4, 0.0), rig.radius_mm
    else:  # across a beta-line: beta varies, R sin(alpha)
        a, b = at_rad, index * np.deg2rad(g.d_beta_deg)
        step, mm_per_rad = (0.0, 1e-4), rig.radius_mm * np.sin(at_rad)
    uv, _ = project(rig, sensor, R, np.array([a, a + step[0]]), np.array([b, b + step[1]]))
    n = uv[1] - uv[0]
    px_per_mm = np.linalg.norm(n) / 1e-4 / mm_per_rad
    n /= np.linalg.norm(n)
    t = np.linspace(-8.0, 8.0, 321)
    pts = uv[0] + t[:, None] * n
    if pts.min() < 0 or pts[:, 0].max() > sensor.width_px - 1 or pts[:, 1].max() > sensor.height_px - 1:
        return None
    prof = map_coordinates(refl.astype(float), [pts[:, 1], pts[:, 0]], order=1)
    return float(np.sum(g.background_reflectance - prof) * (t[1] - t[0]) / px_per_mm)


def test_coded_and_textured_grids_render():
    # each line in view carries its code: the ink measured across it where the independent
    # pinhole puts it is (background - the table's shade) x the table's width, and the lines
    # in view carry at least two different codes (so a plain rendering fails)
    from gridvision.rig import pattern

    base = preset("patent-single")
    s = base.sensors[0]
    da, db = np.deg2rad(base.grid.d_alpha_deg), np.deg2rad(base.grid.d_beta_deg)
    for coding in ("grey", "width", "coarse_fine"):
        g = dataclasses.replace(base.grid, coding=CodingSpec(kind=coding))
        rig = dataclasses.replace(base, grid=g)
        refl = RigRenderer(rig).reflectance(np.eye(3))["Q1"]
        tab = pattern.line_table(g)
        got, want = [], []
        # at rest Q1 looks at alpha = 90 deg, beta = 0: alpha-lines 16-20, beta-lines 70-2
        for fam, lines, mids in (
            ("alpha", range(15, 23), (-0.5 * db, 0.5 * db)),
            ("beta", range(-3, 4), (17.5 * da, 18.5 * da)),
        ):
            for i in lines:
                shade = tab.alpha_reflectance[i] if fam == "alpha" else tab.beta_reflectance[i % 72]
                half = tab.alpha_half_width_mm[i] if fam == "alpha" else tab.beta_half_width_mm[i % 72]
                for at in mids:
                    ink = line_ink_mm(refl, rig, s, np.eye(3), fam, i % 72 if fam == "beta" else i, at)
                    if ink is not None:
                        got.append(ink)
                        want.append((g.background_reflectance - shade) * 2 * half)
        got, want = np.array(got), np.array(want)
        assert len(got) >= 16
        assert np.abs(got / want - 1).max() < CODE_INK_REL, coding
        assert np.ptp(want) > 4 * CODE_INK_REL * want.max(), coding
    g = dataclasses.replace(base.grid, texture_amplitude=0.1, defect_count=2000, defect_radius_mm=0.5)
    rig = dataclasses.replace(base, grid=g)
    plain = RigRenderer(base).reflectance(np.eye(3))["Q1"]
    tex = RigRenderer(rig).reflectance(np.eye(3))["Q1"]
    assert np.abs(tex - plain).mean() > 0.01


def test_sample_offsets():
    o = sample_offsets(4)
    assert np.allclose(sorted(o[:, 0]), [-0.25, -0.25, 0.25, 0.25])
    with pytest.raises(ValueError):
        sample_offsets(3)


def test_distorted_mis_mounted_rig_nodes_where_opencv_projects_them():
    # lens distortion (k1 = -0.15), tilted and shifted mounts, focal lengths and principal points off:
    # nodes land where cv2.projectPoints puts them (the reference pinhole re-derives the mounting)
    rig = dataclasses.replace(preset("patent-dual-misbuilt"), noise=NoiseSpec(), blur=BlurSpec())
    errs = node_errors(rig, "exact", random_cone(4, 45.0, seed=21).R_stator_from_rotor)
    assert len(errs) >= 40
    assert np.abs(errs).max() < NODE_PX
    # and they are not where the nominal rig would put them (the test can tell)
    nominal = preset("patent-dual")
    R = random_cone(1, 45.0, seed=21).R_stator_from_rotor[0]
    a, b = visible_nodes(rig, rig.sensors[0], R)
    moved = np.linalg.norm(
        project(rig, rig.sensors[0], R, a, b)[0] - project(nominal, nominal.sensors[0], R, a, b)[0], axis=1
    )
    assert moved.min() > 3.0


def test_a_cropped_renderer_renders_what_a_renderer_of_the_window_renders():
    """ExactRenderer.crop / ImageFormation.crop (the photometric refinement's models cut out of
    the full frame) against renderers built for the window itself, on a distorting lens."""
    from gridvision.core.conventions import exp_so3
    from gridvision.render import ExactRenderer, ImageFormation
    from gridvision.rig import Window, preset

    rig = preset("patent-dual-misbuilt")
    # a lighting map that is not flat: vignetting and a specular spot (a shifted cut would show)
    il = dataclasses.replace(rig.illumination, vignetting=0.3, spot_amplitude=0.2, spot_center_px=(80.0, 60.0))
    rig = dataclasses.replace(rig, illumination=il)
    cam = rig.cameras[1]
    full = Window.full(cam.width_px, cam.height_px)
    win = Window(17, 101, 40, 150)
    R = exp_so3(np.array([0.3, -0.2, 0.1]))
    cut = ExactRenderer(rig, cam, full).crop(win)
    np.testing.assert_array_equal(cut.reflectance(R), ExactRenderer(rig, cam, win).reflectance(R))
    np.testing.assert_array_equal(cut.reflectance(R), ExactRenderer(rig, cam, full).reflectance(R)[win.slices])
    form = ImageFormation(rig, cam, full).crop(win)
    own = ImageFormation(rig, cam, win)
    np.testing.assert_array_equal(form.gain_map, own.gain_map)
    np.testing.assert_array_equal(form.add_map, own.add_map)
    with pytest.raises(ValueError, match="does not lie within"):
        ExactRenderer(rig, cam, win).crop(full)


def test_print_defects_are_found_from_the_fixed_samples_as_a_search_over_all_defects_finds_them():
    """The renderer finds each sample's nearest print defect with a tree over its fixed stator
    samples (the defects turned into the stator frame); the same answer as a brute-force search
    of every sample among every defect in rotor coordinates, overlapping defects included, and
    the same image as pattern.reflectance's own search from the rotor points."""
    from gridvision.rig import pattern

    base = preset("patent-dual")
    grid = dataclasses.replace(base.grid, defect_count=4000, defect_radius_mm=1.5, texture_amplitude=0.1)
    rig = dataclasses.replace(base, grid=grid)
    er = ExactRenderer(rig, rig.cameras[0], Window(60, 75, 80, 95))
    centres, _ = pattern.defects(grid, rig.radius_mm)
    overlapping = 0
    for R in random_cone(4, 40.0, seed=5).R_stator_from_rotor:
        hit, idx = er._nearest_defects(R)
        p_rotor = (R.T @ er.p_unit_stator_T.astype(np.float64)).T * rig.radius_mm  # (N, 3)
        d = np.sqrt(((p_rotor[:, None, :] - centres[None]) ** 2).sum(2))  # every sample to every defect
        within = d <= grid.defect_radius_mm
        overlapping += int((within.sum(1) > 1).sum())
        assert np.array_equal(hit, within.any(1))
        assert np.array_equal(idx[hit], d.argmin(1)[hit])
        # the image: as pattern.reflectance's own k-d search from the rotor points makes it
        Rf = np.asarray(R, np.float32)
        u, v, w = Rf.T @ er.p_unit_stator_T
        ref = pattern.reflectance(
            np.arctan2(np.hypot(v, w).astype(np.float64), u.astype(np.float64)),
            np.mod(np.arctan2(w, v).astype(np.float64), 2 * np.pi),
            er.footprint_mm.astype(np.float64),
            grid,
            rig.radius_mm,
            er.table,
            p_rotor_mm=np.stack([u, v, w], -1).astype(np.float64) * rig.radius_mm,
        ).astype(np.float32)
        ref = ref.reshape(er.shape + (er.spp,)).mean(axis=-1, dtype=np.float32)
        assert np.array_equal(er.reflectance(R), ref)
    assert overlapping > 50  # the nearest of several defects was chosen, not any of them
