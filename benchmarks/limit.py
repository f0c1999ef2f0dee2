"""The tracker against the Cramér-Rao bound (issue 20), and the line-centre bias curve.

    python benchmarks/limit.py table [--frames 30] [--quick] [--line-fit profile] [--refine photometric]
                                     [--json out.json] [--force]
    python benchmarks/limit.py bias [--steps 40] [--png docs/img/limit-bias.png] [--force]
    python benchmarks/limit.py ml [--n 200]
    python benchmarks/limit.py speed [--frames 40] [--repeat 3]
    python benchmarks/limit.py align [--frames 10]

``table``: efficiency = tracker RMS / bound over read noise, shot noise, blur, quarter/full
window and shaft inclination (:func:`gridvision.tools.limitbench.efficiency_sweep`), patent-dual.
``bias``: the line-centre error of ``extract.measure_lines`` against the line's sub-pixel
phase, noiseless frames, sharp and 0.7 px blur (:func:`gridvision.tools.limitbench.line_bias_curve`).
``speed``: the tracker's milliseconds per frame set, one core: the centroid (default), the
profile fit, and the centroid with the photometric refinement (``--refine photometric``).
``align``: the tracker followed by a photometric alignment of the windows it read
(:func:`gridvision.tools.limitbench.photometric_case`), against the bound and its cost.
``ml``: the spread of direct maximum-likelihood fits of N noisy renders of one pose against
the bound (:func:`gridvision.tools.limitbench.ml_spread`).
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import _onecore  # noqa: F401  (one BLAS/OpenMP thread, set before numpy loads)
import numpy as np


def _atomic_write(path: Path, data: bytes, force: bool) -> None:
    if path.exists() and not force:
        raise SystemExit(f"{path}: exists (pass --force to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def cmd_table(args) -> int:
    from gridvision.rig import preset
    from gridvision.tools import limitbench as lb

    rig = preset("patent-dual")
    print(
        "| read noise DN | full well e- | blur px | window | inclination deg | ok/frames | RMS deg | bound deg "
        "| efficiency | mean error deg |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")

    def row(r):
        fw = f"{r['full_well_e']:g}" if r["full_well_e"] else "-"
        print(
            f"| {r['read_noise_dn']:g} | {fw} | {r['blur_px']:g} | {r['window']} | {r['inclination_deg']:g} | "
            f"{r['ok']}/{r['frames']} | {r['rms_deg']:.5f} | {r['bound_deg']:.5f} | {r['efficiency']:.2f} | "
            f"{r['mean_err_deg']:.5f} |",
            flush=True,
        )

    t0 = time.perf_counter()
    rows = lb.efficiency_sweep(
        rig, frames=args.frames, quick=args.quick, progress=row, line_fit=args.line_fit, refine=args.refine
    )
    eff = np.array([r["efficiency"] for r in rows])
    at2 = np.array([r["efficiency"] for r in rows if r["read_noise_dn"] == 2.0 and not r["full_well_e"]])
    print(
        f"\nefficiency: median {np.median(eff):.2f}, range {eff.min():.2f}-{eff.max():.2f}; at 2 DN read noise "
        f"{at2.min():.2f}-{at2.max():.2f}  ({time.perf_counter() - t0:.0f} s)"
    )
    if args.json:
        _atomic_write(Path(args.json), json.dumps(rows, indent=1).encode(), args.force)
    return 0


def cmd_bias(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gridvision.rig import preset
    from gridvision.tools import limitbench as lb

    rig = preset("patent-dual")
    curves = {}
    for fit in ("centroid", "profile"):
        for blur in (0.0, 0.7):
            curves[(fit, blur)] = lb.line_bias_curve(lb.noisy_rig(rig, 0.0, blur), steps=args.steps, line_fit=fit)
    print("| phase px | " + " | ".join(f"{f}, blur {b:g}: bias px (std)" for f, b in curves) + " |")
    print("|---|" + "---|" * len(curves))
    ph = curves[("centroid", 0.0)]["phase"]
    for i, p in enumerate(ph):
        print(
            f"| {p:+.3f} | "
            + " | ".join(f"{c['mean_px'][i]:+.4f} ({c['std_px'][i]:.4f})" for c in curves.values())
            + " |"
        )
    print()
    for (f, b), c in curves.items():
        print(
            f"{f}, blur {b:g} px: {c['sites']} sites, RMS of binned bias {c['rms_bias_px']:.4f} px, peak "
            f"{c['peak_bias_px']:.4f} px, RMS error {c['rms_err_px']:.4f} px"
        )
    fig, axs = plt.subplots(1, 2, figsize=(9.6, 3.8), dpi=110, sharey=True)
    for ax, blur in zip(axs, (0.0, 0.7)):
        for fit, mk in (("centroid", "o"), ("profile", "s")):
            c = curves[(fit, blur)]
            ax.errorbar(
                c["phase"],
                c["mean_px"],
                yerr=c["std_px"],
                marker=mk,
                ms=3,
                capsize=2,
                label={"centroid": "centroid (extract, default)", "profile": "profile fit (linefit)"}[fit],
            )
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel("true line centre minus nearest pixel centre (px)")
        ax.set_title(f"blur {blur:g} px")
        ax.legend(fontsize=8)
    axs[0].set_ylabel("measured - true centre (px)")
    fig.suptitle("Line-centre bias against sub-pixel phase (patent-dual, noiseless)")
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    _atomic_write(Path(args.png), buf.getvalue(), args.force)
    print(f"wrote {args.png}")
    return 0


def cmd_speed(args) -> int:
    """Tracker seconds per frame set (both sensors), one core, frames rendered beforehand."""
    from gridvision.encoder.tracking import RecoverConfig, Tracker
    from gridvision.motion.trajectory import truth_velocity
    from gridvision.render.frames import rendered
    from gridvision.rig import preset
    from gridvision.tools import limitbench as lb

    _onecore.pin_to_one_core()
    rig = lb.noisy_rig(preset("patent-dual"), 2.0, 0.7)
    traj = lb.spin_trajectory(20.0, args.frames)
    frames = list(rendered(rig, traj))
    w0 = truth_velocity(traj.R_stator_from_rotor, traj.t_s)
    print("| window | line fit | refine | ms per frame set | frames/s | x the 482 fps readout |")
    print("|---|---|---|---|---|---|")
    for window in ("quarter", "full"):
        for fit, refine in (("centroid", "none"), ("profile", "none"), ("centroid", "photometric")):
            best = float("inf")
            for _ in range(args.repeat):
                cfg = RecoverConfig(window=window, line_fit=fit, refine=refine)
                tr = Tracker(rig, cfg, init_R=traj.R_stator_from_rotor[0], init_w_rad_s=w0)
                tr.step(frames[0].images, frames[0].t_s)  # the first frame builds what is kept
                t0 = time.perf_counter()
                for fr in frames[1:]:
                    tr.step(fr.images, fr.t_s)
                best = min(best, (time.perf_counter() - t0) / (len(frames) - 1))
            print(
                f"| {window} | {fit} | {refine} | {1e3 * best:.2f} | {1 / best:.0f} | {1 / best / 482.1:.2f} |",
                flush=True,
            )
    return 0


def cmd_align(args) -> int:
    from gridvision.rig import preset
    from gridvision.tools import limitbench as lb

    rig = lb.noisy_rig(preset("patent-dual"), 2.0, 0.7)
    print(
        "| window | inclination deg | tracker RMS deg | aligned RMS deg | bound deg | efficiency aligned | "
        "alignment ms per frame set |"
    )
    print("|---|---|---|---|---|---|---|")
    for window in ("quarter", "full"):
        for inc in (0.0, 20.0, 40.0):
            r = lb.photometric_case(rig, window, inc, args.frames)
            print(
                f"| {window} | {inc:g} | {r['tracker_rms_deg']:.5f} | {r['rms_deg']:.5f} | {r['bound_deg']:.5f} | "
                f"{r['efficiency']:.2f} | {r['align_ms']:.0f} |",
                flush=True,
            )
    return 0


def cmd_ml(args) -> int:
    from gridvision import limit
    from gridvision.rig import preset
    from gridvision.tools import limitbench as lb

    rig = lb.noisy_rig(preset("patent-dual"), 2.0, 0.7, full_well_e=4000.0, seed=7)
    R = limit.inclined_pose(20.0, 13.3)
    r = lb.ml_spread(rig, R, args.n)
    print(
        f"ML fits of {r['n']} noisy renders (2 DN read, 4000 e- full well, blur 0.7 px, quarter windows): "
        f"RMS {r['rms_deg']:.6f} deg, bound {r['bound_deg']:.6f} deg, trace ratio {r['trace_ratio']:.3f} "
        f"+- {r['trace_ratio_sd']:.3f}"
    )
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("table", help="efficiency = tracker RMS / bound over the sweep")
    t.add_argument("--frames", type=int, default=30)
    t.add_argument("--quick", action="store_true")
    t.add_argument("--json", help="also write the rows to this JSON file")
    t.add_argument(
        "--line-fit",
        choices=("centroid", "profile"),
        default="centroid",
        help="the tracker's line-centre estimator (profile: gridvision.encoder.linefit, the prototype)",
    )
    t.add_argument("--refine", choices=("none", "photometric"), default="none", help="the tracker's last step")
    t.add_argument("--force", action="store_true")
    b = sub.add_parser("bias", help="line-centre bias against sub-pixel phase, PNG")
    b.add_argument("--steps", type=int, default=40)
    b.add_argument("--png", default="docs/img/limit-bias.png")
    b.add_argument("--force", action="store_true")
    sp = sub.add_parser("speed", help="tracker ms per frame set, centroid vs profile fit")
    sp.add_argument("--frames", type=int, default=40)
    sp.add_argument("--repeat", type=int, default=3)
    al = sub.add_parser("align", help="photometric alignment (limit.ml_fit) after the tracker, against the bound")
    al.add_argument("--frames", type=int, default=10)
    m = sub.add_parser("ml", help="spread of ML fits of noisy renders against the bound")
    m.add_argument("--n", type=int, default=200)
    args = ap.parse_args(argv)
    return {"table": cmd_table, "bias": cmd_bias, "ml": cmd_ml, "speed": cmd_speed, "align": cmd_align}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
