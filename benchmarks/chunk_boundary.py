"""How far chunked recovery (a cluster's, or --workers') is from one tracker over every frame,
at each chunk boundary (issue 21: the figure docs/cluster-paths.md states).

    python benchmarks/chunk_boundary.py DIR CHUNK_FRAMES OUT_DIR [--rig RIG]

Recovers DIR twice with ``--init truth``: in chunks of CHUNK_FRAMES frames (the engine path of
a cluster run, here on :class:`gridvision.tools.cluster.InProcess`, which gives the Dask workers'
bytes: tests/test_cluster.py) and as one tracker; prints the largest pose difference, its ratio
to the smaller protection level, and per boundary the difference on its first frame, over its
first 10 and over the 20 after those.
"""

import argparse
import csv
from pathlib import Path

import numpy as np

from gridvision.core import conventions as cv
from gridvision.encoder.batch import recover_folder
from gridvision.rig import load_rig
from gridvision.tools.cluster import InProcess


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir")
    ap.add_argument("chunk", type=int)
    ap.add_argument("out")
    ap.add_argument("--rig", default="patent-dual")
    a = ap.parse_args()
    root, out = Path(a.dir), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rig = load_rig(a.rig)
    recover_folder(root, rig, out / "chunked.csv", init="truth", engine=InProcess(), chunk_frames=a.chunk)
    recover_folder(root, rig, out / "one.csv", init="truth")
    A, B = (list(csv.DictReader(open(out / f))) for f in ("chunked.csv", "one.csv"))

    def q(r):
        return cv.matrix_from_quat_wxyz(np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")]))

    ok = [x["status"] == y["status"] == "ok" for x, y in zip(A, B)]
    diff = np.array([np.rad2deg(cv.angle_between_rotations(q(x), q(y))) if o else np.nan for x, y, o in zip(A, B, ok)])
    prot = np.array(
        [min(float(x["protection_deg"]), float(y["protection_deg"])) if o else np.nan for x, y, o in zip(A, B, ok)]
    )
    n = len(A)
    chunks = max(1, min(-(-n // a.chunk), n // 8))  # batch.recover_folder's cut
    bounds = np.linspace(0, n, chunks + 1).astype(int)[1:-1]
    print(
        f"{n} frames in {chunks} chunks; statuses equal: {all(x['status'] == y['status'] for x, y in zip(A, B))}; "
        f"ok in both: {sum(ok)}"
    )
    print(
        f"largest pose difference {np.nanmax(diff):.3g} deg (frame {int(np.nanargmax(diff))}); "
        f"largest difference / protection level {np.nanmax(diff / prot):.3g}"
    )
    for b in bounds:
        later = diff[b + 10 : b + 30]
        print(
            f"  boundary {b}: first frame {diff[b]:.3g} deg, first 10 {np.nanmax(diff[b : b + 10]):.3g}, "
            f"next 20 {np.nanmax(later) if len(later) else float('nan'):.3g}"
        )


if __name__ == "__main__":
    main()
