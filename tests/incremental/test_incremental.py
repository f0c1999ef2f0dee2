"""The paper's incremental encoder: inverse against forward, counts against exact motion."""

import numpy as np
import pytest

from gridvision.core import conventions as cv
from gridvision.incremental import model as inc
from gridvision.incremental import mousesensor as ms
from gridvision.motion.trajectory import table2

from tolerances import QUANTISATION_MAX_DEG


def _readouts_by_cross_product(w, z, th, R):
    """(v_x1, v_y1, v_y2) of w = w_X X + w_Y Y + w_z z from v_k = w x r_k seen in the sensor
    frames, written from the paper's eq. 4, 5, 7, 8 without gridvision."""
    omega = np.array([w[0], w[1], 0.0]) + w[2] * np.asarray(z)
    r1, r2 = np.array([0.0, 0.0, R]), R * np.array([-np.sin(th), 0.0, np.cos(th)])
    v1, v2 = np.cross(omega, r1), np.cross(omega, r2)
    return np.array([v1[0], v1[1], v2[1]])


def _shaft(phi_X, phi_Y):
    """Unit shaft from the tilt angles: x_P = z_P tan phi_Y, y_P = -z_P tan phi_X (eq. 10, 10b's
    sign corrected)."""
    d = np.array([np.tan(phi_Y), -np.tan(phi_X), 1.0])
    return d / np.linalg.norm(d)


def test_inverse_against_independent_cross_products_on_random_states():
    # the readouts come from cross products, not from inc.forward, so the closed-form eq. 11
    # (with its corrected sign) is checked against the physics, not against its own matrix
    rng = np.random.default_rng(0)
    for _ in range(500):
        g = rng.uniform(0, np.deg2rad(80))
        a = rng.uniform(-np.pi, np.pi)
        th = rng.uniform(np.deg2rad(5), np.deg2rad(60))
        w = rng.normal(size=3)
        z = [np.sin(g) * np.cos(a), np.sin(g) * np.sin(a), np.cos(g)]
        v = _readouts_by_cross_product(w, z, th, 75.0)
        assert np.allclose(inc.inverse(v, g, a, th, 75.0), w, atol=1e-9)
        assert np.allclose(inc.forward(w, g, a, th, 75.0), v, atol=1e-9)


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
        assert np.isclose(v2 @ x2, v1[0])  # v_x2 repeats v_x1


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
        assert err.max() < QUANTISATION_MAX_DEG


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
    assert np.abs(ci.counts - ck.counts).max() <= 1  # per frame
    assert np.abs(np.cumsum(ci.counts, 0) - np.cumsum(ck.counts, 0)).max() <= 3


def _counts(tmp_path):
    spec = inc.IncrementalSpec()
    tr = table2(("XY",), frame_rate_hz=1500.0, dwell_s=0.05, transition_s=0.2)
    cm = inc.simulate_counts(spec, tr.R_stator_from_rotor, tr.t_s)
    inc.write_counts(tmp_path / "counts.csv", cm)
    return spec, cm


def test_counts_csv_is_read_by_header_names(tmp_path):
    spec, cm = _counts(tmp_path)
    back = inc.read_counts(tmp_path / "counts.csv")
    assert np.allclose(back.t_s, cm.t_s, rtol=1e-8) and np.array_equal(back.counts, cm.counts)
    # the same columns in another order (read by position this was a 28 deg error)
    rows = [line.split(",") for line in (tmp_path / "counts.csv").read_text().splitlines()]
    order = [3, 0, 4, 1, 2]  # x2, t_s, y2, x1, y1
    (tmp_path / "perm.csv").write_text("\n".join(",".join(r[k] for k in order) for r in rows) + "\n")
    perm = inc.read_counts(tmp_path / "perm.csv")
    assert np.array_equal(perm.counts, back.counts) and np.array_equal(perm.t_s, back.t_s)
    a = inc.integrate_counts(spec, back).R_stator_from_rotor()
    b = inc.integrate_counts(spec, perm).R_stator_from_rotor()
    assert np.array_equal(a, b)
    # whole numbers written as floats are counts too
    (tmp_path / "f.csv").write_text("t_s,x1,y1,x2,y2\n0.1,3.0,-2,0,1e2\n")
    assert inc.read_counts(tmp_path / "f.csv").counts.tolist() == [[3, -2, 0, 100]]


@pytest.mark.parametrize(
    "text, msg",
    [
        ("", "empty (expected a header t_s,x1,y1,x2,y2"),
        ("t_s,x1,y1,x2,y2\n", "no data rows after the header"),
        ("t_s,x1,y1,x2\n0,1,2,3\n", "row 1: expected 5 columns t_s,x1,y1,x2,y2 (in any order); missing column y2"),
        (
            "t_s,x1,y1,x2,y2,z\n0,1,2,3,4,5\n",
            "row 1: expected 5 columns t_s,x1,y1,x2,y2 (in any order); unknown column 'z'",
        ),
        ("t_s,x1,y1,x2,x2\n0,1,2,3,4\n", "row 1: column 'x2' appears twice"),
        ("t_s,x1,y1,x2,y2\n0,1,2,3,4\n1,1,2,3,4,5\n", "row 3: 6 fields, the header has 5"),
        ("t_s,x1,y1,x2,y2\n0,1,2,3,4\n1,1,2,3\n", "row 3: 4 fields, the header has 5"),
        ("t_s,x1,y1,x2,y2\n0,1,2.5,3,4\n", "row 2, column 'y1': '2.5' is not a whole number of counts"),
        ("t_s,x1,y1,x2,y2\n0,1,2,nan,4\n", "row 2, column 'x2': 'nan' is not a whole number of counts"),
        ("t_s,x1,y1,x2,y2\n0,1,2,3,inf\n", "row 2, column 'y2': 'inf' is not a whole number of counts"),
        ("t_s,x1,y1,x2,y2\n0,1,two,3,4\n", "row 2, column 'y1': not a number: 'two'"),
        ("t_s,x1,y1,x2,y2\nnan,1,2,3,4\n", "row 2, column 't_s': 'nan' is not a finite time"),
        ("t_s,x1,y1,x2,y2\n1,1,2,3,4\n0.5,1,2,3,4\n", "row 3, column 't_s': 0.5 after 1; times must increase strictly"),
        ("# made by hand\nt_s,x1,y1,x2,y2\n1,1,2,3,4\n1,1,2,3,4\n", "row 4, column 't_s': 1 after 1"),
    ],
)
def test_malformed_counts_are_refused_naming_file_and_row(tmp_path, text, msg):
    from gridvision.core.config import ConfigError

    p = tmp_path / "counts.csv"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        inc.read_counts(p)
    assert str(exc.value).startswith(f"{p}: ") and msg in str(exc.value), str(exc.value)


def test_incremental_cli_reads_by_name_and_keeps_existing_outputs(tmp_path, capsys):
    from gridvision.cli import main

    _counts(tmp_path)
    rows = [line.split(",") for line in (tmp_path / "counts.csv").read_text().splitlines()]
    (tmp_path / "perm.csv").write_text("\n".join(",".join(r[k] for k in (4, 3, 2, 1, 0)) for r in rows) + "\n")
    assert main(["incremental", "recover", str(tmp_path / "counts.csv"), "--out", str(tmp_path / "a.csv")]) == 0
    assert main(["incremental", "recover", str(tmp_path / "perm.csv"), "--out", str(tmp_path / "b.csv")]) == 0
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()
    assert main(["incremental", "recover", str(tmp_path / "perm.csv"), "--out", str(tmp_path / "b.csv")]) == 2
    assert "b.csv: exists (use --force to replace it)" in capsys.readouterr().err
    assert (
        main(["incremental", "recover", str(tmp_path / "perm.csv"), "--out", str(tmp_path / "b.csv"), "--force"]) == 0
    )
    (tmp_path / "short.csv").write_text("t_s,x1,y1,x2,y2\n0.001,0,0,0,0\n")
    assert main(["incremental", "recover", str(tmp_path / "short.csv"), "--out", str(tmp_path / "c.csv")]) == 2
    assert "fewer than one computer cycle" in capsys.readouterr().err and not (tmp_path / "c.csv").exists()


def test_incremental_commands_where_nothing_can_work_exit_2(tmp_path, capsys):
    from gridvision.cli import main

    (tmp_path / "one.csv").write_text("t_s,qw,qx,qy,qz\n0,1,0,0,0\n")
    one = str(tmp_path / "one.csv")
    assert main(["incremental", "simulate", "--trajectory", one, "--out", str(tmp_path / "s")]) == 2
    assert "one orientation gives no motion to count" in capsys.readouterr().err and not (tmp_path / "s").exists()
    assert main(["incremental", "paper", "--out", str(tmp_path / "p"), "--missed-low", "nan"]) == 2
    assert "incremental.missed_count_low: expected a finite number" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


# ------------------------------------------------------------------ the paper's Fig. 8, Table 2


def _independent_one_calculation(phi, d_mm, th, R):
    """One calculation of eq. 11-13 from first principles: the 3 x 3 map of (w_X, w_Y, w_z) to
    the readouts built column by column from cross products and solved numerically."""
    z = _shaft(phi[0], phi[1])
    A = np.stack([_readouts_by_cross_product(e, z, th, R) for e in np.eye(3)], axis=1)
    new = np.asarray(phi, float) + np.linalg.solve(A, d_mm)
    zn = _shaft(new[0], new[1])
    alpha = np.arctan2(zn[1], zn[0]) if np.hypot(zn[0], zn[1]) > 1e-12 else 0.0
    return new, alpha, np.arccos(zn[2]), R * zn


def test_paper_step_against_an_independent_calculation_and_the_integration():
    spec = inc.IncrementalSpec()
    th, R = np.deg2rad(spec.theta_deg), spec.radius_mm
    rng = np.random.default_rng(4)
    for _ in range(200):
        phi = np.r_[rng.uniform(-0.6, 0.6, 2), rng.uniform(-1, 1)] * (rng.uniform() > 0.1)  # some at rest
        d = rng.normal(scale=0.3, size=3)
        got = inc.paper_step(phi, d, th, R)
        want = _independent_one_calculation(phi, d, th, R)
        for a, b in zip(got, want):
            assert np.allclose(a, b, atol=1e-10)
    # paper mode of integrate_counts is paper_step cycle after cycle
    n = inc.cycle_frames(spec)
    counts = inc.CountModel(np.arange(1, 3 * n + 1) / spec.frame_rate_hz, rng.integers(-3, 4, size=(3 * n, 4)))
    res = inc.integrate_counts(spec, counts, mode="paper")
    phi = np.zeros(3)
    for i in range(3):
        c = counts.counts[i * n : (i + 1) * n].sum(axis=0)
        phi, a, g, _ = inc.paper_step(phi, c[[0, 1, 3]] / spec.counts_per_mm, th, R)
        assert np.allclose(res.phi[i], phi) and np.isclose(res.alpha[i], a) and np.isclose(res.gamma[i], g)


def test_fig8_reproduction_is_pinned_by_an_independent_computation():
    from gridvision.incremental import paperstudy as ps

    spec = inc.IncrementalSpec()
    th, R = np.deg2rad(spec.theta_deg), spec.radius_mm
    readouts, draws, seed = (1, 2, 3, 5, 8, 20), 30, 11
    f8 = ps.fig8_paper(spec, readouts=readouts, draws=draws, inclined_gamma_deg=(0.0, 45.0), seed=seed)
    # the same noise, drawn as the docstring says, through the independent calculation
    noise = np.random.default_rng(seed).uniform(-4.0, 0.0, size=(len(readouts) * draws, 4))
    d_phi, d_rp, flips = [], [], []
    for k, c in enumerate(readouts):
        dp, dr, fl = [], [], 0
        for j in range(draws):
            n = noise[k * draws + j]
            clean = np.full(4, float(c))
            p0, a0, _, r0 = _independent_one_calculation(np.zeros(3), clean[[0, 1, 3]] / spec.counts_per_mm, th, R)
            p1, a1, _, r1 = _independent_one_calculation(
                np.zeros(3), (clean + n)[[0, 1, 3]] / spec.counts_per_mm, th, R
            )
            dp.append(np.rad2deg(np.abs(p1 - p0)))
            dr.append(np.abs(r1 - r0) * 1000)
            fl += abs((a1 - a0 + np.pi) % (2 * np.pi) - np.pi) > np.pi / 4
        d_phi.append(np.max(dp, axis=0))
        d_rp.append(np.max(dr, axis=0))
        flips.append(fl / draws)
    rest = f8["at_rest"]
    assert np.allclose(rest["max_abs_d_phi_deg"], d_phi, atol=1e-9)
    assert np.allclose(rest["max_abs_d_rP_um"], d_rp, atol=1e-6)
    assert np.allclose(rest["alpha_flip_share"], flips)
    # what the paper says of its Fig. 8: the shaft position moves by at most 4 counts (about
    # 200 um, "4 times the resolution"); phi_z moves more than phi_X, phi_Y; alpha jumps only
    # near gamma = 0
    count_um = 1000.0 / spec.counts_per_mm
    assert max(rest["overall_max_abs_d_rP_um"][:2]) <= 4 * count_um * 1.001
    assert max(rest["overall_max_abs_d_rP_um"][:2]) > 3 * count_um
    ph = rest["overall_max_abs_d_phi_deg"]
    assert ph[2] > 2 * max(ph[:2])
    assert rest["alpha_flip_share"][0] > 0.5 and rest["alpha_flip_share"][-1] == 0.0
    assert rest["largest_readout_with_alpha_flip"] < 4  # a readout the noise can turn over
    # our extension: from a shaft inclined 45 deg the same noise moves the angles more
    assert f8["inclined"]["max_abs_d_phi_deg"][1][0] > f8["inclined"]["max_abs_d_phi_deg"][0][0]


def test_table2_reproduction_has_both_modes_paths_and_the_printed_column():
    from gridvision.incremental import paperstudy as ps
    from gridvision.motion.trajectory import table2 as t2

    spec = inc.IncrementalSpec()
    rows = ps.reproduce_table2(spec, dwell_s=0.2, transition_s=0.5)
    by = {(r["group"], r["step"]): r for r in rows}
    assert len(rows) == 32
    # Table 2's own column beside the one recomputed from its values
    assert by[("Y", 2)]["paper_max_err_printed"] == 0.10 and np.isclose(by[("Y", 2)]["paper_max_err"], 0.17)
    assert by[("X", 0)]["paper_max_err_printed"] is None
    # on combined motion the paper mode's angle adding dominates; so3 on the same counts does not
    xyz = [r for r in rows if r["group"] == "XYz"]
    assert max(r["simulated_max_err"] for r in xyz) > 0.3 > 0.1 > max(r["simulated_so3_max_err"] for r in xyz)
    # one axis from rest: the two modes agree
    for r in (r for r in rows if r["group"] in ("X", "Y", "z")):
        assert abs(r["simulated_max_err"] - r["simulated_so3_max_err"]) < 0.01
    # the paths: slerp is the project's table2; angles reaches the same specified orientations
    sl = ps.table2_path("XYz", 1500.0, 0.2, 0.5, "slerp")
    an = ps.table2_path("XYz", 1500.0, 0.2, 0.5, "angles")
    ref = t2(("XYz",), frame_rate_hz=1500.0, dwell_s=0.2, transition_s=0.5)
    assert np.array_equal(sl.R_stator_from_rotor, ref.R_stator_from_rotor) and an.label == ref.label
    dwell = np.array([lab != "moving" for lab in an.label])
    assert np.allclose(an.R_stator_from_rotor[dwell], ref.R_stator_from_rotor[dwell], atol=1e-9)
    assert not np.allclose(an.R_stator_from_rotor, ref.R_stator_from_rotor, atol=1e-3)


def test_drift_study_is_the_bias_of_the_noise_mean():
    from gridvision.incremental import paperstudy as ps

    spec = inc.IncrementalSpec()
    d = ps.missed_count_drift_study(spec, duration_s=1.2)
    # -2 counts per readout per cycle turn the shaft at 2 / 19.49 / 75 rad per 7-frame cycle
    want = np.rad2deg(2.0 / spec.counts_per_mm / spec.radius_mm / (7 / spec.frame_rate_hz))
    assert np.isclose(d["bias_rate_deg_s"], want) and 16.0 < want < 17.5
    # after 1 s the tilt errors are about that bias's second's worth
    assert all(10.0 < abs(v) < 25.0 for v in d["error_noisy_at_1s_deg"][:2])


def test_recover_defaults_to_so3_and_keeps_paper_mode(tmp_path, capsys):
    from gridvision.cli import build_parser, main

    spec = inc.IncrementalSpec()
    tr = table2(("XYz",), frame_rate_hz=1500.0, dwell_s=0.1, transition_s=0.5)
    inc.write_counts(tmp_path / "counts.csv", inc.simulate_counts(spec, tr.R_stator_from_rotor, tr.t_s))
    out = {}
    for name, extra in (("default", []), ("so3", ["--mode", "so3"]), ("paper", ["--mode", "paper"])):
        assert (
            main(
                ["incremental", "recover", str(tmp_path / "counts.csv"), "--out", str(tmp_path / f"{name}.csv"), *extra]
            )
            == 0
        )
        out[name] = (tmp_path / f"{name}.csv").read_text()
    assert "mode so3" in capsys.readouterr().out
    assert out["default"] == out["so3"] != out["paper"]
    assert build_parser().parse_args(["incremental", "recover", "x", "--out", "y"]).mode == "so3"
