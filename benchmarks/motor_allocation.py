"""Inverse torque of the VR spherical motor: the patent's FIG. 10 allocation against a reference.

    python benchmarks/motor_allocation.py [--motor NAME_OR_TOML ...] [--requests 300]
        [--speed-requests 20000] [--torque-max-Nm 3.0] [--seed 0] [--json OUT.json] [--no-progress]

Per motor (default: every preset): ``--requests`` random requests, each an orientation in the
feasible cone (shaft uniform on the cone's cap, spin uniform) and a torque of uniform direction
and magnitude uniform in [0.05, 1] x ``--torque-max-Nm``.  Each request goes to

* ``patent``: :func:`gridvision.motor.allocate` with ``method="patent"`` (FIG. 10, clamp "clip"
  as printed; the "scale" clamp is reported beside it);
* ``reference``: ``method="reference"`` (SLSQP under the constraints and the box, from the dual's
  candidate and up to 7 more starts);
* the dual lower bound :func:`gridvision.motor.energy_lower_bound`, which certifies the reference
  where it is reached.

Speed: ``--speed-requests`` requests through ``allocate_many(method="patent")`` (everything a
control cycle needs: pole-pair geometry, A_I, the FIG. 10 steps, the clamp, the torque the
currents make) in one batch, CPU time of this process pinned to one core (``time.process_time``,
so that other processes on the machine do not count), best of 3; and single requests through
``allocate`` one call at a time.  Quoted as solves per second and as a multiple of the sensor's
frame rate (482 fps, the patent's quarter window at the default readout).
"""

import argparse
import json
import math
import sys
import time

import _onecore  # noqa: F401  (one thread, before numpy loads)
import numpy as np

SENSOR_FPS = 482.0


def requests(motor, n, t_max, rng):
    """``n`` orientations in the cone (uniform shaft on the cap, uniform spin) and torques."""
    from gridvision.core import conventions as cv

    c = math.cos(motor.cone_half_angle_rad)
    z = rng.uniform(c, 1.0, n)  # cos(inclination): uniform area
    az = rng.uniform(-math.pi, math.pi, n)
    s = np.sqrt(1 - z**2)
    shaft = np.stack([z, s * np.cos(az), s * np.sin(az)], axis=1)
    R = []
    for d, spin in zip(shaft, rng.uniform(-math.pi, math.pi, n)):
        k = np.cross([1.0, 0.0, 0.0], d)
        nk = np.linalg.norm(k)
        tilt = cv.matrix_from_rotvec(k / nk * math.atan2(nk, d[0])) if nk > 1e-12 else np.eye(3)
        R.append(tilt @ cv.matrix_from_rotvec(np.array([spin, 0.0, 0.0])))
    T = rng.normal(size=(n, 3))
    T *= rng.uniform(0.05, 1.0, (n, 1)) * t_max / np.linalg.norm(T, axis=1, keepdims=True)
    return np.array(R), T


def quality(motor, R, T, progress=True):
    from gridvision.motor import model as gm

    pat = gm.allocate_many(motor, R, T, method="patent", clamp="clip")
    pat_scale = gm.allocate_many(motor, R, T, method="patent", clamp="scale")
    A = gm.torque_matrices(motor, R)
    ref_rows, bound = [], np.zeros(len(R))
    it = range(len(R))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"reference {motor.name}", file=sys.stderr)
    rng = np.random.default_rng(1)
    t0 = time.process_time()
    for k in it:
        ref_rows.append(gm.allocate(motor, R[k], T[k], method="reference", rng=rng))
        bound[k] = gm.energy_lower_bound(A[k], T[k])
    ref_s = (time.process_time() - t0) / len(R)
    nT = np.linalg.norm(T, axis=1)
    ref_ok = np.array([a.ok for a in ref_rows])
    ref_T = np.array([a.torque_Nm for a in ref_rows])
    ref_E = np.array([a.energy for a in ref_rows])
    p_ok, p_cl = pat.ok, pat.clamped
    p_err = np.linalg.norm(pat.torque_Nm - T, axis=1) / nT
    r_err = np.linalg.norm(ref_T - T, axis=1) / nT
    s_err = np.linalg.norm(pat_scale.torque_Nm - T, axis=1) / nT
    both = p_ok & ~p_cl & ref_ok
    ratio = pat.energy[both] / ref_E[both]
    feasible = np.isfinite(bound)
    certified = ref_ok & (ref_E <= bound * (1 + 1e-6))
    codes = {gm.PATENT_REASONS[c][:60] or "ok": int((pat.code == c).sum()) for c in range(len(gm.PATENT_REASONS))}
    cl_dir = np.array(
        [
            math.degrees(math.acos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-300), -1, 1)))
            for a, b in zip(pat.torque_Nm[p_cl], T[p_cl])
        ]
    )

    def q(x, p):
        return float(np.percentile(x, p)) if len(x) else float("nan")

    return {
        "requests": len(R),
        "feasible_dual": float(feasible.mean()),
        "patent_ok": float(p_ok.mean()),
        "patent_codes": codes,
        "patent_ok_among_feasible": float(p_ok[feasible].mean()) if feasible.any() else float("nan"),
        "patent_clamped": float(p_cl.mean()),
        "patent_torque_err_rel_unclamped_median": q(p_err[p_ok & ~p_cl], 50),
        "patent_torque_err_rel_unclamped_max": q(p_err[p_ok & ~p_cl], 100),
        "patent_torque_err_rel_all_median": q(p_err, 50),
        "patent_torque_err_rel_clamped_median": q(p_err[p_cl], 50),
        "patent_torque_err_rel_clamped_max": q(p_err[p_cl], 100),
        "patent_clamped_direction_err_deg_median": q(cl_dir, 50),
        "patent_scale_torque_err_rel_clamped_median": q(s_err[p_cl], 50),
        "reference_ok": float(ref_ok.mean()),
        "reference_ok_among_feasible": float(ref_ok[feasible].mean()),
        "reference_torque_err_rel_max": q(r_err[ref_ok], 100),
        "reference_torque_err_rel_median": q(r_err[ref_ok], 50),
        "reference_certified_share": float(certified[ref_ok].mean()) if ref_ok.any() else float("nan"),
        "reference_peak_current_over_limit_max": q(
            np.abs([a.currents for a in ref_rows]).max(axis=1) / motor.current_limit_At, 100
        ),
        "energy_ratio_patent_over_reference_median": q(ratio, 50),
        "energy_ratio_patent_over_reference_p90": q(ratio, 90),
        "energy_ratio_patent_over_reference_max": q(ratio, 100),
        "energy_ratio_patent_over_reference_min": q(ratio, 0),
        "energy_pairs": int(both.sum()),
        "reference_cpu_s_per_request": ref_s,
    }


def speed(motor, n, rng):
    from gridvision.motor import kernels as mk
    from gridvision.motor import model as gm

    R, T = requests(motor, n, 1.0, rng)
    gm.allocate_many(motor, R[:4], T[:4])  # compile / load the numba cache
    batch = math.inf
    for _ in range(3):
        t0 = time.process_time()
        gm.allocate_many(motor, R, T)
        batch = min(batch, time.process_time() - t0)
    S, Rp, model, prm, tx, ty, tm, cc, Pf = motor._kernel_args
    U = np.zeros((n, motor.n_stator))
    code = np.zeros(n, np.int64)
    Rc, Tc = np.ascontiguousarray(R), np.ascontiguousarray(T)
    kern = math.inf
    for _ in range(3):
        t0 = time.process_time()
        mk.patent_batch(S, Rp, Rc, Tc, model, prm, tx, ty, tm, cc, Pf, U, code)
        kern = min(kern, time.process_time() - t0)
    m = min(n, 2000)
    t0 = time.process_time()
    for k in range(m):
        gm.allocate(motor, R[k], T[k])
    single = (time.process_time() - t0) / m
    return {
        "batch_requests": n,
        "batch_solves_per_s": n / batch,
        "kernel_solves_per_s": n / kern,
        "single_call_solves_per_s": 1.0 / single,
        "batch_x_frame_rate": n / batch / SENSOR_FPS,
        "single_x_frame_rate": 1.0 / single / SENSOR_FPS,
    }


def table(results) -> list[str]:
    names = list(results)
    rows = [
        ("stator / rotor poles", lambda r: f"{r['n_stator']} / {r['n_rotor']}"),
        ("requests (torque up to, N m)", lambda r: f"{r['quality']['requests']} ({r['torque_max_Nm']:g})"),
        ("feasible (dual bound finite)", lambda r: f"{r['quality']['feasible_dual']:.1%}"),
        ("patent: currents found", lambda r: f"{r['quality']['patent_ok']:.1%}"),
        (
            "patent: no root in range (eq. 36) / other failure",
            lambda r: (
                f"{_code(r, 'no root of the quartic'):.1%} / "
                f"{1 - r['quality']['patent_ok'] - _code(r, 'no root of the quartic'):.1%}"
            ),
        ),
        ("reference: currents found", lambda r: f"{r['quality']['reference_ok']:.1%}"),
        (
            "reference certified global (reaches the dual bound)",
            lambda r: f"{r['quality']['reference_certified_share']:.1%}",
        ),
        (
            "torque error, patent, unclamped (median / max, relative)",
            lambda r: (
                f"{r['quality']['patent_torque_err_rel_unclamped_median']:.1e} / "
                f"{r['quality']['patent_torque_err_rel_unclamped_max']:.1e}"
            ),
        ),
        (
            "torque error, reference (median / max)",
            lambda r: (
                f"{r['quality']['reference_torque_err_rel_median']:.1e} / "
                f"{r['quality']['reference_torque_err_rel_max']:.1e}"
            ),
        ),
        (
            "energy patent / reference (median / p90 / max; pairs)",
            lambda r: (
                f"{r['quality']['energy_ratio_patent_over_reference_median']:.2f} / "
                f"{r['quality']['energy_ratio_patent_over_reference_p90']:.2f} / "
                f"{r['quality']['energy_ratio_patent_over_reference_max']:.2f} ({r['quality']['energy_pairs']})"
            ),
        ),
        ("clamp (clip) changed the torque: share of requests", lambda r: f"{r['quality']['patent_clamped']:.1%}"),
        (
            "  its torque error (median / max) / direction error (median)",
            lambda r: (
                f"{r['quality']['patent_torque_err_rel_clamped_median']:.1%} / "
                f"{r['quality']['patent_torque_err_rel_clamped_max']:.1%} / "
                f"{r['quality']['patent_clamped_direction_err_deg_median']:.1f} deg"
            ),
        ),
        (
            "  same requests, clamp = scale (median torque error)",
            lambda r: f"{r['quality']['patent_scale_torque_err_rel_clamped_median']:.1%}",
        ),
        (
            "patent solves/s, batch of N (one core, CPU time)",
            lambda r: f"{r['speed']['batch_solves_per_s']:,.0f} ({r['speed']['batch_x_frame_rate']:.0f}x 482 fps)",
        ),
        ("  of which the compiled FIG. 10 steps alone", lambda r: f"{r['speed']['kernel_solves_per_s']:,.0f}"),
        (
            "patent solves/s, one allocate() call each",
            lambda r: f"{r['speed']['single_call_solves_per_s']:,.0f} ({r['speed']['single_x_frame_rate']:.0f}x)",
        ),
        ("reference, CPU s per request", lambda r: f"{r['quality']['reference_cpu_s_per_request']:.3f}"),
    ]
    out = ["| | " + " | ".join(f"`{n}`" for n in names) + " |", "|---|" + "---|" * len(names)]
    for label, f in rows:
        out.append(f"| {label} | " + " | ".join(f(results[n]) for n in names) + " |")
    return out


def _code(r, prefix):
    return sum(v for k, v in r["quality"]["patent_codes"].items() if k.startswith(prefix)) / r["quality"]["requests"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motor", action="append", help="preset name or TOML file (repeat; default every preset)")
    ap.add_argument("--requests", type=int, default=300)
    ap.add_argument("--speed-requests", type=int, default=20000)
    ap.add_argument("--torque-max-Nm", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    _onecore.pin_to_one_core()
    from gridvision.motor import model as gm

    results = {}
    for name in args.motor or gm.MOTOR_PRESETS:
        motor = gm.load_motor(name)
        rng = np.random.default_rng(args.seed)
        R, T = requests(motor, args.requests, args.torque_max_Nm, rng)
        results[motor.name] = {
            "n_stator": motor.n_stator,
            "n_rotor": motor.n_rotor,
            "torque_max_Nm": args.torque_max_Nm,
            "quality": quality(motor, R, T, progress=not args.no_progress),
            "speed": speed(motor, args.speed_requests, np.random.default_rng(args.seed + 1)),
        }
    print("\n".join(table(results)))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
