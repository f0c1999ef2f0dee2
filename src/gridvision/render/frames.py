"""Rendered frame sequences: a trajectory through the renderer, as :class:`gridvision.io.Frame`
objects that :func:`gridvision.encoder.sequence.drive` (or any consumer of frames) takes."""

from __future__ import annotations

import time
from collections.abc import Iterator

from ..io.frames import Frame
from ..rig.spec import Rig
from ..rig.window import Window

__all__ = ["rendered"]


def rendered(rig: Rig, traj, renderer=None, frames=None) -> Iterator[Frame]:
    """Frames of a trajectory as the rig sees them: the exact renderer over each frame's
    exposure poses (motion blur), full frames.  ``frames``: the frame indices to render
    (default all)."""
    from . import RigRenderer

    own = renderer is None
    r = RigRenderer(rig) if own else renderer
    full = {c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras}
    try:
        for i in range(len(traj)) if frames is None else frames:
            t0 = time.perf_counter()
            poses = traj.exposure_poses(int(i), rig.blur.exposure_s, rig.blur.motion_samples)
            imgs = r.render(poses, frame_index=int(i))
            yield Frame(
                int(i),
                float(traj.t_s[i]),
                {k: (v, full[k]) for k, v in imgs.items()},
                render_s=time.perf_counter() - t0,
            )
    finally:
        if own:
            r.close()
