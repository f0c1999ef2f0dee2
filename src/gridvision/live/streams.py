"""Where live estimates go: the :class:`Stream` interface and the streams behind
``gridvision live --stream URL`` and ``--out FILE`` (every record, byte and field in
``docs/live.md``).

A stream takes one record (:class:`Record`, a dict) per frame set from the tracker's thread
and must never block it: UDP and ZeroMQ drop a datagram/message the socket will not take now,
serial writes do not wait (a record that does not fit in the port's buffer is counted as a
timeout and left out whole, so the byte stream stays framed), LSL buffers in liblsl; the
output file is written by its own thread.  Each stream counts what it sent, dropped and timed
out.

* ``udp://HOST:PORT`` -- one JSON object per datagram (:func:`record_of`'s fields, plus the
  poses-CSV columns ``gridvision live --fields`` selects; the same in ZeroMQ's messages).
* ``zmq+tcp://HOST:PORT`` -- a ZeroMQ PUB socket bound there, one JSON message per record.
* ``lsl:NAME`` -- a Lab Streaming Layer outlet NAME, type ``Orientation``, 9 double channels
  (:data:`LSL_CHANNELS`), each sample stamped with its capture time (LSL's ``local_clock`` is
  :func:`time.monotonic`'s clock on Linux).
* ``serial:DEVICE@BAUD`` -- a 48-byte little-endian binary record with a CRC-16 (:data:`SERIAL_FORMAT`).
* ``fictrac+udp://HOST:PORT`` -- FicTrac's own output line (``FT, `` and its 25 fields), for
  programs written for FicTrac.
* ``--out FILE`` (:class:`FileStream`) -- the poses CSV of ``recover`` (or Parquet) plus the live
  columns, written as the run goes to ``FILE.partial``, flushed at least every second, renamed
  to FILE when the run ends.
"""

from __future__ import annotations

import binascii
import collections
import json
import math
import os
import socket
import struct
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

from ..rig import Rig

__all__ = [
    "Record",
    "record_of",
    "check_fields",
    "Stream",
    "UdpStream",
    "ZmqStream",
    "LslStream",
    "SerialStream",
    "FicTracStream",
    "FileStream",
    "open_stream",
    "STATUS_CODES",
    "SERIAL_FORMAT",
    "SERIAL_SIZE",
    "LSL_CHANNELS",
    "RECORD_FIELDS",
    "pack_serial",
    "FICTRAC_FIELDS",
    "LIVE_COLUMNS",
]

#: status -> code in the binary and LSL records
STATUS_CODES = {"ok": 0, "ambiguous": 1, "lost": 2, "bad-image": 3}
#: the JSON record's fields, in order
RECORD_FIELDS = (
    "frame",
    "t_capture_s",
    "t_sent_s",
    "status",
    "qw",
    "qx",
    "qy",
    "qz",
    "protection_deg",
    "residual_px",
    "identity",
    "reason",
    "dropped",
    "unpaired",
    "clock",
)
#: the serial record: magic "GV", version 1, status code, frame, t_capture_s, t_sent_s, qw, qx,
#: qy, qz, protection_deg, dropped (saturating at 65535), CRC-16/CCITT-FALSE of bytes 0..45
SERIAL_FORMAT = "<2sBBIddfffffH"
SERIAL_SIZE = struct.calcsize(SERIAL_FORMAT) + 2
SERIAL_MAGIC = b"GV"
SERIAL_VERSION = 1
#: the LSL outlet's channels
LSL_CHANNELS = ("frame", "t_capture_s", "t_sent_s", "status_code", "qw", "qx", "qy", "qz", "protection_deg")
#: FicTrac's 25 output fields (its doc/data_header.txt, v2.1), as they are filled here (docs/live.md)
FICTRAC_FIELDS = (
    "frame counter",
    "delta rotation cam x",
    "delta rotation cam y",
    "delta rotation cam z",
    "delta rotation error score",
    "delta rotation lab x",
    "delta rotation lab y",
    "delta rotation lab z",
    "absolute rotation cam x",
    "absolute rotation cam y",
    "absolute rotation cam z",
    "absolute rotation lab x",
    "absolute rotation lab y",
    "absolute rotation lab z",
    "integrated x position",
    "integrated y position",
    "integrated animal heading",
    "animal movement direction",
    "animal movement speed",
    "integrated forward motion",
    "integrated side motion",
    "timestamp",
    "sequence counter",
    "delta timestamp",
    "alt. timestamp",
)
#: the columns the output file has after the poses CSV's
LIVE_COLUMNS = ("t_capture_s", "t_sent_s", "latency_ms", "dropped", "unpaired", "clock")


def _quat_wxyz(R) -> tuple:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method; the same
    rotation as :func:`gridvision.core.conventions.quat_wxyz_from_matrix`, without scipy's cost)."""
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    tr = a + e + i
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (h - f) / s, (c - g) / s, (d - b) / s
    elif a > e and a > i:
        s = math.sqrt(1.0 + a - e - i) * 2
        w, x, y, z = (h - f) / s, 0.25 * s, (b + d) / s, (c + g) / s
    elif e > i:
        s = math.sqrt(1.0 + e - a - i) * 2
        w, x, y, z = (c - g) / s, (b + d) / s, 0.25 * s, (f + h) / s
    else:
        s = math.sqrt(1.0 + i - a - e) * 2
        w, x, y, z = (d - b) / s, (c + g) / s, (f + h) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        n = -n
    return w / n, x / n, y / n, z / n


def _num(v: float):
    return v if math.isfinite(v) else None


class Record(dict):
    """One frame set's record (keys :data:`RECORD_FIELDS`); :meth:`json` encodes it once for
    every stream that sends JSON.  ``live`` is the :class:`~gridvision.live.engine.LiveEstimate`."""

    __slots__ = ("live", "_json")

    def json(self) -> bytes:
        """The record as one JSON object (UTF-8; NaN as null)."""
        try:
            return self._json
        except AttributeError:
            self._json = json.dumps(self, separators=(",", ":")).encode()
            return self._json


def check_fields(rig: Rig, fields) -> tuple:
    """``gridvision live --fields``: the poses-CSV columns (docs/schema.md) to add to every JSON
    record, checked against ``rig``'s columns; those the record already has are left out.  A
    column that is not one is a ValueError naming it and the columns there are."""
    from ..encoder.batch import pose_columns

    cols = pose_columns(rig)
    out = []
    for f in fields:
        f = f.strip()
        if not f or f in RECORD_FIELDS:
            continue
        if f not in cols:
            raise ValueError(
                f"--fields {f!r}: not a poses-CSV column of the rig {rig.name} (columns: {', '.join(cols)})"
            )
        out.append(f)
    return tuple(dict.fromkeys(out))


def _json_value(v):
    """A poses-CSV cell as a JSON value: a number when it reads as one, null when empty, else text."""
    if v is None or isinstance(v, bool):
        return v
    if isinstance(v, (int, float)):
        return v if math.isfinite(v) else None
    s = str(v)
    if not s:
        return None
    try:
        return int(s)
    except ValueError:
        pass
    try:
        x = float(s)
    except ValueError:
        return s
    return x if math.isfinite(x) else None


def record_of(le, fields: tuple = (), rig: Rig | None = None, t0_s: float = 0.0) -> Record:
    """The record of a :class:`~gridvision.live.engine.LiveEstimate` (fields in docs/live.md):
    quaternion of R_stator_from_rotor (w >= 0; null without a pose), protection and residual
    null when not finite.

    ``fields`` (from :func:`check_fields`): poses-CSV columns added after the record's own, as
    ``recover`` writes them (``t_s``: capture time since ``t0_s``, the run's start, s); numbers
    as JSON numbers, empty cells as null.  They cost the tracker's thread a poses-CSV row per
    frame set (the Euler-angle columns about 0.6 ms more: one rotation converted at a time)."""
    est = le.estimate
    R = est.R_stator_from_rotor
    q = _quat_wxyz(R) if R is not None else (None, None, None, None)
    r = Record(
        frame=int(le.frame),
        t_capture_s=le.t_capture_s,
        t_sent_s=le.t_sent_s,
        status=est.status,
        qw=q[0],
        qx=q[1],
        qy=q[2],
        qz=q[3],
        protection_deg=_num(est.protection_deg),
        residual_px=_num(est.residual_px),
        identity=est.identity,
        reason=est.reason,
        dropped=le.dropped,
        unpaired=le.unpaired,
        clock=le.clock,
    )
    if fields:
        from .. import io as gio
        from ..encoder.batch import pose_row

        # the Euler/quaternion columns only when asked for (they convert the rotation)
        pose_cols = gio.TRUTH_COLUMNS[2:15]
        skip = None if any(f in pose_cols for f in fields) else dict.fromkeys(pose_cols, "")
        row = pose_row(rig, int(le.frame), le.t_capture_s - t0_s, est, skip)
        for f in fields:
            r[f] = _json_value(row.get(f, ""))
    r.live = le
    return r


class Stream:
    """A place records go.  ``send(record)`` must return at once; ``close()`` ends it.
    Counters: ``sent``, ``dropped`` (refused now: receiver slow or absent), ``timeouts``
    (serial writes that did not fit), ``errors`` (other send failures)."""

    url = ""

    def __init__(self):
        self.sent = self.dropped = self.timeouts = self.errors = 0

    def send(self, record: Record) -> None:
        """Send one record now, without waiting (what could not go out is counted)."""
        raise NotImplementedError

    def close(self) -> None:
        """End the stream and release what it holds."""
        pass

    def summary(self) -> str:
        """One line: what the stream did."""
        extra = "".join(
            f", {v} {k}"
            for k, v in (("dropped", self.dropped), ("timed out", self.timeouts), ("failed", self.errors))
            if v
        )
        return f"{self.url}: {self.sent} sent{extra}"


def _host_port(url: str, scheme: str) -> tuple[str, int]:
    u = urlsplit(url)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme != scheme or not u.hostname or port is None or u.path not in ("", "/"):
        raise ValueError(f"stream {url!r}: expected {scheme}://HOST:PORT")
    return u.hostname, port


class UdpStream(Stream):
    """One JSON object per datagram to HOST:PORT (non-blocking; a datagram the socket will not
    take now is dropped and counted)."""

    def __init__(self, url: str):
        super().__init__()
        self.url = url
        host, port = _host_port(url, "udp")
        try:
            info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except socket.gaierror as exc:
            raise OSError(f"{url}: unknown host {host} ({exc.strerror})") from None
        self.addr = info[4]
        self.sock = socket.socket(info[0], socket.SOCK_DGRAM)
        self.sock.setblocking(False)

    def _payload(self, record: Record) -> bytes:
        return record.json()

    def send(self, record: Record) -> None:
        """Send the record as one datagram (dropped and counted if the socket will not take it now)."""
        data = self._payload(record)
        if data is None:
            return
        try:
            self.sock.sendto(data, self.addr)
            self.sent += 1
        except (BlockingIOError, InterruptedError):
            self.dropped += 1
        except OSError:  # e.g. no route, a refused port reported by ICMP
            self.errors += 1

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


class ZmqStream(Stream):
    """A ZeroMQ PUB socket bound at tcp://HOST:PORT; one JSON message per record, sent without
    waiting.  PUB drops messages for a subscriber that is HWM (1000 messages) behind without
    telling the sender: those drops are ZeroMQ's and not in ``dropped``."""

    def __init__(self, url: str):
        super().__init__()
        self.url = url
        host, port = _host_port(url.replace("zmq+tcp://", "tcp://", 1), "tcp")
        try:
            import zmq
        except ImportError:
            raise OSError(f"{url}: pyzmq is not installed (pip install 'gridvision[live]')") from None
        self._zmq = zmq
        self.ctx = zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.PUB)
        self.sock.setsockopt(zmq.SNDHWM, 1000)
        self.sock.setsockopt(zmq.LINGER, 0)
        try:
            self.sock.bind(f"tcp://{host}:{port}")
        except zmq.ZMQError as exc:
            self.sock.close()
            why = "port in use" if exc.errno == zmq.EADDRINUSE else str(exc)
            raise OSError(f"{url}: {why}") from None

    def send(self, record: Record) -> None:
        """Publish the record's JSON (counted as dropped if ZeroMQ will not take it now)."""
        try:
            self.sock.send(record.json(), self._zmq.NOBLOCK)
            self.sent += 1
        except self._zmq.Again:
            self.dropped += 1

    def close(self) -> None:
        """Close the PUB socket (unsent messages are discarded)."""
        self.sock.close(0)


def _quiet_liblsl() -> None:
    """liblsl logs INFO lines on stderr when it starts; without a configuration of the user's
    (``LSLAPICFG``, ``~/lsl_api/lsl_api.cfg``, ``/etc/lsl_api/lsl_api.cfg``) it is given one that
    logs errors only, so that a run's stderr holds gridvision's lines."""
    import sys
    import tempfile

    if (
        "pylsl" in sys.modules
        or "LSLAPICFG" in os.environ
        or any(p.exists() for p in (Path.home() / "lsl_api" / "lsl_api.cfg", Path("/etc/lsl_api/lsl_api.cfg")))
    ):
        return
    with tempfile.NamedTemporaryFile("w", prefix="gridvision-lsl-", suffix=".cfg", delete=False) as fh:
        fh.write("[log]\nlevel = -2\n")
    os.environ["LSLAPICFG"] = fh.name


class LslStream(Stream):
    """A Lab Streaming Layer outlet (pylsl): 9 double channels (:data:`LSL_CHANNELS`) at an
    irregular rate; each sample's LSL timestamp is its capture time.  Missing values are NaN."""

    def __init__(self, name: str, url: str = ""):
        super().__init__()
        self.url = url or f"lsl:{name}"
        if not name:
            raise ValueError(f"stream {self.url!r}: expected lsl:NAME")
        _quiet_liblsl()
        try:
            import pylsl
        except (ImportError, RuntimeError, OSError) as exc:
            raise OSError(f"{self.url}: pylsl (with its liblsl) is not available ({exc})") from None
        info = pylsl.StreamInfo(
            name, "Orientation", len(LSL_CHANNELS), pylsl.IRREGULAR_RATE, "double64", f"gridvision-{name}"
        )
        chans = info.desc().append_child("channels")
        for ch in LSL_CHANNELS:
            c = chans.append_child("channel")
            c.append_child_value("label", ch)
            c.append_child_value("unit", "s" if ch.endswith("_s") else "deg" if ch.endswith("_deg") else "")
        self.outlet = pylsl.StreamOutlet(info)

    def send(self, record: Record) -> None:
        """Push the record's 9 channels, stamped with its capture time."""
        nan = float("nan")
        vals = [
            float(record["frame"]),
            record["t_capture_s"],
            record["t_sent_s"],
            float(STATUS_CODES.get(record["status"], 3)),
        ]
        vals += [nan if record[k] is None else float(record[k]) for k in ("qw", "qx", "qy", "qz", "protection_deg")]
        self.outlet.push_sample(vals, record["t_capture_s"])
        self.sent += 1

    def close(self) -> None:
        """Drop the outlet (its receivers see the stream end)."""
        self.outlet = None


def pack_serial(record: Record) -> bytes:
    """The 48-byte serial record (:data:`SERIAL_FORMAT`, docs/live.md): little-endian; the
    frame number modulo 2**32; quaternion and protection NaN without a pose; the CRC-16/CCITT-
    FALSE (polynomial 0x1021, initial 0xFFFF, no reflection, no final xor) of bytes 0..45."""
    nan = float("nan")
    q = [nan if record[k] is None else record[k] for k in ("qw", "qx", "qy", "qz", "protection_deg")]
    body = struct.pack(
        SERIAL_FORMAT,
        SERIAL_MAGIC,
        SERIAL_VERSION,
        STATUS_CODES.get(record["status"], 3),
        record["frame"] % (1 << 32),
        record["t_capture_s"],
        record["t_sent_s"],
        *q,
        min(int(record["dropped"]), 0xFFFF),
    )
    return body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))


def _baud_constant(baud: int, url: str):
    import termios

    const = getattr(termios, f"B{baud}", None)
    if const is None:
        rates = sorted(int(k[1:]) for k in dir(termios) if k.startswith("B") and k[1:].isdigit())
        raise ValueError(
            f"{url}: baud rate {baud} is not one this system's serial ports take "
            f"({', '.join(map(str, rates[-8:]))}, ...)"
        )
    return const


class SerialStream(Stream):
    """:func:`pack_serial` records to a serial device (raw mode, 8N1, BAUD), written without
    waiting: a record that does not fit in the port's output buffer now is not written (counted
    in ``timeouts``); the tail of a record the port took only in part goes out first next time,
    so the byte stream stays framed."""

    def __init__(self, url: str):
        super().__init__()
        import termios
        import tty

        self.url = url
        rest = url[len("serial:") :]
        device, sep, baud = rest.rpartition("@")
        if not sep or not device or not baud.isdigit():
            raise ValueError(f"stream {url!r}: expected serial:DEVICE@BAUD (e.g. serial:/dev/ttyACM0@921600)")
        self.baud = int(baud)
        const = _baud_constant(self.baud, url)
        try:
            self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except FileNotFoundError:
            raise FileNotFoundError(f"{url}: no device {device}") from None
        except OSError as exc:
            raise OSError(f"{url}: {device}: {exc.strerror}") from None
        try:
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            attrs[4] = attrs[5] = const
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(self.fd)
            raise OSError(f"{url}: {device} is not a serial port ({exc.args[-1]})") from None
        self._tail = b""

    def _write(self, data: bytes) -> bytes:
        try:
            n = os.write(self.fd, data)
        except (BlockingIOError, InterruptedError):
            return data
        return data[n:]

    def send(self, record: Record) -> None:
        """Write the record's 48 bytes if the port takes them now (else counted as timed out)."""
        if self._tail:
            self._tail = self._write(self._tail)
            if self._tail:
                self.timeouts += 1
                return
        data = pack_serial(record)
        rest = self._write(data)
        if rest == data:
            self.timeouts += 1
            return
        self._tail = rest
        self.sent += 1

    def close(self) -> None:
        """Close the device."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


class FicTracStream(UdpStream):
    """FicTrac's output line to HOST:PORT over UDP: ``FT, `` then its 25 fields (FicTrac's
    doc/data_header.txt), comma separated, then a newline; filled from the orientation as
    docs/live.md says.  Frame sets without a pose are not sent (FicTrac sends tracked frames);
    the next tracked frame starts a new sequence (sequence counter 1, delta rotation 0)."""

    def __init__(self, url: str, rig: Rig):
        super().__init__(url.replace("fictrac+udp://", "udp://", 1))
        self.url = url
        self.C = rig.cameras[0].R_stator_from_cam.T  # R_cam_from_stator of the first sensor
        self.prev = None
        self.count = self.seq = 0
        self.t_prev_ms = None
        self.posx = self.posy = self.heading = self.intx = self.inty = 0.0
        self.prev_heading = 0.0
        self.wall_offset = time.time() - time.monotonic()

    def fields(self, record: Record) -> list | None:
        """The 25 values of this record's line (None: not sent), updating the integrations."""
        import numpy as np

        from ..core.conventions import rotvec_from_matrix

        R = record.live.estimate.R_stator_from_rotor
        if R is None:
            self.prev, self.seq = None, 0
            return None
        self.count += 1
        self.seq += 1
        dr_lab = rotvec_from_matrix(R @ self.prev.T) if self.prev is not None else np.zeros(3)
        self.prev = R
        r_lab = rotvec_from_matrix(R)
        dr_cam = self.C @ dr_lab
        r_cam = rotvec_from_matrix(self.C @ R)
        # FicTrac's path integration (its Trackball::updatePath), from the lab-frame delta
        velx, vely = float(dr_lab[1]), float(-dr_lab[0])
        step = math.hypot(velx, vely)
        direction = math.atan2(vely, velx) % (2 * math.pi)
        self.intx += velx
        self.inty += vely
        self.heading = (self.heading - float(dr_lab[2])) % (2 * math.pi)
        dh = (self.heading - self.prev_heading + math.pi) % (2 * math.pi) - math.pi
        if step > 0:
            ang = math.atan2(vely, velx) + self.prev_heading + dh / 8.0
            for _ in range(4):
                self.posx += step / 4 * math.cos(ang)
                self.posy += step / 4 * math.sin(ang)
                ang += dh / 4
        self.prev_heading = self.heading
        t_ms = record["t_capture_s"] * 1e3
        dt_ms = 0.0 if self.t_prev_ms is None or self.seq == 1 else t_ms - self.t_prev_ms
        self.t_prev_ms = t_ms
        wall = record["t_capture_s"] + self.wall_offset
        lt = time.localtime(wall)
        midnight_ms = ((lt.tm_hour * 60 + lt.tm_min) * 60 + lt.tm_sec + (wall % 1.0)) * 1e3
        err = record["residual_px"] if record["residual_px"] is not None else 0.0
        return [
            self.count,
            *dr_cam.tolist(),
            err,
            *dr_lab.tolist(),
            *r_cam.tolist(),
            *r_lab.tolist(),
            self.posx,
            self.posy,
            self.heading,
            direction,
            step,
            self.intx,
            self.inty,
            t_ms,
            self.seq,
            dt_ms,
            midnight_ms,
        ]

    def _payload(self, record: Record) -> bytes | None:
        vals = self.fields(record)
        if vals is None:
            return None
        return ("FT, " + ", ".join(str(v) if isinstance(v, int) else f"{v:.14g}" for v in vals) + "\n").encode()


# --------------------------------------------------------------------------- the output file

_TEXT_COLUMNS = ("clock",)  # besides the poses CSV's own (gridvision.io.results.TEXT_COLUMNS)
_INT_COLUMNS = ("frame", "dropped", "unpaired")


class FileStream(Stream):
    """The run's poses file: ``recover``'s poses-CSV columns (docs/schema.md; ``t_s`` is the
    capture time since the run's start) plus :data:`LIVE_COLUMNS`, CSV or Parquet (by the
    extension ``.parquet``).  Rows go to ``FILE.partial`` from a writer thread (formatted in
    small batches so that it holds the GIL briefly), flushed at least every ``flush_s``;
    :meth:`close` writes the rest, syncs and renames it to FILE (readers see no FILE or the
    whole one)."""

    def __init__(self, path: str | Path, rig: Rig, t0_s: float, flush_s: float = 0.5):
        super().__init__()
        from ..encoder.batch import pose_columns

        self.path = Path(path)
        self.url = str(self.path)
        self.rig, self.t0_s, self.flush_s = rig, float(t0_s), float(flush_s)
        self.columns = [*pose_columns(rig), *LIVE_COLUMNS]
        self.parquet = self.path.suffix.lower() in (".parquet", ".pq")
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._items: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._closing = False
        self.rows = 0
        self.flushes = 0
        self._error: BaseException | None = None
        if self.parquet:
            import pyarrow as pa
            import pyarrow.parquet as pq

            from ..io.results import TEXT_COLUMNS

            def typ(c):
                if c in _TEXT_COLUMNS or c in TEXT_COLUMNS or c.startswith(("window_", "element_")):
                    return pa.string()
                if c in _INT_COLUMNS or c.startswith(("points_", "nodes_")):
                    return pa.int64()
                return pa.float64()

            self._schema = pa.schema([(c, typ(c)) for c in self.columns])
            self._pq = pq.ParquetWriter(str(self.partial), self._schema)
            self._fh = None
        else:
            import csv

            self._fh = open(self.partial, "w", newline="")
            self._csv = csv.writer(self._fh, lineterminator="\n")
            self._csv.writerow(self.columns)
            self._fh.flush()
        self._thread = threading.Thread(target=self._run, name="gridvision-live-out", daemon=True)
        self._thread.start()

    def send(self, record: Record) -> None:
        """Queue the record's row for the writer thread (never waits)."""
        self._items.append(record.live)  # deque.append is atomic: no lock on the hot path
        self.sent += 1

    def _format(self, batch: list) -> list:
        import numpy as np

        from .. import io as gio
        from ..encoder.batch import pose_row

        Rs = [le.estimate.R_stator_from_rotor for le in batch if le.estimate.R_stator_from_rotor is not None]
        poses = iter(gio.truth_rows(np.zeros(len(Rs)), np.array(Rs)) if Rs else ())
        rows = []
        for le in batch:
            e = le.estimate
            pose = next(poses) if e.R_stator_from_rotor is not None else None
            row = pose_row(self.rig, int(le.frame), le.t_capture_s - self.t0_s, e, pose)
            row.update(
                t_capture_s=f"{le.t_capture_s:.9f}",
                t_sent_s=f"{le.t_sent_s:.9f}",
                latency_ms=f"{le.latency_s * 1e3:.4f}",
                dropped=le.dropped,
                unpaired=le.unpaired,
                clock=le.clock,
            )
            rows.append(row)
        return rows

    def _write(self, rows: list) -> None:
        if not rows:
            return
        if self.parquet:
            import pyarrow as pa

            cols = {}
            for c in self.columns:
                t = self._schema.field(c).type
                vals = [r.get(c, "") for r in rows]
                if t == pa.string():
                    cols[c] = [str(v) for v in vals]
                elif t == pa.int64():
                    cols[c] = [None if v == "" else int(v) for v in vals]
                else:
                    cols[c] = [None if v == "" else float(v) for v in vals]
            self._pq.write_table(pa.table(cols, schema=self._schema))
        else:
            w = self._csv
            for r in rows:
                w.writerow([r.get(c, "") for c in self.columns])
        self.rows += len(rows)

    def _flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()
        self.flushes += 1

    def _run(self) -> None:
        last_flush = time.monotonic()
        pending: list = []
        try:
            while True:
                closing = self._closing
                while self._items and len(pending) < 4096:
                    pending.append(self._items.popleft())
                rows = []
                for i in range(0, len(pending), 32):
                    rows += self._format(pending[i : i + 32])
                    time.sleep(0)  # give the GIL back between small batches
                pending.clear()
                now = time.monotonic()
                if rows and (self.parquet and (now - last_flush >= self.flush_s or closing)):
                    self._write(rows)  # a row group per flush
                elif rows:
                    self._write(rows)
                if now - last_flush >= self.flush_s or closing:
                    self._flush()
                    last_flush = now
                if closing and not self._items:
                    return
                time.sleep(min(0.1, self.flush_s / 4))
        except BaseException as exc:  # reported at close
            self._error = exc

    def close(self) -> None:
        """Write the rest, sync and rename FILE.partial to FILE; an OSError names the file when writing failed."""
        self._closing = True
        self._thread.join()
        if self._error is not None:
            raise OSError(f"{self.path}: writing failed ({self._error})")
        if self.parquet:
            self._pq.close()
        else:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
        from ..core.resources import file_mode

        os.chmod(self.partial, file_mode())
        os.replace(self.partial, self.path)

    def abort(self) -> None:
        """End a run that failed: write what was sent, but leave it as ``FILE.partial`` (FILE is
        only ever a complete run's)."""
        self._closing = True
        self._thread.join()
        if self.parquet:
            self._pq.close()
        else:
            self._fh.close()
        self.aborted = True

    def summary(self) -> str:
        """One line: the file written and its rows."""
        if getattr(self, "aborted", False):
            return f"left {self.partial}: {self.rows} rows (the run failed)"
        return f"wrote {self.path}: {self.rows} rows"


def open_stream(url: str, rig: Rig) -> Stream:
    """The stream a URL names (module docstring); a bad URL is a ValueError naming it, a port in
    use or an unknown device an OSError naming it."""
    if url.startswith("udp://"):
        return UdpStream(url)
    if url.startswith("zmq+tcp://"):
        return ZmqStream(url)
    if url.startswith("lsl:"):
        return LslStream(url[4:], url)
    if url.startswith("serial:"):
        return SerialStream(url)
    if url.startswith("fictrac+udp://"):
        return FicTracStream(url, rig)
    raise ValueError(
        f"stream {url!r}: expected udp://HOST:PORT, zmq+tcp://HOST:PORT, lsl:NAME, "
        f"serial:DEVICE@BAUD or fictrac+udp://HOST:PORT"
    )
