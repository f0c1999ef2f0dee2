"""The CLI's ``motor export / allocate / simulate``: the patent's spherical motor (:mod:`gridvision.motor`)."""

from __future__ import annotations

import math
import shlex
import sys
from pathlib import Path

from .common import EXIT_OK, EXIT_TOO_FEW_OK, finite_positive


def _floats(text: str, n: int, flag: str) -> list[float]:
    """``n`` comma-separated finite numbers, or a ValueError naming ``flag``."""
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise ValueError(f"{flag} {text!r}: expected {n} finite numbers separated by commas")
    return v


def _cmd_motor_export(args) -> int:
    import json

    from ..io import files as gio
    from ..motor.model import load_motor, motor_to_json_dict

    motor = load_motor(args.motor)
    out = gio.check_output_file(args.out, force=args.force)
    out.parent.mkdir(parents=True, exist_ok=True)
    gio.atomic_write_text(out, json.dumps(motor_to_json_dict(motor), indent=1) + "\n")
    print(f"wrote {out}: motor {motor.name!r}, {motor.n_stator} stator poles, {motor.n_rotor} rotor poles")
    return EXIT_OK


def _cmd_motor_allocate(args) -> int:
    import json

    from ..core import conventions as cv
    from ..core.config import check_quaternions
    from ..motor.model import allocate, load_motor

    q = _floats(args.orientation, 4, "--orientation")
    check_quaternions([q], lambda i: f"--orientation {args.orientation!r}")
    T = _floats(args.torque, 3, "--torque")
    motor = load_motor(args.motor)
    R = cv.matrix_from_quat_wxyz(q)
    a = allocate(motor, R, T, method=args.method, clamp=args.clamp)
    print(
        json.dumps(
            {
                "motor": motor.name,
                "method": a.method,
                "clamp": args.clamp,
                "orientation_wxyz": list(cv.quat_wxyz_from_matrix(R)),
                "requested_torque_Nm": list(a.requested_Nm),
                "currents_At": list(a.currents),
                "torque_Nm": list(a.torque_Nm),
                "energy_At2": a.energy,
                "torque_error_Nm": a.torque_error_Nm,
                "current_limit_At": motor.current_limit_At,
                "clamped": a.clamped,
                "ok": a.ok,
                "reason": a.reason,
                "frames": "torques on the rotor in the stator frame; currents in the order of motor export's "
                "stator_poles_stator_frame",
            },
            indent=1,
        )
    )
    if not a.ok:
        print(f"gridvision: no currents for this torque ({a.reason})", file=sys.stderr)
        return EXIT_TOO_FEW_OK
    return EXIT_OK


def _cmd_motor_simulate(args) -> int:
    import dataclasses

    import numpy as np

    from ..core.config import from_mapping, to_mapping
    from ..io import files as gio
    from ..motor import sim as ms
    from ..motor.model import load_motor, shaft_inclination_rad
    from ..rig.spec import load_rig, with_sensor_noise

    # everything that can be refused is refused before the run: nothing is replaced without --force
    gio.check_output_dir(args.out, force=args.force)
    motor = load_motor(args.motor)
    rig = load_rig(args.rig)
    if args.sensor_noise:
        rig = with_sensor_noise(rig)
    ref = ms.load_reference(args.trajectory)
    duration = ref.duration_s if args.duration_s is None else args.duration_s
    if not duration > 0:
        raise ValueError(f"--trajectory {args.trajectory}: no motion to follow (duration {duration:g} s)")
    feedbacks = {"both": ("truth", "encoder"), "all": ms.FEEDBACKS}.get(args.feedback, (args.feedback,))
    # the options go through the same range checks as a file's keys would
    cfg = ms.SimConfig(feedback=feedbacks[-1])
    cfg = from_mapping(
        ms.SimConfig,
        {
            **to_mapping(cfg),
            **{
                k: v
                for k, v in {
                    "control_rate_hz": args.control_rate_hz,
                    "natural_frequency_rad_s": args.natural_frequency_rad_s,
                    "window": args.window,
                    "frame_rate_hz": args.frame_rate_hz,
                    "latency_frames": args.latency_frames,
                    "prediction": args.prediction,
                    "allocation": args.allocation,
                    "encoder": args.encoder,
                }.items()
                if v is not None
            },
        },
        "command line",
        "motor simulate",
    )
    if "encoder" in feedbacks or "delayed" in feedbacks:
        w = ms.readout_window(rig, cfg.window)
        fps = ms.encoder_frame_rate_hz(rig, w)
        if cfg.frame_rate_hz > fps * (1 + 1e-9):
            raise ValueError(
                f"--frame-rate-hz {cfg.frame_rate_hz:g}: the readout of window {w} allows at most "
                f"{fps:.1f} Hz (gridvision.rig.readout)"
            )
    t = np.arange(0.0, duration + 1e-12, 1.0 / cfg.control_rate_hz)
    inc = np.rad2deg(shaft_inclination_rad(ms.reference_table(ref, t)[0]))
    if inc.max() > motor.cone_half_angle_deg + 1e-9:
        i = int(np.argmax(inc > motor.cone_half_angle_deg + 1e-9))
        raise ValueError(
            f"--trajectory {args.trajectory}: at t = {t[i]:.3f} s the shaft is {inc[i]:.1f} deg from +X, "
            f"outside the feasible cone of motor {motor.name!r} ({motor.cone_half_angle_deg:g} deg)"
        )
    plant = ms.RotorPlant.from_motor(motor)
    results = {}
    for fb in feedbacks:
        c = dataclasses.replace(cfg, feedback=fb)
        results[fb] = ms.simulate(
            plant,
            ms.motor_actuator(motor, c.allocation),
            ref,
            rig,
            c,
            duration_s=duration,
            progress=not args.no_progress,
        )
    command = " ".join(shlex.quote(a) for a in ["gridvision", *args.argv])
    with gio.staged_directory(args.out, force=args.force) as tmp:
        ms.write_outputs(
            results,
            tmp,
            extra={
                "command": command,
                "motor": motor.name,
                "rig": rig.name,
                "trajectory": args.trajectory,
                "config": to_mapping(cfg),
            },
        )
    for fb, r in results.items():
        s = r.summary()
        line = (
            f"{fb:8s} tracking error RMS {s['tracking_error_rms_deg']:.3g} deg, max "
            f"{s['tracking_error_max_deg']:.3g} deg; energy {s['energy_integral_A2_s']:.4g} A-turns^2 s, "
            f"peak current {s['current_peak_A']:.0f} A-turns, clamped {100 * s['clamped_fraction']:.1f} % of ticks"
        )
        if s["frames"] and r.live:
            lv = r.live
            line += (
                f"; {s['frame_counts']['ok']} of {s['frames']} frames ok at {r.frame_rate_hz:.0f} fps through the "
                f"live pipeline, latency p50 {lv['latency_p50_ms']:.2f} ms p99 {lv['latency_p99_ms']:.2f} ms, "
                f"{lv['dropped']} dropped by the queue, {lv['skipped']} skipped by the camera, "
                f"{lv['late_ticks']} control ticks late"
            )
        elif s["frames"]:
            line += (
                f"; {s['frame_counts']['ok']} of {s['frames']} frames ok at {r.frame_rate_hz:.0f} fps, latency "
                f"{1e3 * r.latency_s:.2f} ms"
            )
        print(line)
        if r.live and r.live["late_ticks"] > 0.01 * len(r.t_s):
            print(
                f"gridvision: warning: the loop did not keep real time on this machine: {r.live['late_ticks']} of "
                f"{len(r.t_s)} control ticks started more than a tick late (by up to {r.live['late_max_ms']:.1f} ms), "
                f"so the frames' latency and drops are this machine's load as much as the encoder's; lower "
                f"--frame-rate-hz or --control-rate-hz, or use --allocation ideal",
                file=sys.stderr,
            )
    print(
        f"wrote {Path(args.out)} (states, currents, frames CSV; summary.json; tracking_error.png, currents.png, "
        f"energy.png)"
    )
    enc = results.get("encoder")
    if enc is not None and not np.any(enc.frame_status == "ok"):
        print(f"gridvision: no encoder frame was ok; see {Path(args.out) / 'frames_encoder.csv'}", file=sys.stderr)
        return EXIT_TOO_FEW_OK
    return EXIT_OK


def register(sub) -> None:
    """Add this module's command(s) to the ``gridvision`` subparsers ``sub``."""
    mot = sub.add_parser(
        "motor", help="the patent's VR spherical motor: model export, current allocation, closed-loop simulation"
    )
    msub = mot.add_subparsers(dest="motor_command", required=True)
    _register_export(msub)
    _register_allocate(msub)
    _register_simulate(msub)


def _register_export(msub) -> None:
    """Add ``motor export`` and its options to the motor subparsers ``msub``."""
    me = msub.add_parser(
        "export",
        help="write the motor model as JSON (pole vectors, radius, permeance table "
        "phi / P / dP/dphi, U_max, inertia) for outside checking",
    )
    me.add_argument(
        "--motor",
        default="dodeca-cube",
        help="motor TOML file or preset (dodeca-cube, dodeca-octa); default dodeca-cube",
    )
    me.add_argument("--out", required=True, help="JSON file to write (an existing file only with --force)")
    me.add_argument("--force", action="store_true", help="replace an existing file")
    me.set_defaults(func=_cmd_motor_export)


def _register_allocate(msub) -> None:
    """Add ``motor allocate`` and its options to the motor subparsers ``msub``."""
    ma = msub.add_parser(
        "allocate",
        help="stator currents for a torque at an orientation, printed as JSON (exit 3 when the method finds none)",
    )
    ma.add_argument(
        "--motor",
        default="dodeca-cube",
        help="motor TOML file or preset (dodeca-cube, dodeca-octa); default dodeca-cube",
    )
    ma.add_argument(
        "--orientation",
        default="1,0,0,0",
        metavar="W,X,Y,Z",
        help="quaternion of R_stator_from_rotor, scalar first (default 1,0,0,0: the rest pose; "
        "--orientation=-0.5,... for a leading minus)",
    )
    ma.add_argument(
        "--torque",
        required=True,
        metavar="TX,TY,TZ",
        help="torque on the rotor, stator frame, N m (write --torque=-0.1,0,0 for a leading minus)",
    )
    ma.add_argument(
        "--method",
        choices=("patent", "reference"),
        default="patent",
        help="patent (default): FIG. 10 as re-derived (docs/motor.md); reference: SLSQP minimum energy",
    )
    ma.add_argument(
        "--clamp",
        choices=("clip", "scale"),
        default="clip",
        help="the U_max step: clip each current (FIG. 10 blocks 296-298, default) or scale all",
    )
    ma.set_defaults(func=_cmd_motor_allocate)


def _register_simulate(msub) -> None:
    """Add ``motor simulate`` and its options to the motor subparsers ``msub``."""
    ms_ = msub.add_parser(
        "simulate",
        help="closed loop: computed-torque control of the motor fed by the true state "
        "and/or the grid encoder (frames rendered and tracked in the loop)",
    )
    ms_.add_argument("--motor", default="dodeca-cube", help="motor TOML file or preset (default dodeca-cube)")
    ms_.add_argument("--rig", default="patent-dual", help="encoder rig TOML file or preset (default patent-dual)")
    ms_.add_argument(
        "--sensor-noise",
        action="store_true",
        help="add realistic sensor noise to the rig (2 DN read noise, 0.7 px defocus)",
    )
    ms_.add_argument(
        "--trajectory",
        default="table2-short",
        help="reference motion: table2-short (default; the paper's XYz group, 2.6 s), slew, spin-up, or "
        "anything gridvision render takes (built-in name, TOML, CSV) through a rotation spline",
    )
    ms_.add_argument(
        "--feedback",
        choices=("truth", "encoder", "delayed", "both", "all"),
        default="both",
        help="truth: the true state every tick; encoder: rendered frames tracked in the loop; delayed: "
        "the true pose with the encoder's timing; both (default): truth and encoder; all: the three",
    )
    ms_.add_argument(
        "--encoder",
        choices=("offline", "live"),
        default=None,
        help="offline (default): each frame rendered and tracked in step with simulated time, its pose "
        "delivered --latency-frames later; live: the loop in real time and the frames through the live "
        "pipeline (gridvision live's capture threads, queue and tracker), so the controller sees the "
        "latency and drops measured on this machine",
    )
    ms_.add_argument(
        "--duration-s", type=finite_positive, default=None, help="simulated time (s; default the whole motion)"
    )
    ms_.add_argument("--control-rate-hz", type=finite_positive, default=None, help="controller ticks (default 1000)")
    ms_.add_argument(
        "--natural-frequency-rad-s",
        type=finite_positive,
        default=None,
        help="wn of the tracking error dynamics (default 30; Kp = wn^2, Kd = 2 wn)",
    )
    ms_.add_argument(
        "--window", default=None, help="readout window of every sensor: quarter (default, centred), full or n-m:j-k"
    )
    ms_.add_argument(
        "--frame-rate-hz",
        type=finite_positive,
        default=None,
        help="encoder frame rate (default: the readout model's rate for the window, 482 fps quarter)",
    )
    ms_.add_argument(
        "--latency-frames",
        type=float,
        default=None,
        help="frame k's pose reaches the controller this many frame periods after its exposure "
        "(default 1: computed while frame k+1 integrates, patent FIG. 8)",
    )
    ms_.add_argument(
        "--prediction",
        choices=("model", "hold"),
        default=None,
        help="model (default): carry the last ok pose over the latency with the rotor model; hold: use it as it is",
    )
    ms_.add_argument(
        "--allocation",
        choices=("patent", "reference", "newton", "ideal"),
        default=None,
        help="current allocation: patent (default; FIG. 10, with a Newton fallback where it finds no "
        "currents), reference (scipy, slow), newton (least-energy conditions by Newton from the last "
        "currents: smooth currents), ideal (the torque asked for, exactly: no currents; for --encoder live)",
    )
    ms_.add_argument(
        "--out", required=True, help="folder for the results (an existing non-empty one only with --force)"
    )
    ms_.add_argument("--force", action="store_true", help="replace an existing folder when the run completes")
    ms_.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    ms_.set_defaults(func=_cmd_motor_simulate)
