"""gridvision compare: pose files read by header, aligned by time, errors per DOF and status.

Reference errors are computed here with quaternion algebra written out in numpy (q_err = q_est
q_true^*, angle 2 atan2(|v|, |w|)), not through gridvision.tools.compare or scipy."""

import csv
import json

import numpy as np
import pytest

from gridvision.cli import main
from gridvision.core import conventions as cv
from gridvision.core.config import ConfigError
from gridvision.io import files as gio
from gridvision.tools import compare as cm

# --------------------------------------------------------------------------- independent reference


def _qmul(a, b):
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        -1,
    )


def _quat_about(axis, angle_deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    h = np.deg2rad(np.asarray(angle_deg, float))[..., None] / 2.0
    return np.concatenate([np.cos(h), np.sin(h) * axis], -1)


def _ref_error(q_est, q_true):
    """(angle deg, rotation vector deg (n, 3)) of R_est R_true^T from unit quaternions (w, x, y, z)."""
    conj = q_true * np.array([1.0, -1.0, -1.0, -1.0])
    e = _qmul(q_est, conj)
    e = np.where(e[..., :1] < 0, -e, e)  # the short way round
    s = np.linalg.norm(e[..., 1:], axis=-1)
    ang = 2.0 * np.arctan2(s, e[..., 0])
    axis = np.where(s[..., None] > 0, e[..., 1:] / np.where(s > 0, s, 1.0)[..., None], 0.0)
    return np.rad2deg(ang), np.rad2deg(ang)[..., None] * axis


def _write_poses(path, t, q, status, prot=None, amb=None, frame=True):
    cols = (["frame"] if frame else []) + [
        "t_s",
        "status",
        "qw",
        "qx",
        "qy",
        "qz",
        "protection_deg",
        "spin_ambiguity_deg",
        "reason",
    ]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for i in range(len(t)):
            qq = ["", "", "", ""] if q[i] is None else [f"{v:.15f}" for v in q[i]]
            w.writerow(
                ([i] if frame else [])
                + [
                    f"{t[i]:.9g}",
                    status[i],
                    *qq,
                    "" if prot is None or prot[i] is None else prot[i],
                    "" if amb is None else amb[i],
                    "a, reason",
                ]
            )


# --------------------------------------------------------------------------- errors and time alignment


def test_truth_is_slerped_at_the_poses_times(tmp_path):
    # truth: a constant 90 deg/s about a fixed axis, 100 Hz; slerp between two of its rows is exact
    axis = np.array([0.3, -0.5, 0.8])
    tt = np.arange(101) / 100.0
    qt = _quat_about(axis, 90.0 * tt)
    gio.write_truth(tmp_path / "truth.csv", tt, cv.matrix_from_quat_wxyz(qt))
    # poses between the truth rows, each off by a known rotation about stator Z; the last outside
    tp = np.array([0.0, 0.015, 0.3333, 0.5, 0.99, 1.2])
    off = np.array([0.0, 0.3, -1.5, 20.0, 0.01, 0.0])
    q_true_at = _quat_about(axis, 90.0 * tp)
    qp = _qmul(_quat_about([0, 0, 1], off), q_true_at)  # R_est = Rz(off) R_true
    _write_poses(tmp_path / "poses.csv", tp, list(qp), ["ok"] * len(tp))
    res = cm.compare_files(tmp_path / "poses.csv", tmp_path / "truth.csv")
    assert res.compared.tolist() == [True] * 5 + [False]  # 1.2 s is beyond the truth's 1.0 s
    assert res.exact_time.tolist() == [True, False, False, True, True, False]
    ang, rv = _ref_error(qp[:5], q_true_at[:5])
    assert np.allclose(ang, np.abs(off[:5]), atol=1e-9)  # the reference itself
    assert np.allclose(res.column("err_total_deg")[:5], ang, atol=1e-7)
    assert np.allclose(res.errors[:5, 1:4], rv, atol=1e-7)  # about X, Y, Z, signed
    assert np.allclose(res.column("err_about_z_deg")[:5], off[:5], atol=1e-7)
    assert np.isnan(res.errors[5]).all()
    st = res.stats()
    assert st["all"]["rows"] == 6 and st["all"]["compared"] == 5
    assert np.isclose(st["ok"]["err_total_deg"]["max"], 20.0, atol=1e-7)
    assert np.isclose(st["ok"]["err_total_deg"]["rms"], np.sqrt(np.mean(off[:5] ** 2)), atol=1e-7)
    assert any("slerp-interpolated" in n for n in res.notes)
    assert any("1 poses outside the truth's time span" in n for n in res.notes)


def test_angle_errors_are_wrapped_per_dof(tmp_path):
    # the patent's spin 179 deg against -179 deg is 2 deg apart, not 358; the paper's phi_z too
    A, Phi = np.deg2rad(60.0), np.deg2rad(50.0)
    Theta = np.arccos(np.sqrt(1.0 - np.cos(A) ** 2 - np.cos(Phi) ** 2))
    R_true = cv.matrix_from_patent_angles(A, Phi, Theta, np.deg2rad(179.0))
    R_est = cv.matrix_from_patent_angles(A, Phi, Theta, np.deg2rad(-179.0))
    t = np.array([0.0, 1.0])
    gio.write_truth(tmp_path / "truth.csv", t, np.stack([R_true, R_true]))
    gio.write_truth(tmp_path / "poses.csv", t, np.stack([R_est, R_true]))
    res = cm.compare_files(tmp_path / "poses.csv", tmp_path / "truth.csv")
    assert np.isclose(res.column("err_spin_deg")[0], 2.0, atol=1e-6)
    assert np.allclose(res.errors[0, 7:10], 0.0, atol=1e-6)  # the shaft did not move: A, Phi, Theta
    assert np.isclose(res.column("err_total_deg")[0], 2.0, atol=1e-6)  # a 2 deg turn about the shaft
    assert np.isclose(abs(res.column("err_phi_z_deg")[0]), 2.0, atol=1e-6)
    assert np.allclose(res.errors[1], 0.0, atol=1e-7)
    # the paper's angles: phi_X off by 0.7 deg (the others held) reads as 0.7 on phi_X alone
    R1 = cv.matrix_from_paper_angles(*np.deg2rad([10.0, -5.0, 170.0]))
    R2 = cv.matrix_from_paper_angles(*np.deg2rad([10.7, -5.0, -170.0]))
    gio.write_truth(tmp_path / "t2.csv", t, np.stack([R1, R1]))
    gio.write_truth(tmp_path / "p2.csv", t, np.stack([R2, R1]))
    res = cm.compare_files(tmp_path / "p2.csv", tmp_path / "t2.csv")
    assert np.allclose(res.errors[0, 4:7], [0.7, 0.0, 20.0], atol=1e-6)
    assert cm.wrap_deg(180.0) == -180.0 and cm.wrap_deg(-181.0) == 179.0


def test_status_rows_without_pose_wrong_ok_and_modulo_spin(tmp_path):
    t = np.arange(5) * 0.1
    R = cv.matrix_from_paper_angles(*np.deg2rad([[3.0, 4.0, 5.0]] * 5).T)
    q_true = cv.quat_wxyz_from_matrix(R)
    gio.write_truth(tmp_path / "truth.csv", t, R)
    q_u = lambda deg: _quat_about(R[0][:, 0], deg)  # noqa: E731  (about the shaft, stator frame)
    q = [
        _qmul(q_u(0.01), q_true[0]),  # ok, within its 0.02 deg
        _qmul(q_u(0.05), q_true[1]),  # ok, 0.05 deg beyond its 0.02: wrong-ok
        _qmul(q_u(5.0 + 0.002), q_true[2]),  # ambiguous: a 5 deg spin symmetry off
        None,  # lost: no pose
        _qmul(q_u(0.003), q_true[4]),
    ]  # ok without a protection level: no promise
    status = ["ok", "ok", "ambiguous", "lost", "ok"]
    _write_poses(tmp_path / "poses.csv", t, q, status, prot=[0.02, 0.02, 0.5, None, None], amb=[0, 0, 5, 0, 0])
    res = cm.compare_files(tmp_path / "poses.csv", tmp_path / "truth.csv")
    assert np.allclose(res.column("err_total_deg"), [0.01, 0.05, 5.002, np.nan, 0.003], atol=1e-6, equal_nan=True)
    assert res.wrong_ok.tolist() == [False, True, False, False, True]
    st = res.stats()
    assert list(st) == ["ok", "ambiguous", "lost", "all"]
    assert (st["lost"]["rows"], st["lost"]["with_pose"], st["lost"]["compared"]) == (1, 0, 0)
    assert st["lost"]["err_total_deg"] is None
    assert st["ok"]["wrong_ok"] == 2 and st["all"]["compared"] == 4
    assert st["ok"]["max_error_over_protection"] == np.inf  # the ok row without a protection level
    # modulo the row's spin ambiguity the ambiguous pose is 0.002 deg off
    mod = cm.compare_files(tmp_path / "poses.csv", tmp_path / "truth.csv", modulo_spin=True)
    assert np.isclose(mod.column("err_total_deg")[2], 0.002, atol=1e-6)
    assert np.allclose(mod.column("err_total_deg")[[0, 1, 4]], [0.01, 0.05, 0.003], atol=1e-6)
    text = "\n".join(cm.summary_lines(res))
    assert "lost" in text and "n/a" in text and "nan" not in text
    rows = list(csv.DictReader(cm.errors_csv_text(res).splitlines()))
    assert [r["status"] for r in rows] == status and rows[3]["err_total_deg"] == "" and rows[1]["wrong_ok"] == "1"
    data = json.loads(cm.summary_json(res), parse_constant=lambda c: pytest.fail(f"{c} in strict JSON"))
    assert data["by_status"]["lost"]["err_total_deg"] is None and data["by_status"]["ok"]["wrong_ok"] == 2


def test_every_orientation_convention_reads_the_same(tmp_path):
    rng = np.random.default_rng(4)
    t = np.arange(6) * 0.05
    R = cv.matrix_from_rotvec(rng.normal(0, 0.4, (6, 3)))
    Re = cv.matrix_from_rotvec(rng.normal(0, 0.01, (6, 3))) @ R
    gio.write_truth(tmp_path / "truth.csv", t, R)
    gio.write_truth(tmp_path / "q.csv", t, Re)
    ref = cm.compare_files(tmp_path / "q.csv", tmp_path / "truth.csv")
    pap = np.rad2deg(cv.paper_angles_from_matrix(Re)[:, :3])
    pat = np.rad2deg(cv.patent_angles_from_matrix(Re))
    rv = np.rad2deg(cv.rotvec_from_matrix(Re))
    for name, cols, vals in (
        ("rotvec", "rx_deg,ry_deg,rz_deg", rv),
        ("patent", "A_deg,Phi_deg,Theta_deg,spin_deg", pat),
        ("paper", "phi_x_deg,phi_y_deg,phi_z_deg", pap),
    ):
        p = tmp_path / f"{name}.csv"
        p.write_text(
            "# a comment line\n"
            + f"t_s,{cols}\n"
            + "".join(f"{ti:.9g}," + ",".join(f"{v:.12f}" for v in row) + "\n" for ti, row in zip(t, vals))
        )
        res = cm.compare_files(p, tmp_path / "truth.csv")
        assert res.poses.convention == name
        assert np.allclose(res.errors, ref.errors, atol=1e-7), name
        assert set(res.poses.status) == {"unjudged"} and res.poses.protection_deg is None


def test_incremental_cycles_against_the_sensor_frame_truth(tmp_path):
    # incremental recover: one row per computer cycle against a truth of one row per sensor frame
    from gridvision.incremental import model as inc
    from gridvision.motion.trajectory import load_trajectory, resample

    spec = inc.IncrementalSpec()
    traj = resample(load_trajectory("demo"), spec.frame_rate_hz)
    counts = inc.simulate_counts(spec, traj.R_stator_from_rotor, traj.t_s)
    out = inc.integrate_counts(spec, counts, mode="so3")
    gio.write_truth(tmp_path / "truth.csv", traj.t_s, traj.R_stator_from_rotor)
    gio.write_truth(tmp_path / "poses.csv", out.t_s, out.R_stator_from_rotor())
    res = cm.compare_files(tmp_path / "poses.csv", tmp_path / "truth.csv")
    assert len(res.truth) == len(traj) == 3451 and len(res.poses) == len(out.t_s) == 492
    assert res.compared.all() and res.exact_time.all()  # each cycle ends on a sensor frame
    # the reference: for each cycle the truth row of its time, error from quaternions
    k = np.searchsorted(traj.t_s, out.t_s - 1e-12)
    ang, _ = _ref_error(
        cv.quat_wxyz_from_matrix(out.R_stator_from_rotor()), cv.quat_wxyz_from_matrix(traj.R_stator_from_rotor[k])
    )
    assert np.allclose(res.column("err_total_deg"), ang, atol=1e-6)
    assert 0.0 < ang.max() < 0.2  # counts' quantisation, so3 integration


# --------------------------------------------------------------------------- bad input and the command


def test_bad_pose_files_are_refused_naming_file_row_and_column(tmp_path):
    gio.write_truth(tmp_path / "truth.csv", np.array([0.0, 1.0]), np.stack([np.eye(3)] * 2))
    cases = {
        "t_s,qw,qx,qy,qz\n0,1,0,0,\n": "row 2, column 'qz': empty while the other orientation columns are filled",
        "t_s,qw,qx,qy,qz\n0,1,0,0\n": "row 2: 4 fields, the header has 5",
        "t_s,qw,qx,qy,qz\nx,1,0,0,0\n": "row 2, column 't_s': not a number: 'x'",
        "t_s,qw,qx,qy,qz\n0,2,0,0,0\n": "row 2",
        "t_s,a,b\n0,1,2\n": "no complete set of orientation columns",
        "qw,qx,qy,qz\n1,0,0,0\n": "missing column 't_s'",
        "t_s,qw,qx,qy,qz,qw\n0,1,0,0,0,1\n": "column 'qw' appears twice",
        "# only a comment\n": "empty poses file",
    }
    for text, want in cases.items():
        p = tmp_path / "bad.csv"
        p.write_text(text)
        with pytest.raises(ConfigError) as exc:
            cm.compare_files(p, tmp_path / "truth.csv")
        assert str(p) in str(exc.value) and want in str(exc.value), (text, str(exc.value))
    # a truth needs a pose on every row and increasing times
    (tmp_path / "t_gap.csv").write_text("t_s,status,qw,qx,qy,qz\n0,ok,1,0,0,0\n1,lost,,,,\n")
    with pytest.raises(ConfigError, match="row 3: no orientation"):
        cm.compare_files(tmp_path / "truth.csv", tmp_path / "t_gap.csv")
    (tmp_path / "t_back.csv").write_text("t_s,qw,qx,qy,qz\n0,1,0,0,0\n1,1,0,0,0\n0.5,1,0,0,0\n")
    with pytest.raises(ConfigError, match="row 4: t_s = 0.5 after 1; a truth's times must increase"):
        cm.compare_files(tmp_path / "truth.csv", tmp_path / "t_back.csv")


def test_compare_command_writes_tables_csv_json_plots(tmp_path, capsys):
    t = np.arange(40) / 30.0
    R = cv.matrix_from_rotvec(np.outer(np.deg2rad(30.0) * t, [0.2, 1.0, 0.1]))
    gio.write_truth(tmp_path / "truth.csv", t, R)
    q = cv.quat_wxyz_from_matrix(cv.matrix_from_rotvec(np.tile([1e-4, 0, 0], (40, 1))) @ R)
    status = ["ok"] * 30 + ["ambiguous"] * 5 + ["lost"] * 5
    _write_poses(
        tmp_path / "poses.csv",
        t,
        [q[i] if i < 35 else None for i in range(40)],
        status,
        prot=[0.01] * 35 + [None] * 5,
        amb=[0] * 30 + [5] * 10,
    )
    args = [
        "compare",
        str(tmp_path / "poses.csv"),
        str(tmp_path / "truth.csv"),
        "--out",
        str(tmp_path / "e.csv"),
        "--json",
        str(tmp_path / "s.json"),
        "--plot",
        str(tmp_path / "plots"),
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "every pose's t_s is a truth time" in out and "wrong-ok" in out and "nan" not in out
    assert "ambiguous" in out and "lost" in out
    assert len(list(csv.DictReader((tmp_path / "e.csv").open()))) == 40
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["by_status"]["lost"]["rows"] == 5 and s["by_status"]["ok"]["wrong_ok"] == 0
    assert s["compared"] == 35 and s["poses_rows"] == 40 and s["truth_rows"] == 40
    for name in ("errors_over_time.png", "error_histogram.png"):
        assert (tmp_path / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # nothing is replaced without --force; with it, it is
    assert main(args) == 2
    assert "exists (use --force" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0
    capsys.readouterr()
    # a poses file whose times are all outside the truth compares nothing: exit 3
    _write_poses(tmp_path / "late.csv", t + 100.0, list(q), ["ok"] * 40)
    assert main(["compare", str(tmp_path / "late.csv"), str(tmp_path / "truth.csv")]) == 3
    assert "no pose of" in capsys.readouterr().err
    # bad input: one line, exit 2
    (tmp_path / "bad.csv").write_text("t_s,qw\n0,1\n")
    assert main(["compare", str(tmp_path / "bad.csv"), str(tmp_path / "truth.csv")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gridvision: error: ") and "no complete set of orientation columns" in err
