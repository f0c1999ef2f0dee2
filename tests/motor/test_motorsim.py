"""The motor's closed loop (gridvision.motor.sim): the rotor integrator against closed forms and
conservation laws, the computed-torque controller against the error dynamics it promises, the
encoder's delayed feedback, and the encoder in the loop against true-state feedback."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.motor import sim as ms

#: the compiled propagator and the numpy reference step do the same float64 arithmetic
#: (measured identical; a few ulps allowed for a different evaluation order)
KERNEL_VS_REFERENCE = 1e-13
#: torque-free axisymmetric rotor, 2 s at h = 1 ms, |w| ~ 4 rad/s: RK4's local error
#: ~ (h |w|)^5 / 120 ~ 1e-14 per step, 2000 steps (measured 2e-12 rad)
PRECESSION_RAD = 1e-9
#: energy and angular momentum over 5 s of an asymmetric tumbling rotor at h = 1 ms (RK4 is not
#: symplectic; its drift is O(h^4) per unit time, measured ~1e-11 relative)
CONSERVATION_REL = 1e-8
#: R^T R - I after 5,000 steps: rounding of products of exact rotations
ORTHONORMAL = 1e-12
#: the computed-torque loop from a 2 deg offset against the critically damped envelope
#: xi0 (1 + wn t) exp(-wn t): the zero-order hold at 1 kHz and the reference's own floor
#: (measured 2.6e-4 deg)
CONVERGENCE_DEG = 1e-3
#: the stated bound of encoder feedback against true-state feedback on a Table 2 motion (noisy
#: patent-dual rig, quarter window at 482 fps, one frame of latency): the encoder's ok frames
#: err by up to ~0.005 deg (issue 3's realistic noise), the loop at wn = 30 rad/s passes a part of
#: that noise; measured max 0.0022 deg and RMS 0.0004 deg above a truth floor of 3e-5 deg
ENCODER_VS_TRUTH_MAX_DEG = 0.01
ENCODER_VS_TRUTH_RMS_DEG = 0.002


def _plant():
    return ms.RotorPlant([4.1e-3, 5.1e-3, 5.1e-3], 1e-3)


def _hat(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _rot(rotvec):
    return Rotation.from_rotvec(rotvec).as_matrix()


# --------------------------------------------------------------------------- the integrator


def test_integrator_matches_the_closed_form_precession_of_a_symmetric_rotor():
    # J = diag(I1, I1, I3), no torque, no friction: the body velocity turns about e3 at
    # Omega = (I3 - I1) w3 / I1 and R(t) = exp(t |L| / I1 L_hat) R0 exp(-Omega t e3)
    # (Landau & Lifshitz, section 33), written here with scipy's rotations
    I1, I3 = 2e-3, 5e-3
    plant = ms.RotorPlant([I1, I1, I3], 0.0)
    R0 = _rot([0.3, -0.5, 0.2])
    w0 = np.array([1.5, -2.0, 3.0])
    L = R0 @ (np.diag([I1, I1, I3]) @ w0)
    Om = (I3 - I1) * w0[2] / I1
    R, w, t = R0, w0, 0.0
    for _ in range(4):
        R, w = ms.propagate(plant, R, w, np.zeros(3), 0.5, 1e-3)
        t += 0.5
        R_ref = _rot(t * L / I1) @ R0 @ _rot(-Om * t * np.array([0, 0, 1.0]))
        w_ref = _rot(Om * t * np.array([0, 0, 1.0])) @ w0
        assert np.max(np.abs(R - R_ref)) < PRECESSION_RAD
        assert np.max(np.abs(w - w_ref)) < PRECESSION_RAD * np.linalg.norm(w0)


def test_integrator_conserves_energy_and_momentum_and_stays_on_SO3():
    J = np.diag([2e-3, 3.5e-3, 5e-3])
    plant = ms.RotorPlant(np.diag(J), 0.0)
    R = _rot([0.1, 0.2, 0.3])
    w = np.array([0.2, 4.0, 0.3])  # near the unstable intermediate axis: it tumbles
    E0 = 0.5 * w @ J @ w  # recomputed here, not by the plant's methods
    L0 = R @ J @ w
    flips = 0
    for _ in range(50):
        w_prev = w
        R, w = ms.propagate(plant, R, w, np.zeros(3), 0.1, 1e-3)
        flips += int(np.sign(w[1]) != np.sign(w_prev[1]))
        assert abs(0.5 * w @ J @ w - E0) < CONSERVATION_REL * E0
        assert np.linalg.norm(R @ J @ w - L0) < CONSERVATION_REL * np.linalg.norm(L0)
        assert np.max(np.abs(R.T @ R - np.eye(3))) < ORTHONORMAL
        assert abs(np.linalg.det(R) - 1) < ORTHONORMAL
    assert flips >= 1  # it tumbled (w_v reversed): a hard case, not a steady spin


def test_integrator_is_fourth_order_with_torque_and_friction():
    plant = ms.RotorPlant([[3e-3, 2e-4, 0], [2e-4, 4e-3, 1e-4], [0, 1e-4, 5e-3]], 2e-3)
    R0, w0, tau = _rot([0.4, 0.1, -0.3]), np.array([2.0, -1.0, 3.0]), np.array([0.01, -0.02, 0.015])
    R_ref, w_ref = ms.propagate(plant, R0, w0, tau, 1.0, 1e-4)
    errs = []
    for h in (0.04, 0.02, 0.01):
        R, w = ms.propagate(plant, R0, w0, tau, 1.0, h)
        errs.append(np.linalg.norm(Rotation.from_matrix(R @ R_ref.T).as_rotvec()) + np.linalg.norm(w - w_ref))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 12) & (ratios < 20)), ratios  # 2^4 = 16


def test_compiled_propagator_is_the_reference_step():
    plant = ms.RotorPlant([[3e-3, 2e-4, 0], [2e-4, 4e-3, 1e-4], [0, 1e-4, 5e-3]], [1e-3, 2e-3, 3e-3])
    R, w, tau = _rot([0.4, 0.1, -0.3]), np.array([2.0, -1.0, 3.0]), np.array([0.01, -0.02, 0.015])
    Rk, wk = ms.propagate(plant, R, w, tau, 0.05, 1e-3)
    for _ in range(50):
        R, w = ms.rkmk4_step(plant, R, w, tau, 1e-3)
    assert np.max(np.abs(Rk - R)) < KERNEL_VS_REFERENCE and np.max(np.abs(wk - w)) < KERNEL_VS_REFERENCE * 10


def test_dexpinv_inverts_the_differential_of_exp():
    # R(t) = exp(Omega0 + t v): its body velocity w = (R^T R')^v by central differences; then
    # dexpinv(Omega0, w) must give back v
    rng = np.random.default_rng(3)
    for _ in range(20):
        om, v = rng.normal(size=3) * rng.uniform(0.01, 2.5), rng.normal(size=3)
        h = 1e-6
        dR = (_rot(om + h * v) - _rot(om - h * v)) / (2 * h)
        W = _rot(om).T @ dR
        w = np.array([W[2, 1], W[0, 2], W[1, 0]])
        assert np.allclose(ms.dexpinv_so3(om, w), v, atol=1e-7)


def test_plant_inverse_dynamics_round_trip():
    plant = _plant()
    rng = np.random.default_rng(1)
    for _ in range(10):
        R, w, a = _rot(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3)
        tau = plant.feedback_torque(R, w, a)
        assert np.allclose(plant.accel_body(R, w, tau), a, atol=1e-12)


def test_plant_refuses_a_bad_inertia():
    with pytest.raises(ValueError, match="inertia"):
        ms.RotorPlant([1e-3, -1e-3, 1e-3])
    with pytest.raises(ValueError, match="inertia"):
        ms.RotorPlant([[1e-3, 1e-4, 0], [0, 1e-3, 0], [0, 0, 1e-3]])
    with pytest.raises(ValueError, match="friction"):
        ms.RotorPlant([1e-3] * 3, -1.0)


# --------------------------------------------------------------------------- references


def test_spline_reference_rates_are_body_frame_derivatives():
    from gridvision.motion.trajectory import table2

    ref = ms.SplineReference(table2(("XY",), frame_rate_hz=100.0, dwell_s=0.1, transition_s=0.5))
    h = 1e-5
    for t in (0.23, 0.41, 0.77, 1.3):
        R0, w, a = ref.at(t)
        Rp, wp, _ = ref.at(t + h)
        Rm, wm, _ = ref.at(t - h)
        w_fd = Rotation.from_matrix(Rm.T @ Rp).as_rotvec() / (2 * h)  # body frame: R(t+h) = R(t) exp(w h)
        assert np.allclose(w, w_fd, atol=1e-5 * max(1, np.linalg.norm(w)))
        assert np.allclose(a, (wp - wm) / (2 * h), atol=1e-3 * max(1, np.linalg.norm(a)))
    Rs, ws, As = ref.at_many(np.array([0.23, 99.0]))
    assert np.allclose(Rs[0], ref.at(0.23)[0]) and np.allclose(ws[1], 0) and np.allclose(As[1], 0)


def test_slew_is_rest_to_rest_along_the_geodesic():
    Ra, Rb = _rot([0.1, 0.3, 0.0]), _rot([-0.2, 0.1, 0.4])
    s = ms.slew(Ra, Rb, move_s=0.8, hold_s=0.2)
    R0, w0, a0 = s.at(0.0)
    R1, w1, a1 = s.at(0.8)
    assert np.allclose(R0, Ra) and np.allclose(R1, Rb, atol=1e-12)
    assert np.allclose(w0, 0) and np.allclose(w1, 0) and np.allclose(a0, 0) and np.allclose(a1, 0, atol=1e-12)
    # mid-way: half the angle about the fixed axis, at the quintic's peak rate 15/8 angle / T
    ang = np.linalg.norm(Rotation.from_matrix(Rb @ Ra.T).as_rotvec())
    Rm, wm, _ = s.at(0.4)
    assert np.isclose(np.linalg.norm(Rotation.from_matrix(Rm @ Ra.T).as_rotvec()), ang / 2)
    assert np.isclose(np.linalg.norm(wm), 15 / 8 * ang / 0.8)


def test_builtin_motions_stay_inside_the_motor_cone():
    from gridvision.motor.model import in_cone, load_motor

    m = load_motor("dodeca-cube")
    for name in ms.MOTOR_TRAJECTORIES:
        ref = ms.load_reference(name)
        R, _, _ = ms.reference_table(ref, np.linspace(0, ref.duration_s, 300))
        assert np.all(in_cone(m, R)), name


# --------------------------------------------------------------------------- controller


def test_computed_torque_converges_on_a_slew_as_the_critically_damped_envelope():
    # from a 2 deg offset with the reference's velocity, e_w' = -Kd e_w - Kp xi keeps xi on one
    # axis: |xi(t)| = xi0 (1 + wn t) exp(-wn t) exactly (zeta = 1), an independent closed form
    ref = ms.load_reference("slew")
    off = np.deg2rad(2.0) * np.array([1.0, -2.0, 2.0]) / 3.0
    r = ms.simulate(_plant(), ms.ideal_actuator, ref, None, ms.SimConfig(feedback="truth"), initial_offset_rad=off)
    wn = r.config.natural_frequency_rad_s
    env = 2.0 * (1 + wn * r.t_s) * np.exp(-wn * r.t_s)
    assert np.max(np.abs(r.error_deg[:, 0] - env)) < CONVERGENCE_DEG
    assert r.error_deg[-1, 0] < 1e-4


def test_truth_feedback_follows_the_table2_motion_closely():
    r = ms.simulate(_plant(), ms.ideal_actuator, _table2_short(), None, ms.SimConfig(feedback="truth"))
    # only the zero-order hold of the torque separates the rotor from the reference
    assert r.summary()["tracking_error_max_deg"] < 1e-3


# --------------------------------------------------------------------------- feedback


def test_estimator_with_exact_poses_reproduces_the_motion_between_and_after_frames():
    # a torque-driven rotor; exact poses every 2 ms arrive 2 ms late: the model prediction
    # (exact model) must give the true state at every instant, also across a gap of frames
    plant = _plant()
    tau = np.array([0.003, -0.002, 0.001])
    R, w = _rot([0.2, 0.1, 0.0]), np.array([0.5, 0.2, -0.3])
    est = ms.FrameEstimator(plant, R, w, 0.0)
    dt = 5e-4
    poses = {}
    for i in range(400):
        t = i * dt
        if i % 4 == 0 and not (100 <= i < 200):
            poses[t] = R
        for tk in [tk for tk in poses if tk + 2e-3 <= t + 1e-12]:
            est.measure(tk, poses.pop(tk))
        Re, we, age = est.state(t)
        assert np.max(np.abs(Re - R)) < 1e-10 and np.max(np.abs(we - w)) < 1e-8
        est.applied(t, tau)
        R, w = ms.propagate(plant, R, w, tau, dt, dt)
    assert age < 4.5e-3


def test_estimator_refuses_unstable_gains():
    with pytest.raises(ValueError, match="alpha"):
        ms.FrameEstimator(_plant(), np.eye(3), np.zeros(3), pose_gain=0.5, velocity_gain=3.5)


def test_latency_costs_little_with_the_model_prediction_and_much_without():
    ref = _table2_short()
    rig = _rig()
    base = ms.simulate(_plant(), ms.ideal_actuator, ref, None, ms.SimConfig(feedback="truth"), duration_s=1.0)
    pred = ms.simulate(_plant(), ms.ideal_actuator, ref, rig, ms.SimConfig(feedback="delayed"), duration_s=1.0)
    hold = ms.simulate(
        _plant(), ms.ideal_actuator, ref, rig, ms.SimConfig(feedback="delayed", prediction="hold"), duration_s=1.0
    )
    assert abs(pred.latency_s - 1 / pred.frame_rate_hz) < 1e-12 and 470 < pred.frame_rate_hz < 490
    # a held pose is (latency + up to a tick) old: the rotor trails the reference by about its
    # speed times that age; the prediction carries the pose over the latency
    e_b, e_p, e_h = (r.summary()["tracking_error_max_deg"] for r in (base, pred, hold))
    speed = np.rad2deg(np.linalg.norm(base.w_true, axis=1)).max()
    assert e_p < 2 * e_b + 1e-4
    assert 0.3 * speed * pred.latency_s < e_h < 3 * speed * (pred.latency_s + 1e-3)


def test_encoder_feedback_is_within_the_stated_bound_of_truth_on_a_table2_motion():
    ref, rig = _table2_short(), _rig()
    truth = ms.simulate(_plant(), ms.ideal_actuator, ref, None, ms.SimConfig(feedback="truth"), duration_s=1.0)
    enc = ms.simulate(_plant(), ms.ideal_actuator, ref, rig, ms.SimConfig(feedback="encoder"), duration_s=1.0)
    s_t, s_e = truth.summary(), enc.summary()
    assert s_e["frame_counts"]["ok"] == s_e["frames"] > 400
    assert s_e["tracking_error_max_deg"] < s_t["tracking_error_max_deg"] + ENCODER_VS_TRUTH_MAX_DEG
    assert s_e["tracking_error_rms_deg"] < s_t["tracking_error_rms_deg"] + ENCODER_VS_TRUTH_RMS_DEG
    # the encoder was really in the loop: its noise shows in the controller's state
    assert 1e-5 < s_e["feedback_error_rms_deg"] < 0.01
    assert np.all(enc.frame_avail_s - enc.frame_t_s == pytest.approx(enc.latency_s))


def test_frames_that_are_not_ok_are_predicted_over_then_coasted():
    # a 42 x 48 window at 1000 fps sees too few line points on some frames: the controller
    # predicts over the missing ones and, beyond max_missed_frames, commands zero torque
    ref, rig = _table2_short(), _rig()
    cfg = ms.SimConfig(feedback="encoder", window="61-102:72-119", max_missed_frames=3)
    r = ms.simulate(_plant(), ms.ideal_actuator, ref, rig, cfg, duration_s=0.6)
    assert r.frame_rate_hz == pytest.approx(1000.0, rel=1e-6)
    assert np.any(r.frame_status != "ok")
    coast = r.feedback == "coast"
    assert coast.any() and np.all(r.tau_cmd[coast] == 0)
    assert np.all(r.age_s[coast] > r.latency_s + 3 / r.frame_rate_hz)
    assert np.all(r.age_s[r.feedback == "predict"] <= r.latency_s + 3 / r.frame_rate_hz + 1e-12)


def test_a_frame_rate_above_the_readout_is_refused():
    with pytest.raises(ValueError, match="allows at most"):
        ms.simulate(
            _plant(), ms.ideal_actuator, _table2_short(), _rig(), ms.SimConfig(frame_rate_hz=600.0), duration_s=0.05
        )


# --------------------------------------------------------------------------- with the motor


def test_kkt_newton_finds_the_reference_solution():
    from gridvision.motor import model as mo

    m = mo.load_motor("dodeca-cube")
    rng = np.random.default_rng(7)
    solved = 0
    while solved < 4:
        R = _rot(rng.normal(size=3) * 0.3)
        tau = rng.normal(size=3) * 0.01
        ref = mo.allocate(m, R, tau, method="reference")
        if not ref.ok or np.max(np.abs(ref.currents)) >= 0.99 * m.current_limit_At:
            continue  # no solution, or one on the U_max box: not this problem
        solved += 1
        A = mo.torque_matrices(m, R)
        U, lam, conv = ms.kkt_newton(A, tau, ref.currents * (1 + 0.05 * rng.normal(size=m.n_stator)))
        assert conv
        assert np.allclose(mo.torque_Nm(m, R, U), tau, rtol=1e-7, atol=1e-12)
        assert 0.5 * U @ U == pytest.approx(ref.energy, rel=1e-5)


def test_the_motor_actuator_drives_the_loop_with_the_torque_its_currents_make():
    from gridvision.motor import model as mo

    m = mo.load_motor("dodeca-cube")
    r = ms.simulate(
        ms.RotorPlant.from_motor(m),
        ms.motor_actuator(m),
        ms.load_reference("slew"),
        None,
        ms.SimConfig(feedback="truth"),
        duration_s=0.3,
    )
    s = r.summary()
    assert s["allocation_failures"] == 0 and s["tracking_error_max_deg"] < 1e-3
    for i in (0, 100, 299):
        # recomputed from the currents by the patent's direct sum
        assert np.allclose(mo.torque_Nm(m, r.R_true[i], r.currents[i]), r.tau[i], atol=1e-12)
        assert r.energy[i] == pytest.approx(0.5 * r.currents[i] @ r.currents[i])
        assert np.max(np.abs(r.currents[i])) <= m.current_limit_At
    assert np.allclose(r.tau[~r.clamped], r.tau_cmd[~r.clamped], atol=1e-9)
    # the newton allocation follows one local solution: the same torque, currents that do not jump
    n = ms.simulate(
        ms.RotorPlant.from_motor(m),
        ms.motor_actuator(m, "newton"),
        ms.load_reference("slew"),
        None,
        ms.SimConfig(feedback="truth"),
        duration_s=0.3,
    )
    assert n.summary()["tracking_error_max_deg"] < 1e-3 and n.summary()["allocation_failures"] == 0
    assert np.allclose(n.tau, n.tau_cmd, atol=1e-9)
    assert n.summary()["current_step_rms_A"] < s["current_step_rms_A"]


def _table2_short():
    return ms.load_reference("table2-short")


def _rig():
    from gridvision.rig.spec import preset, with_sensor_noise

    return with_sensor_noise(preset("patent-dual"))


# --------------------------------------------------------------------------- CLI and bench


@pytest.mark.slow
def test_cli_motor_simulate_writes_states_currents_frames_and_plots(tmp_path, capsys):
    import csv
    import json

    from gridvision.cli import main

    out = tmp_path / "sim"
    args = [
        "motor",
        "simulate",
        "--trajectory",
        "slew",
        "--duration-s",
        "0.15",
        "--sensor-noise",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert main(args) == 0
    names = {p.name for p in out.iterdir()}
    assert {
        "states_truth.csv",
        "states_encoder.csv",
        "currents_truth.csv",
        "currents_encoder.csv",
        "frames_encoder.csv",
        "summary.json",
        "tracking_error.png",
        "currents.png",
        "energy.png",
    } <= names
    rows = list(csv.DictReader((out / "states_encoder.csv").open()))
    assert len(rows) == 151 and float(rows[-1]["t_s"]) == pytest.approx(0.15)
    assert {"err_deg", "tau_x_Nm", "tau_cmd_x_Nm", "energy_A2", "feedback", "age_s"} <= set(rows[0])
    frames = list(csv.DictReader((out / "frames_encoder.csv").open()))
    assert frames and all(f["status"] == "ok" for f in frames)
    cur = list(csv.DictReader((out / "currents_encoder.csv").open()))
    assert len(cur[0]) == 1 + 15  # t_s and the dodeca-cube's 15 stator coils
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["runs"]) == {"truth", "encoder"} and summary["motor"] == "dodeca-cube"
    assert summary["runs"]["encoder"]["latency_s"] == pytest.approx(1 / summary["runs"]["encoder"]["frame_rate_hz"])
    # nothing is replaced without --force
    before = (out / "summary.json").read_text()
    assert main(args) == 2
    assert "exists" in capsys.readouterr().err and (out / "summary.json").read_text() == before
    assert main(args + ["--force", "--feedback", "truth"]) == 0
    assert not (out / "states_encoder.csv").exists()


def test_cli_motor_simulate_refuses_bad_requests_before_any_work(tmp_path, capsys):
    from gridvision.cli import main

    traj = tmp_path / "tilt.toml"
    traj.write_text(
        '[trajectory]\nkind = "constant_rate"\naxis = [0.0, 0.0, 1.0]\nrate_deg_s = 60.0\n'
        "duration_s = 1.0\nframe_rate_hz = 100.0\n"
    )
    cases = [
        (["--trajectory", str(traj)], "outside the feasible cone of motor 'dodeca-cube' (30 deg)"),
        (["--frame-rate-hz", "600"], "allows at most"),
        (["--window", "0-300:0-10"], "exceeds"),
        (["--motor", str(tmp_path / "none.toml")], "none.toml"),
    ]
    for extra, msg in cases:
        out = tmp_path / "x"
        assert main(["motor", "simulate", *extra, "--out", str(out), "--no-progress"]) == 2
        assert msg in capsys.readouterr().err
        assert not out.exists()


@pytest.mark.slow
def test_bench_motor_suite_reports_tracking_against_frame_rate_and_window(tmp_path):
    from gridvision.rig.spec import preset
    from gridvision.tools.bench import motor_cases
    from gridvision.tools.report import motor_table, write_report

    rig = preset("patent-dual")
    cases = motor_cases(rig, quick=True, duration_s=0.05)
    fb = {c.case: c.extra["feedback"] for c in cases}
    assert {"truth", "delayed", "encoder"} <= set(fb.values())
    rates = sorted({c.extra["frame_rate_hz"] for c in cases if c.extra["window_label"] == "quarter"})
    assert len(rates) == 2 and rates[1] == pytest.approx(482.1, abs=0.1)
    for c in cases:
        assert c.suite == "motor" and np.isfinite(c.extra["tracking_rms_deg"])
        if c.extra["feedback"] == "encoder":
            assert c.frames > 0 and c.counts["ok"] == c.frames and c.wrong_ok == 0
    assert len(motor_table(cases)) == 2 + len(cases)
    data = write_report({"cases": cases}, rig, tmp_path, "test", 1.0)
    assert "plots/motor_tracking.png" in data["plots"]
    assert "## The motor's closed loop" in (tmp_path / "report.md").read_text()


# --------------------------------------------------------------------------- issue 21: each term on its own


def test_computed_torque_gives_the_promised_error_dynamics_at_any_state():
    """At a random state and reference, the commanded torque makes ``e_w' = -Kd e_w - Kp xi``
    exactly (every term of the law counts, the ``-e_w x (E^T w_des)`` one included).  Reference:
    e_w' from the plant's acceleration and a central difference of ``E^T w_des`` along the exact
    curves ``R exp(t w)``, ``R_des exp(t w_des)`` (the derivative needs first derivatives only)."""
    plant = _plant()
    ctrl = ms.ComputedTorque(plant, 30.0, 0.8)
    kp, kd = ctrl.gains
    rng = np.random.default_rng(21)
    h = 1e-5
    for _ in range(10):
        R_des = _rot(rng.normal(0, 1, 3))
        R = R_des @ _rot(rng.normal(0, 0.3, 3))
        w, w_des, a_des = rng.normal(0, 3, 3), rng.normal(0, 3, 3), rng.normal(0, 20, 3)
        tau = ctrl.torque_stator(R, w, R_des, w_des, a_des)
        w_dot = plant.accel_body(R, w, tau)

        def EtWd(t, R=R, w=w, R_des=R_des, w_des=w_des):
            E = (R_des @ _rot(t * w_des)).T @ (R @ _rot(t * w))
            return E.T @ w_des

        E = R_des.T @ R
        d_EtWd = (EtWd(h) - EtWd(-h)) / (2 * h) + E.T @ a_des
        ew = w - E.T @ w_des
        xi = Rotation.from_matrix(E).as_rotvec()
        np.testing.assert_allclose(w_dot - d_EtWd, -kd * ew - kp * xi, atol=1e-5 * (1 + np.abs(kp * xi).max()))


@pytest.mark.parametrize("feedback", ["delayed", "encoder"])
def test_the_frame_pose_reaches_the_controller_only_after_the_latency(feedback):
    """No pose is younger than the latency once the first one could have arrived (before that
    the start state, of age t, is used); with two frames of latency the ages sit in
    [latency, latency + one frame + one tick]."""
    cfg = ms.SimConfig(feedback=feedback, latency_frames=2.0)
    r = ms.simulate(_plant(), ms.ideal_actuator, _table2_short(), _rig(), cfg, duration_s=0.06)
    L, frame = r.latency_s, 1 / r.frame_rate_hz
    assert L == pytest.approx(2 * frame)
    tick = 1 / cfg.control_rate_hz
    assert np.all(r.age_s >= np.minimum(r.t_s, L) - 1e-12)
    late = r.t_s >= L + frame
    assert late.sum() > 10
    assert np.all(r.age_s[late] <= L + frame + tick + 1e-12)
    assert r.summary()["frames"] > 10
