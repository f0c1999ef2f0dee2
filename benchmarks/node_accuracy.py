"""Rendered node positions vs an independent pinhole projection, both backends.

    python benchmarks/node_accuracy.py [--poses 20]

Uses the test suite's independent reference geometry (tests/_geometry.py: its own pinhole and
a dark-line centroid node finder) on random poses inside a 45 deg shaft cone, both sensors of
the ``patent-dual`` preset; prints max and RMS error per axis in pixels.
"""

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import numpy as np  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=20)
    args = ap.parse_args(argv)
    from gridvision.motion.trajectory import random_cone
    from gridvision.rig.spec import preset

    from _geometry import node_errors

    rig = preset("patent-dual")
    poses = random_cone(args.poses, 45.0, seed=100).R_stator_from_rotor
    print(f"{'backend':<9} {'nodes':>6} {'max |du|':>9} {'max |dv|':>9} {'rms du':>7} {'rms dv':>7}  (px)")
    for backend in ("exact", "pyrender"):
        e = node_errors(rig, backend, poses)
        mx, rms = np.abs(e).max(0), np.sqrt((e**2).mean(0))
        print(f"{backend:<9} {len(e):6d} {mx[0]:9.3f} {mx[1]:9.3f} {rms[0]:7.3f} {rms[1]:7.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
