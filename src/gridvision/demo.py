"""The built-in end-to-end demo (``gridvision demo``): render a short dataset on the default
rig and report what the sensors saw.  Later stages (recovery, accuracy report) plug in here."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def run(out_dir: Path, force: bool = True) -> int:
    from . import io as gio
    from .dataset import render_dataset
    from .rig import preset
    from .trajectory import load_trajectory

    rig = preset("patent-dual")
    traj = load_trajectory("demo")
    s = render_dataset(rig, traj, out_dir, force=force, progress=True,
                       command=f"gridvision demo --out {out_dir}")
    print(f"rendered {s.frames} frames x {len(s.sensors)} sensors of rig {rig.name!r} "
          f"(Table 2 motion 'XY') into {out_dir} in {s.seconds:.2f} s")
    print(f"{'sensor':>6} {'frames':>6} {'mean DN':>8} {'min':>4} {'max':>4}")
    for name in s.sensors:
        imgs = [gio.read_frame(gio.frame_path(out_dir, name, i)) for i in range(s.frames)]
        stack = np.stack(imgs)
        print(f"{name:>6} {len(imgs):>6} {stack.mean():8.1f} {stack.min():4d} {stack.max():4d}")
    print(f"truth: {out_dir / 'truth.csv'}; schema: {out_dir / 'schema.md'}")
    return 0
