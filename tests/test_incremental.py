"""The paper's incremental encoder: inverse against forward, counts against exact motion."""

import numpy as np
import pytest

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
    order = [3, 0, 4, 1, 2]                     # x2, t_s, y2, x1, y1
    (tmp_path / "perm.csv").write_text("\n".join(",".join(r[k] for k in order) for r in rows) + "\n")
    perm = inc.read_counts(tmp_path / "perm.csv")
    assert np.array_equal(perm.counts, back.counts) and np.array_equal(perm.t_s, back.t_s)
    a = inc.integrate_counts(spec, back).R_stator_from_rotor()
    b = inc.integrate_counts(spec, perm).R_stator_from_rotor()
    assert np.array_equal(a, b)
    # whole numbers written as floats are counts too
    (tmp_path / "f.csv").write_text("t_s,x1,y1,x2,y2\n0.1,3.0,-2,0,1e2\n")
    assert inc.read_counts(tmp_path / "f.csv").counts.tolist() == [[3, -2, 0, 100]]


@pytest.mark.parametrize("text, msg", [
    ("", "empty (expected a header t_s,x1,y1,x2,y2"),
    ("t_s,x1,y1,x2,y2\n", "no data rows after the header"),
    ("t_s,x1,y1,x2\n0,1,2,3\n", "row 1: expected 5 columns t_s,x1,y1,x2,y2 (in any order); missing column y2"),
    ("t_s,x1,y1,x2,y2,z\n0,1,2,3,4,5\n",
     "row 1: expected 5 columns t_s,x1,y1,x2,y2 (in any order); unknown column 'z'"),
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
])
def test_malformed_counts_are_refused_naming_file_and_row(tmp_path, text, msg):
    from gridvision._config import ConfigError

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
    assert main(["incremental", "recover", str(tmp_path / "perm.csv"), "--out", str(tmp_path / "b.csv"),
                 "--force"]) == 0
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
