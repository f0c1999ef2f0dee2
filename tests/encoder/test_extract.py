"""Extraction on rendered frames against the independent pinhole of tests/_geometry.py."""

import numpy as np

from gridvision.encoder import extract
from gridvision.motion.trajectory import random_cone
from gridvision.render import RigRenderer
from gridvision.rig.spec import Window, preset

from _geometry import project, visible_nodes
from tolerances import EXTRACT_PX


def setup(seed=0):
    rig = preset("patent-dual")
    R = random_cone(1, 40, seed=seed).R_stator_from_rotor[0]
    frames = RigRenderer(rig).render(R)
    return rig, R, frames


def test_lines_measured_where_predicted_at_the_true_pose():
    rig, R, frames = setup(1)
    for cam in rig.cameras:
        img = extract.normalise_image(frames[cam.name], 8)
        lp = extract.measure_lines(img, Window.full(192, 165), cam, R, rig.grid, 50.0, 3.0, 3.4)
        assert len(lp) > 100 and set(lp.family) == {0, 1}
        assert np.abs(lp.offset_px).max() < EXTRACT_PX


def crossing_offsets(rig, spec, lp, R_pred, R_true):
    """For each measured site: where the true line (``R_true``, independent pinhole) crosses the
    image normal at the site predicted by ``R_pred``, as a signed distance along that normal
    (px), and the normal itself (from the site's tangent, +90 deg)."""
    g = rig.grid
    da, db = np.deg2rad(g.d_alpha_deg), np.deg2rad(g.d_beta_deg)
    s = np.linspace(-1.0, 1.0, 2001)  # along the line, a cell either side
    out, normals = [], []
    for fam, idx, edge, frac in zip(lp.family, lp.index, lp.edge, lp.frac):
        if fam == 0:  # alpha-line k: beta varies along it
            a0, b0 = idx * da, (edge + frac) * db
            a, b, step = np.full_like(s, a0), b0 + s * db, (0.0, 1e-4)
        else:  # beta-line j: alpha varies along it
            a0, b0 = (edge + frac) * da, idx * db
            a, b, step = a0 + s * da, np.full_like(s, b0), (1e-4, 0.0)
        site, _ = project(rig, spec, R_pred, np.array([a0, a0 + step[0]]), np.array([b0, b0 + step[1]]))
        t = (site[1] - site[0]) / np.linalg.norm(site[1] - site[0])
        n = np.array([-t[1], t[0]])
        line, _ = project(rig, spec, R_true, a, b)
        along = (line - site[0]) @ t
        i = np.flatnonzero(np.diff(np.sign(along)))[0]
        cross = line[i] + along[i] / (along[i] - along[i + 1]) * (line[i + 1] - line[i])
        out.append((cross - site[0]) @ n)
        normals.append(n)
    return np.array(out), np.array(normals)


def test_offsets_measure_a_pose_error():
    rig, R, frames = setup(2)
    from gridvision.core.conventions import matrix_from_rotvec

    cam, spec = rig.cameras[0], rig.sensors[0]
    img = extract.normalise_image(frames[cam.name], 8)
    R_off = matrix_from_rotvec([0.0, 0.0, np.deg2rad(0.2)]) @ R  # about Z: Q1's view shifts along X
    lp = extract.measure_lines(img, Window.full(192, 165), cam, R_off, rig.grid, 50.0, 5.0, 3.4)
    assert len(lp) > 50 and np.abs(lp.offset_px).max() > 0.5
    # each offset is the distance, along the site's normal, from R_off's prediction to the
    # true line: the pose error seen through an independent projection
    want, normals = crossing_offsets(rig, spec, lp, R_off, R)
    assert np.einsum("ij,ij->i", normals, lp.normal_px).min() > 0.999
    assert np.abs(lp.offset_px - want).max() < EXTRACT_PX
    # predicted from the truth, the same sites are found where predicted
    truth = extract.measure_lines(img, Window.full(192, 165), cam, R, rig.grid, 50.0, 5.0, 3.4)
    assert len(truth) > 50 and np.abs(truth.offset_px).max() < EXTRACT_PX


def test_nodes_match_independent_projection():
    rig, R, frames = setup(3)
    for cam, spec in zip(rig.cameras, rig.sensors):
        img = extract.normalise_image(frames[cam.name], 8)
        lp = extract.measure_lines(img, Window.full(192, 165), cam, R, rig.grid, 50.0, 2.0, 3.4)
        nd = extract.nodes_from_lines(lp, cam, R, rig.grid, 50.0)
        assert len(nd) >= 9 and extract.count_nodes(lp, 72) == len(nd)
        uv, _ = project(rig, spec, R, nd.k * np.deg2rad(5), nd.j * np.deg2rad(5))
        assert np.abs(nd.uv_px - uv).max() < EXTRACT_PX


def test_detect_nodes_without_a_pose():
    rig, R, frames = setup(4)
    cam, spec = rig.cameras[0], rig.sensors[0]
    img = extract.normalise_image(frames[cam.name], 8)
    found = extract.detect_nodes(img, Window.full(192, 165), 3.4)
    A, B = visible_nodes(rig, spec, R, margin_px=0)
    truth, _ = project(rig, spec, R, A, B)
    # every junction found lies within 1.5 px of a true node, and the inner nodes are all found
    d = np.linalg.norm(found[:, None] - truth[None], axis=2)
    assert d.min(axis=1).max() < 1.5
    A2, B2 = visible_nodes(rig, spec, R, margin_px=8)
    inner, _ = project(rig, spec, R, A2, B2)
    d2 = np.linalg.norm(found[:, None] - inner[None], axis=2)
    assert (d2.min(axis=0) < 1.5).all()


def test_the_ridge_filter_is_scikit_images_hessian_eigenvalue():
    """detect_nodes' ridge filter, written out to keep ``skimage.feature`` (and ``scipy.stats``)
    out of a command's start, equals scikit-image's own Hessian and eigenvalue, to the bit."""
    from skimage.feature import hessian_matrix, hessian_matrix_eigvals

    _, _, frames = setup(5)
    img = extract.normalise_image(next(iter(frames.values())), 8)
    rng = np.random.default_rng(1)
    for image in (img, img.astype(np.float64), rng.random((40, 31))):
        for sigma in (0.8, 1.3, 2.6):
            ref = -hessian_matrix_eigvals(
                hessian_matrix(image, sigma=sigma, order="rc", use_gaussian_derivatives=False)
            )[1]
            got = extract.ridge_strength(image, sigma)
            assert got.dtype == ref.dtype and np.array_equal(got, ref), (image.dtype, sigma)
