"""The paper's incremental encoder: inverse against forward, counts against exact motion."""

import numpy as np

from gridvision import conventions as cv
from gridvision import incremental as inc
from gridvision import mousesensor as ms
from gridvision.trajectory import table2


def test_inverse_against_forward_on_random_states():
    rng = np.random.default_rng(0)
    for _ in range(500):
        g = rng.uniform(0, np.deg2rad(80))
        a = rng.uniform(-np.pi, np.pi)
        th = rng.uniform(np.deg2rad(5), np.deg2rad(60))
        w = rng.normal(size=3)
        v = inc.forward(w, g, a, th, 75.0)
        assert np.allclose(inc.inverse(v, g, a, th, 75.0), w, atol=1e-9)
        # the closed form is the matrix inverse of eq. 9
        assert np.allclose(np.linalg.inv(inc.forward_matrix(g, a, th)) @ v / 75.0, w, atol=1e-9)


def test_forward_matches_cross_product():
    # eq. 9 against v_k = w x r_k seen in the sensor frame, with w = w_X X + w_Y Y + w_z z
    rng = np.random.default_rng(1)
    R, th = 75.0, np.deg2rad(22)
    for _ in range(100):
        g, a = rng.uniform(0, 1.2), rng.uniform(-3, 3)
        z = np.array([np.sin(g) * np.cos(a), np.sin(g) * np.sin(a), np.cos(g)])
        wX, wY, wz = rng.normal(size=3)
        w = np.array([wX, wY, 0]) + wz * z
        r1, r2 = np.array([0, 0, R]), R * np.array([-np.sin(th), 0, np.cos(th)])
        v1, v2 = np.cross(w, r1), np.cross(w, r2)
        x2 = np.array([np.cos(th), 0, np.sin(th)])
        expect = [v1[0], v1[1], v2[1]]
        assert np.allclose(inc.forward([wX, wY, wz], g, a, th, R), expect)
        assert np.isclose(v2 @ x2, v1[0])       # v_x2 repeats v_x1


def test_singular_case_and_near_90():
    th = np.deg2rad(22)
    d = np.array([0.1, -0.2, 0.05])
    got = inc.inverse(d, 0.0, 0.0, th, 75.0)
    assert np.isclose(got[0], -d[1] / 75) and np.isclose(got[1], d[0] / 75)
    assert np.isclose(got[2], (np.cos(th) * d[1] - d[2]) / (75 * np.sin(th)))
    # the inverse blows up as gamma -> 90 deg (cos gamma in the denominator)
    w = np.array([0.1, 0.2, 0.3])
    for g in np.deg2rad([89.0, 89.9]):
        v = inc.forward(w, g, 0.3, th, 75.0)
        assert np.allclose(inc.inverse(v, g, 0.3, th, 75.0), w, rtol=1e-6)
    assert np.linalg.cond(inc.forward_matrix(np.deg2rad(89.99), 0.3, th)) > 1e3


def test_universal_joint_relation():
    t_in = np.linspace(-1.4, 1.4, 9)
    assert np.allclose(inc.universal_joint_out(t_in, 0.0), t_in)
    g = np.deg2rad(30)
    assert np.allclose(np.tan(inc.universal_joint_out(t_in, g)), np.tan(t_in) / np.cos(g))


def test_integrated_counts_follow_table2_within_quantisation():
    spec = inc.IncrementalSpec()
    for grp in ("X", "z"):
        tr = table2((grp,), frame_rate_hz=1500.0, dwell_s=0.2, transition_s=0.5)
        res = inc.integrate_counts(spec, inc.simulate_counts(spec, tr.R_stator_from_rotor, tr.t_s))
        idx = np.minimum(np.searchsorted(tr.t_s, res.t_s), len(tr) - 1)
        truth = cv.paper_angles_from_matrix(tr.R_stator_from_rotor[idx])[:, :3]
        err = np.rad2deg(np.abs(res.phi - truth)).max(axis=0)
        # one count is 1 / 19.49 mm = 0.039 deg at R = 75 mm; d_phi_z differences two readouts
        # over sin(theta) = 0.37: a few counts' worth at most
        assert err.max() < 0.2


def test_missed_counts_make_it_drift():
    spec = inc.IncrementalSpec(missed_count_low=-4.0, missed_count_high=0.0)
    tr = table2(("X",), frame_rate_hz=1500.0, dwell_s=0.2, transition_s=0.5)
    cm = inc.simulate_counts(spec, tr.R_stator_from_rotor, tr.t_s)
    clean = inc.integrate_counts(inc.IncrementalSpec(), cm)
    noisy = inc.integrate_counts(spec, cm)
    assert np.abs(noisy.phi - clean.phi)[-1].max() > np.deg2rad(1.0)


def test_image_correlation_counts_match_the_kinematic_model():
    spec, m = inc.IncrementalSpec(), ms.MouseSensorSpec()
    tr = table2(("XY",), frame_rate_hz=1500.0, dwell_s=0.05, transition_s=0.3)
    frames = ms.sensor_frames(spec, m, tr.R_stator_from_rotor)
    assert frames.shape[1:] == (2, 16, 16)
    ci = ms.counts_from_images(spec, m, frames, tr.t_s)
    ck = inc.simulate_counts(spec, tr.R_stator_from_rotor, tr.t_s)
    assert np.abs(np.cumsum(ci.counts, 0) - np.cumsum(ck.counts, 0)).max() <= 3
