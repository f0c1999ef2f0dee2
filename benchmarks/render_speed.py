"""Renderer throughput on one core: full frame vs the patent's quarter window, per backend.

    python benchmarks/render_speed.py [--frames 400] [--json out.json] [--pyrender]

Pins BLAS/OpenMP to one thread before numpy loads, renders random poses of the default
``patent-dual`` rig (one 192 x 165 sensor, 4 samples per pixel), and reports frames per second
for the exact backend (reflectance + image formation to 8-bit DN), full frame and windowed,
with the windowed speed-up measured in the same run.
"""

import argparse
import json
import os
import sys
import time

import _onecore  # noqa: F401  (one thread, before numpy loads)
import numpy as np


def fps(renderer, poses, repeats):
    renderer.render(poses[0])  # warm-up
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i, R in enumerate(poses):
            renderer.render(R, frame_index=i)
        best = min(best, time.perf_counter() - t0)
    return len(poses) / best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--pyrender", action="store_true", help="also time the pyrender backend")
    args = ap.parse_args(argv)
    _onecore.pin_to_one_core()
    import dataclasses

    from gridvision.motion.trajectory import random_cone
    from gridvision.render import RigRenderer
    from gridvision.rig.readout import quarter_window
    from gridvision.rig.spec import preset

    base = preset("patent-single")
    poses = random_cone(args.frames, 45.0, seed=0).R_stator_from_rotor
    quarter = quarter_window(base.sensors[0])  # half the rows and half the columns, centred
    results = {}
    for spp in (1, 4):
        rig = dataclasses.replace(base, render=dataclasses.replace(base.render, samples_per_pixel=spp))
        full = fps(RigRenderer(rig), poses, args.repeats)
        win = fps(RigRenderer(rig, windows={"Q1": quarter}), poses, args.repeats)
        results[f"exact_spp{spp}"] = {"full_fps": full, "quarter_window_fps": win, "window_speedup": win / full}
    if args.pyrender:
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        r = RigRenderer(base, "pyrender")
        few = poses[: max(10, args.frames // 20)]
        results["pyrender_spp4"] = {"full_fps": fps(r, few, 1)}
        r.close()
    print(
        f"gridvision renderer benchmark: one {base.sensors[0].width_px} x "
        f"{base.sensors[0].height_px} sensor, {args.frames} random poses, one core"
    )
    print(f"{'backend':<16} {'full fps':>10} {'window fps':>11} {'speed-up':>9}")
    for k, v in results.items():
        print(
            f"{k:<16} {v['full_fps']:10.0f} {v.get('quarter_window_fps', float('nan')):11.0f} "
            f"{v.get('window_speedup', float('nan')):9.2f}"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
