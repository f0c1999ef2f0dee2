"""The frame type every source yields and every driver consumes (:class:`Frame`): one instant
of a sequence, each sensor's image with the readout window it covers, its time and the problems
met reading it.  Rendered frames (:func:`gridvision.render.frames.rendered`), frames read from
disk (:func:`gridvision.io.sources.iter_frames`) and live frames all take this one shape."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["Frame"]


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
