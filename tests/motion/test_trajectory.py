"""Trajectories: Table 2 steps, constant rate, random cone, CSV in every convention."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.core import conventions as cv
from gridvision.core.config import ConfigError
from gridvision.motion import trajectory as T

from tolerances import CSV_ROUNDTRIP_RAD, ROUNDTRIP_RAD


def test_table2_dwells_at_specified_angles():
    tr = T.table2(frame_rate_hz=20.0, dwell_s=0.5, transition_s=0.5)
    rows = {(r["group"], r["step"]): r for r in T.table2_rows()}
    assert len(rows) == 32 and {g for g, _ in rows} == set(T.TABLE2_GROUPS)
    seen = set()
    for lab, R in zip(tr.label, tr.R_stator_from_rotor):
        if lab == "moving":
            continue
        g, s = lab.split(",")
        r = rows[(g, int(s))]
        want = np.deg2rad([r["spec_phi_x_deg"], r["spec_phi_y_deg"], r["spec_phi_z_deg"]])
        got = cv.paper_angles_from_matrix(R)[:3]
        assert np.allclose(got, want, atol=1e-9), lab
        seen.add(lab)
    assert len(seen) == 32


def test_table2_unknown_group():
    with pytest.raises(ValueError, match="unknown Table 2 group"):
        T.table2(("XZ",))


def test_constant_rate():
    tr = T.constant_rate((0, 0, 2.0), rate_deg_s=45.0, duration_s=2.0, frame_rate_hz=10)
    assert len(tr) == 21
    assert np.isclose(tr.max_rate_deg_s(), 45.0)
    assert np.allclose(tr.R_stator_from_rotor[-1], Rotation.from_euler("z", 90, degrees=True).as_matrix())


def test_random_cone_inside_cone_with_full_spin():
    tr = T.random_cone(3000, 30.0, seed=1)
    incl = np.rad2deg(np.arccos(tr.R_stator_from_rotor[:, 0, 0]))
    assert incl.max() <= 30.0 + 1e-9 and incl.max() > 29.0
    spin = np.rad2deg(cv.patent_angles_from_matrix(tr.R_stator_from_rotor)[:, 3])
    assert spin.min() < -170 and spin.max() > 170
    # uniform over the cap: half the area lies below the inclination with cos = (1 + cos30)/2
    half = np.rad2deg(np.arccos((1 + np.cos(np.deg2rad(30))) / 2))
    assert abs((incl < half).mean() - 0.5) < 0.03


def test_exposure_poses_span():
    tr = T.constant_rate((1, 0, 0), 100.0, 1.0, 10)
    P = tr.exposure_poses(5, exposure_s=0.02, n=5)
    ang = np.rad2deg(cv.angle_between_rotations(P[0], P[-1]))
    assert P.shape == (5, 3, 3) and np.isclose(ang, 2.0)
    assert tr.exposure_poses(5, 0.0, 5).shape == (1, 3, 3)


def _write_csv(path, header, rows):
    body = "\n".join(",".join(f"{v:.12f}" for v in r) for r in rows)
    path.write_text(",".join(header) + "\n" + body + "\n")


@pytest.mark.parametrize("conv", ["quaternion", "rotvec", "patent", "paper"])
def test_csv_every_convention_roundtrip(tmp_path, conv):
    tr = T.random_cone(20, 40.0, seed=3)
    R = tr.R_stator_from_rotor
    t = np.arange(20) * 0.1
    if conv == "quaternion":
        vals = cv.quat_wxyz_from_matrix(R)
    elif conv == "rotvec":
        vals = np.rad2deg(cv.rotvec_from_matrix(R))
    elif conv == "patent":
        vals = np.rad2deg(cv.patent_angles_from_matrix(R))
    else:
        vals = np.rad2deg(cv.paper_angles_from_matrix(R)[:, :3])
    p = tmp_path / "t.csv"
    _write_csv(p, ("t_s",) + T.CSV_CONVENTIONS[conv], np.column_stack([t, vals]))
    back = T.from_csv(p)
    assert np.max(cv.angle_between_rotations(back.R_stator_from_rotor, R)) < CSV_ROUNDTRIP_RAD


def test_csv_resampled_by_slerp(tmp_path):
    p = tmp_path / "t.csv"
    R1 = Rotation.from_euler("y", 40, degrees=True)
    q0, q1 = [1, 0, 0, 0], np.roll(R1.as_quat(), 1)
    _write_csv(p, ("t_s", "qw", "qx", "qy", "qz"), [[0.0, *q0], [1.0, *q1]])
    tr = T.from_csv(p, frame_rate_hz=4.0)
    assert len(tr) == 5
    mid = Rotation.from_euler("y", 20, degrees=True).as_matrix()
    assert cv.angle_between_rotations(tr.R_stator_from_rotor[2], mid) < ROUNDTRIP_RAD


@pytest.mark.parametrize(
    "text, msg",
    [
        ("qw,qx,qy,qz\n1,0,0,0\n", "missing column 't_s'"),
        ("t_s,qw,qx\n0,1,0\n", "exactly one set"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n0,x,0,0,0\n", "row 3, column 'qw'"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n0,1,0,0,0\n", "increase strictly"),
        ("t_s,A_deg,Phi_deg,Theta_deg,spin_deg\n0,10,10,10,0\n", "eq. 1"),
    ],
)
def test_csv_errors_name_file_and_place(tmp_path, text, msg):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        T.from_csv(p)
    assert "bad.csv" in str(exc.value) and msg in str(exc.value)


def test_trajectory_toml(tmp_path):
    (tmp_path / "m.csv").write_text("t_s,rx_deg,ry_deg,rz_deg\n0,0,0,0\n1,0,0,30\n")
    (tmp_path / "a.toml").write_text('[trajectory]\nkind = "csv"\npath = "m.csv"\nframe_rate_hz = 10.0\n')
    assert len(T.load_trajectory(tmp_path / "a.toml")) == 11
    (tmp_path / "b.toml").write_text('[trajectory]\nkind = "random_cone"\ncount = 7\n')
    assert len(T.load_trajectory(tmp_path / "b.toml")) == 7
    (tmp_path / "c.toml").write_text('[trajectory]\nkind = "spiral"\n')
    with pytest.raises(ConfigError, match=r"c.toml: trajectory.kind: 'spiral' is not one of"):
        T.load_trajectory(tmp_path / "c.toml")
    (tmp_path / "d.toml").write_text('[trajectory]\ncount = 0\nkind = "random_cone"\n')
    with pytest.raises(ConfigError, match=r"trajectory.count: 0 is out of range \[1, "):
        T.load_trajectory(tmp_path / "d.toml")
    with pytest.raises(ConfigError, match="built-in name"):
        T.load_trajectory(tmp_path / "x.yaml")


def test_constant_rate_ramp():
    tr = T.constant_rate((0, 0, 1.0), rate_deg_s=100.0, duration_s=1.0, frame_rate_hz=100, ramp_s=0.5)
    ang = np.rad2deg(cv.angle_between_rotations(tr.R_stator_from_rotor[:-1], tr.R_stator_from_rotor[1:])) * 100
    assert ang[0] < 1.0 and np.allclose(ang[60:], 100.0, rtol=1e-6)  # starts slow, then steady
    # the integral of the cosine ramp: 50 deg in the first 0.5 s, then 100 deg/s
    total = np.rad2deg(cv.angle_between_rotations(tr.R_stator_from_rotor[0], tr.R_stator_from_rotor[-1]))
    assert np.isclose(total, 25.0 + 50.0)


@pytest.mark.parametrize(
    "text, msg",
    [
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\nnan,1,0,0,0\n", "row 3, column 't_s': 'nan' is not a finite number"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\ninf,1,0,0,0\n", "row 3, column 't_s': 'inf' is not a finite number"),
        ("t_s,rx_deg,ry_deg,rz_deg\n0,0,0,0\n1,0,nan,0\n", "row 3, column 'ry_deg': 'nan' is not a finite"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n1,1,0,0,0,7\n", "row 3: 6 fields, the header has 5"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n1,1,0,0\n", "row 3: 4 fields, the header has 5"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n1,0,0,0,0\n", "row 3: quaternion (0, 0, 0, 0) is zero"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n1,0.5,0,0,0\n", "row 3: quaternion (0.5, 0, 0, 0) has norm 0.5"),
        ("t_s,qw,qx,qy,qz\n0,1,0,0,0\n2,1,0,0,0\n1,1,0,0,0\n", "row 4: t_s = 1 after 2"),
        ("# comment\n\nt_s,qw,qx,qy,qz\n0,1,0,0,0\n# another\n0,1,0,0,0\n", "row 6: t_s = 0 after 0"),
        ("t_s,qw,qx,qy,qz,qw\n0,1,0,0,0,1\n", "column 'qw' appears twice"),
        ("", "empty"),
        ("t_s,qw,qx,qy,qz\n", "no data rows"),
    ],
)
def test_csv_refuses_non_finite_odd_rows_and_bad_quaternions(tmp_path, text, msg):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        T.from_csv(p)
    assert str(exc.value).startswith(f"{p}: ") and msg in str(exc.value), str(exc.value)


def test_csv_quaternions_near_unit_are_normalised_and_files_are_named(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("t_s,qw,qx,qy,qz\n0,1.03,0,0,0\n1,0.7,0.7,0,0\n")
    tr = T.from_csv(p)
    assert np.allclose(tr.R_stator_from_rotor[0], np.eye(3))
    assert np.isclose(np.rad2deg(cv.angle_between_rotations(tr.R_stator_from_rotor[1], np.eye(3))), 90.0)
    (tmp_path / "bin.csv").write_bytes(b"\x89PNG\x00\xff")
    with pytest.raises(ConfigError, match="bin.csv: not a text trajectory CSV"):
        T.load_trajectory(tmp_path / "bin.csv")
    (tmp_path / "dir.csv").mkdir()
    with pytest.raises(ConfigError, match="dir.csv: is a folder"):
        T.load_trajectory(tmp_path / "dir.csv")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe")
    with pytest.raises(ConfigError, match="bin.toml: not a text TOML file"):
        T.load_trajectory(tmp_path / "bin.toml")


def test_trajectory_times_and_orientations_must_be_finite():
    R = np.repeat(np.eye(3)[None], 3, axis=0)
    with pytest.raises(ValueError, match="frame 1: time nan is not finite"):
        T.Trajectory(np.array([0.0, np.nan, 2.0]), R)
    with pytest.raises(ValueError, match=r"frame 2: time 1 s after 1 s; times must increase strictly"):
        T.Trajectory(np.array([0.0, 1.0, 1.0]), R)
    R[2, 0, 0] = np.nan
    with pytest.raises(ValueError, match="frame 2: orientation is not finite"):
        T.Trajectory(np.array([0.0, 1.0, 2.0]), R)


def test_trajectories_too_big_for_memory_are_refused_before_allocating(tmp_path, monkeypatch):
    import tracemalloc

    from gridvision.core import resources as _resources

    tracemalloc.start()
    try:
        with pytest.raises(_resources.ResourceError) as exc:
            T.constant_rate(duration_s=100000.0, frame_rate_hz=1e6)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20
    assert "100000 s at 1e+06 Hz (100000000001 frames) would need about 29.1 TiB of memory" in str(exc.value)
    monkeypatch.setattr(_resources, "available_memory_bytes", lambda: 1 << 20)  # a 1 MiB machine
    for make in (
        lambda: T.constant_rate(duration_s=100.0, frame_rate_hz=100.0),
        lambda: T.random_cone(10000),
        lambda: T.table2(("X",), frame_rate_hz=1000.0),
        lambda: T.wander(10.0, 1000.0),
    ):
        with pytest.raises(_resources.ResourceError, match="1.0 MiB is available"):
            make()
    (tmp_path / "long.toml").write_text('[trajectory]\nkind = "constant_rate"\nduration_s = 1000.0\n')
    with pytest.raises(ConfigError, match=r"long.toml: constant_rate trajectory: 1000 s at 30 Hz \(30001 frames\)"):
        T.load_trajectory(tmp_path / "long.toml")
    assert len(T.constant_rate(duration_s=1.0, frame_rate_hz=10.0)) == 11  # small ones still fit
