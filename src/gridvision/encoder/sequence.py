"""One frame type and one sequence driver: frames from any source -> tracker(s) -> results.

Every loop that recovers a sequence -- ``gridvision recover`` (:mod:`gridvision.encoder.batch`), the
bench (:mod:`gridvision.tools.bench`), the hostile corpus (:mod:`gridvision.tools.hostile`), the benchmark
scripts -- runs through :func:`drive`, so a frame that cannot be read, a run that acquires every
frame on its own and the timing are handled once.

* :class:`Frame`: one instant of the sequence, every sensor's image with the readout window it
  covers, its timestamp, and the problems met reading it;
* sources: :func:`gridvision.render.frames.rendered` (a trajectory through a renderer),
  :func:`gridvision.encoder.batch.folder_frames` (a folder on disk), or any iterable of
  :class:`Frame` (defined in :mod:`gridvision.io.frames`, re-exported here);
* :func:`drive`: steps one tracker per recovery configuration on every frame and yields the
  estimates; a frame with no usable image is ``bad-image`` with its problems as the reason,
  problems of a frame that still has images are prefixed to the estimate's reason.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

from ..io.frames import Frame

__all__ = ["Frame", "Step", "drive"]


@dataclass(frozen=True)
class Step:
    """What :func:`drive` yields per frame: the frame and, per configuration name, the estimate
    and the seconds its tracker took."""

    frame: Frame
    estimates: dict
    seconds: dict


def drive(frames: Iterable[Frame], trackers: dict, *, fresh: Callable | None = None) -> Iterator[Step]:
    """Step every tracker on every frame, in frame order.

    Parameters
    ----------
    frames : iterable of Frame
    trackers : dict
        Configuration name -> :class:`gridvision.encoder.tracking.Tracker` (its state carries over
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
