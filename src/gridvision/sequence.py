"""One frame type and one sequence driver: frames from any source -> tracker(s) -> results.

Every loop that recovers a sequence -- ``gridvision recover`` (:mod:`gridvision.batch`), the
bench (:mod:`gridvision.bench`), the hostile corpus (:mod:`gridvision.hostile`), the benchmark
scripts -- runs through :func:`drive`, so a frame that cannot be read, a run that acquires every
frame on its own and the timing are handled once.

* :class:`Frame`: one instant of the sequence, every sensor's image with the readout window it
  covers, its timestamp, and the problems met reading it;
* sources: :func:`rendered` (a trajectory through a renderer), :func:`gridvision.batch.folder_frames`
  (a folder on disk), or any iterable of :class:`Frame`;
* :func:`drive`: steps one tracker per recovery configuration on every frame and yields the
  estimates; a frame with no usable image is ``bad-image`` with its problems as the reason,
  problems of a frame that still has images are prefixed to the estimate's reason.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from .rig import Rig
from .window import Window

__all__ = ["Frame", "Step", "rendered", "drive"]


@dataclass(frozen=True)
class Frame:
    """One instant of a sequence.

    index : int
        Frame number.
    t_s : float
        Timestamp (s).
    images : dict
        Sensor name -> (image ``(h, w)`` uint8/uint16 as read, :class:`~gridvision.rig.Window`
        the image covers).  A sensor whose image could not be read is absent.
    problems : tuple of str
        What went wrong reading it (file and fault), in sensor order.
    render_s : float
        Seconds spent producing it (rendering), for throughput reports.
    """

    index: int
    t_s: float
    images: dict = field(default_factory=dict)
    problems: tuple = ()
    render_s: float = 0.0


@dataclass(frozen=True)
class Step:
    """What :func:`drive` yields per frame: the frame and, per configuration name, the estimate
    and the seconds its tracker took."""

    frame: Frame
    estimates: dict
    seconds: dict


def rendered(rig: Rig, traj, renderer=None, frames=None) -> Iterator[Frame]:
    """Frames of a trajectory as the rig sees them: the exact renderer over each frame's
    exposure poses (motion blur), full frames.  ``frames``: the frame indices to render
    (default all)."""
    from .render import RigRenderer

    own = renderer is None
    r = RigRenderer(rig) if own else renderer
    full = {c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras}
    try:
        for i in range(len(traj)) if frames is None else frames:
            t0 = time.perf_counter()
            poses = traj.exposure_poses(int(i), rig.blur.exposure_s, rig.blur.motion_samples)
            imgs = r.render(poses, frame_index=int(i))
            yield Frame(int(i), float(traj.t_s[i]), {k: (v, full[k]) for k, v in imgs.items()},
                        render_s=time.perf_counter() - t0)
    finally:
        if own:
            r.close()


def drive(frames: Iterable[Frame], trackers: dict, *, fresh: Callable | None = None) -> Iterator[Step]:
    """Step every tracker on every frame, in frame order.

    Parameters
    ----------
    frames : iterable of Frame
    trackers : dict
        Configuration name -> :class:`gridvision.tracking.Tracker` (its state carries over
        from frame to frame).
    fresh : callable, optional
        ``fresh(name) -> Tracker``: a new tracker for every frame (each frame acquired on its
        own, ``--init each``).
    """
    from .tracking import PoseEstimate

    for fr in frames:
        ests, secs = {}, {}
        for name in trackers:
            tracker = fresh(name) if fresh is not None else trackers[name]
            t0 = time.perf_counter()
            if not fr.images:
                est = PoseEstimate("bad-image", "; ".join(fr.problems), solver=tracker.config.solver)
            else:
                est = tracker.step(fr.images, fr.t_s)
                if fr.problems:
                    est = dataclasses.replace(est, reason="; ".join([*fr.problems, est.reason]).strip("; "))
            secs[name] = time.perf_counter() - t0
            ests[name] = est
        yield Step(fr, ests, secs)


def truth_velocity(R_stator_from_rotor: np.ndarray, t_s: np.ndarray) -> np.ndarray | None:
    """Angular velocity (rad/s, stator frame) at the first of a sequence of poses ``(n, 3, 3)``
    at times ``(n,)``: what a start from the truth knows besides the pose; None when unknown."""
    from .conventions import angular_velocity_rad_s

    if len(t_s) < 2 or not t_s[1] > t_s[0]:
        return None
    return angular_velocity_rad_s(R_stator_from_rotor[0], R_stator_from_rotor[1], t_s[1] - t_s[0])
