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


def run(out_dir: Path, force: bool = True) -> int:
    from .batch import recover_folder
    from .bench import _noisy
    from .dataset import render_dataset
    from .evaluate import error_table
    from .identify import spin_symmetry_deg
    from .rig import preset
    from .trajectory import table2

    rig = _noisy(preset("patent-dual"))
    traj = table2(("XYz",), frame_rate_hz=30.0)
    out_dir = Path(out_dir)
    s = render_dataset(rig, traj, out_dir / "frames", force=force, progress=True,
                       command=f"gridvision demo --out {out_dir}")
    print(f"1. rendered {s.frames} frames x {len(s.sensors)} sensors of rig {rig.name!r} "
          f"(paper Table 2 motion 'XYz', noise 2 DN, blur 0.7 px) into {out_dir / 'frames'} "
          f"in {s.seconds:.1f} s")
    tracked, _ = recover_folder(out_dir / "frames", rig, out_dir / "poses_tracked.csv", init="truth")
    acquired, _ = recover_folder(out_dir / "frames", rig, out_dir / "poses_absolute.csv", init="absolute",
                                 workers=1)
    print(f"2. recovered every frame from the images and the rig file: tracked in "
          f"{tracked.seconds:.1f} s, acquired absolutely in {acquired.seconds:.1f} s")
    truth = out_dir / "frames" / "truth.csv"
    print("3. report (errors against the rendered truth)")
    _print_table("tracked from the known start (--init truth):",
                 error_table(out_dir / "poses_tracked.csv", truth))
    _print_table(f"acquired without a start (--init absolute); plain grid, error modulo "
                 f"{spin_symmetry_deg(rig.grid):g} deg of spin:",
                 error_table(out_dir / "poses_absolute.csv", truth, spin_symmetry_deg(rig.grid)))
    print(f"\nfiles: {out_dir / 'poses_tracked.csv'}, {out_dir / 'poses_absolute.csv'}; "
          f"columns in docs/schema.md")
    return 0
