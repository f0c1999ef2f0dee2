"""The compiled kernels (gridvision.core.kernels) against their numpy counterparts and independent
computations: rotations, grid angles, the line-point fit's pieces, the judge's scatter and
protection levels, the window probes, the raw-DN measurement path, the renderer's fast path and
image formation."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.core import conventions as cv
from gridvision.core import kernels as k
from gridvision.encoder import extract, judge, solvers
from gridvision.motion.trajectory import random_cone
from gridvision.render import RigRenderer
from gridvision.render.exact import ExactRenderer
from gridvision.render.imaging import ImageFormation
from gridvision.rig.spec import Window, preset

from tolerances import FAST_VS_GENERAL


def test_rotation_kernels_match_conventions():
    rng = np.random.default_rng(0)
    for _ in range(200):
        w = rng.normal(size=3) * rng.choice([1e-9, 1e-3, 0.5, 3.0])
        assert np.allclose(k.exp_so3(w), cv.exp_so3(w), atol=1e-15)
        R = cv.exp_so3(w)
        v, ok = k.log_so3(R)
        if ok:
            assert np.allclose(v, cv.log_so3(R), atol=1e-12)
        Ra, Rb = Rotation.random(2, random_state=int(rng.integers(1 << 30))).as_matrix()
        assert abs(k.angle_between(Ra, Rb) - cv.angle_between_rotations(Ra, Rb)) < 1e-13
        q = rng.normal(size=3)
        q /= np.linalg.norm(q)
        a, b = cv.rotor_alpha_beta_from_direction(q @ Ra)
        assert np.allclose(k.grid_angles(q, Ra), (a, b), atol=1e-14)
    # a relative rotation within 1e-6 rad of pi is left to scipy's log
    assert not k.log_so3(cv.exp_so3(np.array([np.pi - 1e-8, 0.0, 0.0])))[1]


def test_extrapolation_is_constant_angular_velocity():
    R0 = Rotation.random(random_state=3).as_matrix()
    w = np.array([0.3, -0.2, 0.5])  # rad/s, stator frame
    R1 = cv.exp_so3(w * 0.01) @ R0
    R2, ok = k.extrapolate(R0, R1, 0.0, 0.01, 0.025)
    assert ok and np.allclose(R2, cv.exp_so3(w * 0.025) @ R0, atol=1e-13)


def test_solve3_matches_numpy_and_flags_a_singular_matrix():
    rng = np.random.default_rng(1)
    for _ in range(100):
        A = rng.normal(size=(3, 3))
        b = rng.normal(size=3)
        x, ok = k.solve3(A, b)
        assert ok and np.allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
    assert not k.solve3(np.zeros((3, 3)), np.ones(3))[1]


def test_percentile_matches_numpy():
    rng = np.random.default_rng(2)
    r, r0 = rng.normal(size=57), rng.normal(size=57)
    inl = rng.random(57) > 0.3
    assert k.percentile_moved(r, r0, inl, 90.0) == pytest.approx(np.percentile(np.abs(r - r0)[inl], 90), rel=1e-14)
    assert k.percentile_moved(r, r0, np.zeros(57, bool), 90.0) == np.inf


def _scatter_reference(r, group, frac, min_sites=4):
    """Per edge, a straight line fitted by numpy.polyfit; scatter over the dof, residual RMS."""
    left, rr, dof = [], [], 0
    for g in np.unique(group):
        m = group == g
        if m.sum() < min_sites:
            continue
        c = np.polyfit(frac[m], r[m], 1)
        left.append(r[m] - np.polyval(c, frac[m]))
        rr.append(r[m])
        dof += m.sum() - 2
    left, rr = np.concatenate(left), np.concatenate(rr)
    return np.sqrt(np.sum(left**2) / dof), np.sqrt(np.mean(rr**2)), dof


def test_local_scatter_matches_a_per_edge_polyfit():
    rng = np.random.default_rng(3)
    group = np.repeat(np.arange(12) * 7919, 5)[rng.permutation(60)]
    frac = np.tile(extract.SITE_FRACTIONS, 12)
    r = 0.3 * frac + rng.normal(scale=0.05, size=60) + group * 1e-6
    group[:3] = 99  # an edge too short to count
    want = _scatter_reference(r, group, frac)
    got = judge.local_scatter_px(r, group, frac, np.ones(60, bool))
    assert got[2] == want[2] and np.allclose(got[:2], want[:2], rtol=1e-12)
    # the same through the edge keys
    sensor, fam, idx, edge = group % 2, (group // 2) % 2, group // 4, np.zeros(60, np.int64)
    keyed = judge.edge_scatter_px(r, sensor, fam, idx, edge, frac, np.ones(60, bool))
    assert keyed[2] == got[2] and np.allclose(keyed[:2], got[:2], rtol=1e-12)


def _observations(rng, n=120):
    R = Rotation.random(random_state=4).as_matrix()
    da = db = np.deg2rad(5.0)
    fam = rng.integers(0, 2, n)
    kk, jj = rng.integers(14, 22, n), rng.integers(0, 72, n)
    a = np.where(fam == 0, kk * da, rng.uniform(14, 22, n) * da) + rng.normal(scale=1e-4, size=n)
    b = np.where(fam == 1, jj * db, rng.uniform(0, 72, n) * db)
    d = cv.direction_from_rotor_alpha_beta(a, b) @ R.T
    return R, solvers.LineObservations(
        d, fam, np.where(fam == 0, kk, jj), np.full(n, 0.12), rng.integers(0, 2, n), np.zeros(n, np.int64), np.zeros(n)
    )


def test_sensor_checks_match_the_numpy_route():
    rng = np.random.default_rng(5)
    R, obs = _observations(rng)
    grid = preset("patent-dual").grid
    inl = rng.random(len(obs)) > 0.1
    th = judge.Thresholds()
    n, dis, pl = judge.sensor_evidence_rad(
        R,
        obs.d_stator,
        obs.family,
        obs.index,
        obs.mm_per_px,
        obs.sensor,
        inl,
        2,
        np.deg2rad(5.0),
        np.deg2rad(5.0),
        50.0,
        th,
    )
    for s in range(2):
        m = inl & (obs.sensor == s)
        r, H, g = solvers.normal_equations(R, obs, grid, 50.0, np.inf, m)
        assert n[s] == m.sum()
        assert dis[s] == pytest.approx(np.linalg.norm(np.linalg.solve(H, g)), rel=1e-9)
        lam = 1.0 / np.linalg.eigvalsh(H)[0]
        want = th.protection_k * np.sqrt(np.sum(r[m] ** 2) / (m.sum() - 3) * lam) + th.bias_px * np.sqrt(m.sum() * lam)
        assert pl[s] == pytest.approx(want, rel=1e-9)
        assert judge.protection_rad(H, r, th, m) == pytest.approx(want, rel=1e-9)


def test_stacked_observations_equal_a_concatenation():
    rng = np.random.default_rng(6)
    parts = [
        (
            rng.normal(size=(n, 3)),
            rng.integers(0, 2, n),
            rng.integers(0, 72, n),
            rng.random(n),
            rng.integers(0, 72, n),
            rng.random(n),
        )
        for n in (7, 11)
    ]
    got = k.stack_lines2(*parts[0], *parts[1])
    want = (
        [np.concatenate([p[i] for p in parts]) for i in range(4)]
        + [np.repeat([0, 1], [7, 11])]
        + [np.concatenate([p[i] for p in parts]) for i in (4, 5)]
    )
    for a, b in zip(got, want):
        assert np.array_equal(a, b)


def test_window_probes_are_the_camera_rays_on_the_sphere():
    for name in ("patent-dual", "patent-dual-misbuilt"):
        cam = preset(name).cameras[0]
        w = Window(10, 90, 20, 150)
        rows, cols = np.linspace(w.row0, w.row1, 5), np.linspace(w.col0, w.col1, 5)
        uu, vv = np.meshgrid(cols, rows)
        p, rng_mm = cam.intersect_sphere(np.stack([uu.ravel(), vv.ravel()], -1))
        want = p[np.isfinite(rng_mm)] / cam.radius_mm
        got = k.window_probes(w.row0, w.row1, w.col0, w.col1, extract.kernel_camera(cam), cam.radius_mm)
        assert got.shape == want.shape and np.allclose(got, want, atol=1e-12)


@pytest.mark.parametrize("depth", [8, 12])
def test_raw_frames_read_in_place_measure_as_their_normalised_copy(depth):
    # the tracker hands measure_lines the frame as read and the window to read from it: the same
    # points, to the bit, as the old route (slice, normalise to fractions, measure)
    rig = preset("patent-dual")
    cam = rig.cameras[0]
    R = random_cone(1, 30.0, seed=8).R_stator_from_rotor[0]
    img8 = RigRenderer(rig).render(R)[cam.name]
    raw = img8.astype(np.uint16) * 16 + 7 if depth == 12 else img8
    full = Window.full(192, 165)
    win = Window(41, 122, 48, 143)
    ref = extract.measure_lines(
        extract.normalise_image(raw[win.slices], depth), win, cam, R, rig.grid, rig.radius_mm, 4.0, 3.4
    )
    got = extract.measure_lines(raw, win, cam, R, rig.grid, rig.radius_mm, 4.0, 3.4, image_window=full, bit_depth=depth)
    assert len(ref) > 20
    for f in ref.__dataclass_fields__:
        assert np.array_equal(getattr(ref, f), getattr(got, f)), f


def test_atan2f_is_numpy_float32_arctan2_to_a_few_ulp():
    rng = np.random.default_rng(9)
    y = np.concatenate([rng.normal(size=20000), [0.0, 0.0, 1.0, -1.0, 0.0]]).astype(np.float32)
    x = np.concatenate([rng.normal(size=20000), [1.0, -1.0, 0.0, 0.0, 0.0]]).astype(np.float32)
    got = np.array([k._atan2f(a, b) for a, b in zip(y, x)], np.float32)
    want = np.arctan2(y.astype(float), x.astype(float))
    assert np.abs(got - want).max() < 4e-7


def test_compiled_render_path_matches_the_reference_grid_where_rays_miss_the_sphere():
    # a wide lens: the sphere's limb is in view, so some samples miss it (reflectance 0 there)
    base = preset("patent-single")
    s = dataclasses.replace(base.sensors[0], focal_px=(150.0, 150.0))
    rig = dataclasses.replace(base, sensors=(s,))
    fast = ExactRenderer(rig, rig.cameras[0])
    general = ExactRenderer(rig, rig.cameras[0])
    general._fast = False
    assert fast._fast and not fast.all_hit
    for R in random_cone(3, 45, seed=10).R_stator_from_rotor:
        a, b = fast.reflectance(R), general.reflectance(R)
        assert np.abs(a - b).max() < FAST_VS_GENERAL
        assert np.array_equal(a == 0, b == 0)


def test_compiled_image_formation_equals_numpy():
    rig = dataclasses.replace(preset("patent-single"))
    rig = dataclasses.replace(
        rig, illumination=dataclasses.replace(rig.illumination, vignetting=0.3, spot_amplitude=0.2)
    )
    cam = rig.cameras[0]
    form = ImageFormation(rig, cam, Window.full(192, 165))
    refl = np.random.default_rng(11).random((165, 192)).astype(np.float32)
    want = np.clip(
        np.rint((refl * form.gain_map + form.add_map) * form.full_scale + rig.noise.dark_dn), 0, form.full_scale
    ).astype(np.uint8)
    assert np.array_equal(form(refl, None), want)


def _count_nodes_reference(family, index, edge, frac, n_b, min_sites=3):
    """Dense bincounts over the (node, family) keys of both end nodes of every site's edge."""
    is_a = family == 0
    kk = np.concatenate([np.where(is_a, index, edge), np.where(is_a, index, edge + 1)])
    j = np.concatenate([np.where(is_a, edge, index), np.where(is_a, edge + 1, index)]) % n_b
    t = np.concatenate([frac, frac - 1.0])
    key = (kk * n_b + j) * 2 + np.concatenate([family, family])
    size = int(key.max()) + 2
    n = np.bincount(key, minlength=size)
    pos, neg = np.bincount(key, t > 0, size) > 0, np.bincount(key, t < 0, size) > 0
    good = ((n >= min_sites) & pos & neg)[: size // 2 * 2].reshape(-1, 2)
    return int((good[:, 0] & good[:, 1]).sum())


def test_node_counts_match_dense_bincounts():
    rng = np.random.default_rng(12)
    for _ in range(200):
        n = int(rng.integers(1, 200))
        fam = rng.integers(0, 2, n)
        idx = np.where(fam == 0, rng.integers(10, 14, n), rng.integers(0, 72, n))
        edge = np.where(fam == 0, rng.integers(0, 72, n), rng.integers(10, 14, n))
        frac = rng.choice(extract.SITE_FRACTIONS, n)
        assert k.count_nodes(fam, idx, edge, frac, 72, 3) == _count_nodes_reference(fam, idx, edge, frac, 72)
    n = 150
    fam = rng.integers(0, 2, n)
    idx = np.where(fam == 0, rng.integers(10, 14, n), rng.integers(0, 72, n))
    edge = np.where(fam == 0, rng.integers(0, 72, n), rng.integers(10, 14, n))
    frac = rng.choice(extract.SITE_FRACTIONS, n)
    sensor = rng.integers(0, 2, n)
    points, nodes = k.sensor_counts(fam, idx, edge, frac, sensor, np.ones(n, bool), 2, 72, 3)
    for s in range(2):
        m = sensor == s
        assert points[s] == m.sum() and nodes[s] == _count_nodes_reference(fam[m], idx[m], edge[m], frac[m], 72)


@pytest.mark.parametrize(
    "sigma_px,model", [(0.0, "discrete"), (0.7, "discrete"), (1.6, "discrete"), (0.7, "continuous")]
)
def test_profile_ink_is_the_profile_summed_over_the_blur_taps(sigma_px, model):
    """The profile fit's compiled model pixel: linefit.profile (the closed form, numpy) at each
    blur tap, weighted and summed; its x and W derivatives are the central differences of that."""
    from gridvision.encoder import linefit

    rng = np.random.default_rng(3)
    n, M = 7, 11
    nrm = rng.normal(size=(n, 2))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    taps, w, sig = linefit._blur_taps(sigma_px, nrm[:, 0], nrm[:, 1], model)
    x = rng.uniform(-5, 5, (n, M))
    W = rng.uniform(1.5, 3.5, (n, 1))
    a = np.maximum(np.abs(nrm[:, 0]), np.abs(nrm[:, 1]))[:, None]
    b = np.minimum(np.abs(nrm[:, 0]), np.abs(nrm[:, 1]))[:, None]
    P, dx, dW = k.profile_ink(x, W, a, b, np.ascontiguousarray(taps), w, float(sig))

    def ref(x, W):
        return sum(wt * linefit.profile(x - taps[:, t : t + 1], W, a, b, sig) for t, wt in enumerate(w))

    assert np.abs(P - ref(x, W)).max() < 1e-12
    h = 1e-6
    assert np.abs(dx - (ref(x + h, W) - ref(x - h, W)) / (2 * h)).max() < 1e-6
    assert np.abs(dW - (ref(x, W + h) - ref(x, W - h)) / (2 * h)).max() < 1e-6
    assert len(w) > 1 or sigma_px == 0.0 or model == "continuous"  # the taps were exercised
