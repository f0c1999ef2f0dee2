"""A live encoder: frames from running cameras (or a replayed recording, or the renderer) to
poses on streams, in real time, with a measured latency (``gridvision live``, docs/live.md).

* :func:`track` -- ``track(rig, {"Q1": "replay:DIR", "Q2": "replay:DIR"}, init=...)`` yields a
  :class:`LiveEstimate` per frame set: the :class:`~gridvision.encoder.tracking.PoseEstimate` that
  ``recover`` gives for the same frames, with ``t_capture_s`` and ``t_sent_s``
  (:func:`time.monotonic`, s);
* :class:`Source` -- the protocol a camera of one's own implements (open / read / close);
  the built-in sources are parsed from ``replay:``, ``sim:``, ``opencv:``, ``genicam:`` specs
  (:mod:`gridvision.live.sources`);
* :class:`Stream` and :func:`open_stream` -- UDP JSON, ZeroMQ PUB, LSL, serial binary, FicTrac
  lines, and the poses file (:mod:`gridvision.live.streams`).

May import: core, rig, io, motion, render, encoder.
"""

from .engine import LiveEstimate, LiveStats, track
from .sources import Captured, Source, open_sources, parse_source
from .streams import FileStream, Record, Stream, check_fields, open_stream, record_of

__all__ = [
    "track",
    "LiveEstimate",
    "LiveStats",
    "Source",
    "Captured",
    "parse_source",
    "open_sources",
    "Stream",
    "open_stream",
    "FileStream",
    "Record",
    "record_of",
    "check_fields",
]
