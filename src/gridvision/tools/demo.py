"""The built-in end-to-end demo (``gridvision demo``): render, recover, report.

Renders the paper's Table 2 motion ``XYz`` as the default ``patent-dual`` rig sees it (with
realistic sensor noise, 2 DN at 8 bit, and 0.7 px defocus), recovers the orientation of every
frame from the images alone twice -- tracked from the known start (``--init truth``), and
acquired from nothing (``--init absolute``, a plain grid: the spin is then known only modulo
d_beta) -- and prints the accuracy against the truth it rendered.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _print_table(title: str, t: dict) -> None:
    st, e = t["status"], t["err_deg"]
    counts = {s: int((st == s).sum()) for s in ("ok", "ambiguous", "lost", "bad-image")}
    print(f"\n{title}")
    print("  frames: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    have = np.isfinite(e[:, 0])
    if not have.any():
        print("  no orientation reported")
        return
    print(f"  {'error (deg)':<14}{'total':>10}{'about X':>10}{'about Y':>10}{'about Z':>10}")
    for name, f in (("max", np.nanmax), ("RMS", lambda a, axis: np.sqrt(np.nanmean(a**2, axis=axis)))):
        v = f(e[have], axis=0)
        print(f"  {name:<14}" + "".join(f"{x:10.4f}" for x in v))
    ok = st == "ok"
    if ok.any():
        from ..motion.evaluate import wrong_ok

        p = t["protection_deg"][ok]
        print(
            f"  integrity: {wrong_ok(st, e, t['protection_deg'])} of {int(ok.sum())} ok frames beyond their "
            f"protection level (median {np.median(p):.4f} deg; largest error / protection "
            f"{np.max(e[ok, 0] / p):.2f})"
        )


MARKER = ".gridvision-demo"
_DEMO_NAMES = {"frames", "poses_tracked.csv", "poses_absolute.csv", MARKER}


def _is_previous_demo(out_dir: Path) -> bool:
    """A folder the demo wrote: it holds the demo's marker, or (a demo from before the marker)
    only the demo's files, with frames that ``gridvision demo`` rendered."""
    if (out_dir / MARKER).is_file():
        return True
    if not {p.name for p in out_dir.iterdir()} <= _DEMO_NAMES:
        return False
    try:
        import json

        meta = json.loads((out_dir / "frames" / "dataset.json").read_text())
        return isinstance(meta, dict) and str(meta.get("command", "")).startswith("gridvision demo")
    except (OSError, ValueError):
        return False


def check_out_dir(out_dir: Path, force: bool = False) -> None:
    """The demo writes ``frames/``, ``poses_tracked.csv`` and ``poses_absolute.csv`` into
    ``out_dir``, replacing those of a previous demo; a folder that holds anything else is refused
    unless ``force`` (then only those three names are replaced; nothing else is touched)."""
    if out_dir.exists() and not out_dir.is_dir():
        raise FileExistsError(f"{out_dir}: exists and is a file, not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not force and not _is_previous_demo(out_dir):
        raise FileExistsError(
            f"{out_dir}: exists and is not a previous demo's folder (use --force to write "
            f"the demo into it: it replaces frames/, poses_tracked.csv and poses_absolute.csv)"
        )


def run(out_dir: Path, force: bool = False) -> int:
    """Render, recover and report into ``out_dir``; 0 when the tracked run has ok frames, else 3."""
    from ..encoder.batch import recover_folder
    from ..encoder.identify import spin_symmetry_deg
    from ..motion.evaluate import error_table
    from ..motion.trajectory import table2
    from ..render.dataset import render_dataset
    from ..rig.spec import preset, with_sensor_noise

    out_dir = Path(out_dir)
    check_out_dir(out_dir, force)
    rig = with_sensor_noise(preset("patent-dual"))
    traj = table2(("XYz",), frame_rate_hz=30.0)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / MARKER).write_text(
        "written by `gridvision demo`: the next demo may replace frames/, "
        "poses_tracked.csv and poses_absolute.csv here\n"
    )
    # the folder is the demo's (or --force): its own frames/ and poses files are replaced
    s = render_dataset(
        rig, traj, out_dir / "frames", force=True, progress=True, command=f"gridvision demo --out {out_dir}"
    )
    print(
        f"1. rendered {s.frames} frames x {len(s.sensors)} sensors of rig {rig.name!r} "
        f"(paper Table 2 motion 'XYz', noise 2 DN, blur 0.7 px) into {out_dir / 'frames'} "
        f"in {s.seconds:.1f} s"
    )
    tracked, _ = recover_folder(out_dir / "frames", rig, out_dir / "poses_tracked.csv", init="truth")
    acquired, _ = recover_folder(out_dir / "frames", rig, out_dir / "poses_absolute.csv", init="absolute", workers=1)
    print(
        f"2. recovered every frame from the images and the rig file: tracked in "
        f"{tracked.seconds:.1f} s, acquired absolutely in {acquired.seconds:.1f} s"
    )
    truth = out_dir / "frames" / "truth.csv"
    print("3. report (errors against the rendered truth)")
    _print_table("tracked from the known start (--init truth):", error_table(out_dir / "poses_tracked.csv", truth))
    _print_table(
        f"acquired without a start (--init absolute); plain grid, error modulo "
        f"{spin_symmetry_deg(rig.grid):g} deg of spin:",
        error_table(out_dir / "poses_absolute.csv", truth, spin_symmetry_deg(rig.grid)),
    )
    print(f"\nfiles: {out_dir / 'poses_tracked.csv'}, {out_dir / 'poses_absolute.csv'}; columns in docs/schema.md")
    return 0 if tracked.counts.get("ok", 0) else 3
