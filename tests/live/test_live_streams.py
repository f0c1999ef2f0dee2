"""Round trips through every stream, each with its receiver inside the test, decoded
independently of the sending code (json, struct and a bitwise CRC written here)."""

import json
import math
import os
import socket
import struct
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

#: with the tests of tests/live/test_live_replay.py that read the same real-rate run, on one
#: worker, which makes the run once (./run test: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("live-replay-run")


def _records(replay_run):
    from gridvision import live

    out, _, _ = replay_run
    return [live.record_of(le) for le in out]


def _quat_ref(R):
    """(w, x, y, z), w >= 0, by scipy (independent of the stream's own conversion)."""
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def _check_json(msg: dict, le):
    assert msg["frame"] == le.frame and msg["status"] == le.estimate.status
    assert msg["t_capture_s"] == le.t_capture_s and msg["t_sent_s"] == le.t_sent_s
    for k in ("frame", "t_capture_s", "t_sent_s", "status", "qw", "qx", "qy", "qz", "protection_deg"):
        assert k in msg
    if le.estimate.R_stator_from_rotor is not None:
        np.testing.assert_allclose(
            [msg[k] for k in ("qw", "qx", "qy", "qz")], _quat_ref(le.estimate.R_stator_from_rotor), atol=1e-12
        )
        assert msg["protection_deg"] == pytest.approx(le.estimate.protection_deg)
    else:
        assert msg["qw"] is None


def test_udp_round_trip(rig, replay_run):
    from gridvision import live

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    s = live.open_stream(f"udp://127.0.0.1:{rx.getsockname()[1]}", rig)
    recs = _records(replay_run)
    for r in recs:
        s.send(r)
    got = [json.loads(rx.recv(65536)) for _ in recs]
    s.close()
    rx.close()
    assert s.sent == len(recs) and s.dropped == 0
    for msg, r in zip(got, recs):
        _check_json(msg, r.live)


def test_udp_without_receiver_does_not_block(rig, replay_run):
    from gridvision import live

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens there now
    s = live.open_stream(f"udp://127.0.0.1:{port}", rig)
    recs = _records(replay_run) * 20
    t0 = time.perf_counter()
    for r in recs:
        s.send(r)
    dt = time.perf_counter() - t0
    s.close()
    assert s.sent + s.dropped + s.errors == len(recs)
    assert dt / len(recs) < 1e-3  # no send waited for a receiver


def test_zmq_round_trip_and_port_in_use(rig, replay_run):
    import zmq

    from gridvision import live

    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    pub = live.open_stream(f"zmq+tcp://127.0.0.1:{port}", rig)
    with pytest.raises(OSError, match=f"zmq\\+tcp://127.0.0.1:{port}: port in use"):
        live.open_stream(f"zmq+tcp://127.0.0.1:{port}", rig)
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.RCVTIMEO, 2000)
    sub.connect(f"tcp://127.0.0.1:{port}")
    recs = _records(replay_run)
    # a PUB drops what it sends before the subscription arrives: probe (frame -1) until one is received
    probe = live.Record(frame=-1)
    first = None
    for _ in range(200):
        pub.send(probe)
        try:
            first = sub.recv(zmq.NOBLOCK)
            break
        except zmq.Again:
            time.sleep(0.02)
    assert first is not None
    for r in recs:
        pub.send(r)
    got = []
    while len(got) < len(recs):
        msg = json.loads(sub.recv())
        if msg["frame"] != -1:
            got.append(msg)
    assert pub.sent == len(recs) + _ + 1 and pub.dropped == 0
    sub.close(0)
    pub.close()
    for msg, r in zip(got, recs):
        _check_json(msg, r.live)


def test_lsl_round_trip(rig, replay_run):
    try:
        import pylsl
    except (ImportError, RuntimeError, OSError) as exc:  # pragma: no cover - depends on the machine
        pytest.skip(f"pylsl with its native liblsl is not available here ({exc})")
    from gridvision import live

    name = f"gv-test-{os.getpid()}"
    s = live.open_stream(f"lsl:{name}", rig)
    found = pylsl.resolve_byprop("name", name, timeout=5.0)
    assert found, "the outlet was not found on the network"
    inlet = pylsl.StreamInlet(found[0], max_buflen=10)
    inlet.open_stream(timeout=5.0)
    assert found[0].channel_count() == 9 and found[0].type() == "Orientation"
    time.sleep(0.2)
    recs = _records(replay_run)
    for r in recs:
        s.send(r)
    got = []
    t_end = time.monotonic() + 5.0
    while len(got) < len(recs) and time.monotonic() < t_end:
        sample, ts = inlet.pull_sample(timeout=0.5)
        if sample is not None:
            got.append((sample, ts))
    inlet.close_stream()
    s.close()
    assert len(got) == len(recs)
    codes = {"ok": 0, "ambiguous": 1, "lost": 2, "bad-image": 3}
    for (sample, ts), r in zip(got, recs):
        le = r.live
        assert sample[0] == le.frame and sample[3] == codes[le.estimate.status]
        assert ts == pytest.approx(le.t_capture_s, abs=1e-6)  # the sample's LSL time is its capture time
        if le.estimate.R_stator_from_rotor is not None:
            np.testing.assert_allclose(sample[4:8], _quat_ref(le.estimate.R_stator_from_rotor), atol=1e-12)


def _crc16_ccitt_false(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def _decode_serial(buf: bytes) -> dict:
    """The 48-byte record as docs/live.md lays it out, byte by byte."""
    assert len(buf) == 48
    assert buf[0:2] == b"GV" and buf[2] == 1
    assert struct.unpack_from("<H", buf, 46)[0] == _crc16_ccitt_false(buf[:46])
    return {
        "status": buf[3],
        "frame": struct.unpack_from("<I", buf, 4)[0],
        "t_capture_s": struct.unpack_from("<d", buf, 8)[0],
        "t_sent_s": struct.unpack_from("<d", buf, 16)[0],
        "q": struct.unpack_from("<4f", buf, 24),
        "protection_deg": struct.unpack_from("<f", buf, 40)[0],
        "dropped": struct.unpack_from("<H", buf, 44)[0],
    }


def _read_all(fd: int, n: int, timeout: float = 2.0) -> bytes:
    import select

    buf = b""
    t_end = time.monotonic() + timeout
    while len(buf) < n and time.monotonic() < t_end:
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            buf += os.read(fd, 65536)
    return buf


def test_serial_record_on_a_pty(rig, replay_run):
    import tty

    from gridvision import live

    master, slave = os.openpty()
    tty.setraw(master)
    s = live.open_stream(f"serial:{os.ttyname(slave)}@921600", rig)
    recs = _records(replay_run)
    for r in recs:
        s.send(r)
    buf = _read_all(master, 48 * len(recs))
    s.close()
    os.close(master)
    os.close(slave)
    assert len(buf) == 48 * len(recs) and s.timeouts == 0
    codes = {"ok": 0, "ambiguous": 1, "lost": 2, "bad-image": 3}
    for k, r in enumerate(recs):
        d = _decode_serial(buf[48 * k : 48 * (k + 1)])
        le = r.live
        assert d["frame"] == le.frame and d["status"] == codes[le.estimate.status]
        assert d["t_capture_s"] == le.t_capture_s and d["t_sent_s"] == le.t_sent_s
        np.testing.assert_allclose(d["q"], _quat_ref(le.estimate.R_stator_from_rotor), atol=1e-7)  # float32
        assert d["protection_deg"] == pytest.approx(le.estimate.protection_deg, rel=1e-6)


def test_serial_port_that_is_not_read_times_out_and_stays_framed(rig, replay_run):
    import tty

    from gridvision import live

    master, slave = os.openpty()
    tty.setraw(master)
    s = live.open_stream(f"serial:{os.ttyname(slave)}@115200", rig)
    recs = _records(replay_run) * 40  # 2,800 records, 134 kB: far more than a pty holds
    t0 = time.perf_counter()
    for r in recs:
        s.send(r)
    dt = time.perf_counter() - t0
    assert s.timeouts > 0 and s.sent + s.timeouts == len(recs)
    assert dt / len(recs) < 1e-3  # no write waited
    buf = _read_all(master, 48 * s.sent, timeout=1.0)
    # the port took the last record in part: its tail goes out first at the next send
    s.send(recs[0])
    buf += _read_all(master, 48 * (s.sent) - len(buf), timeout=1.0)
    s.close()
    os.close(master)
    os.close(slave)
    # every record that went out went out whole: the stream reads as consecutive valid records
    assert len(buf) == 48 * s.sent
    for k in range(len(buf) // 48):
        _decode_serial(buf[48 * k : 48 * (k + 1)])


def test_serial_unknown_device_and_bad_url(rig):
    from gridvision import live

    with pytest.raises(FileNotFoundError, match="serial:/dev/nonexistent-gv@115200: no device /dev/nonexistent-gv"):
        live.open_stream("serial:/dev/nonexistent-gv@115200", rig)
    with pytest.raises(ValueError, match="expected serial:DEVICE@BAUD"):
        live.open_stream("serial:/dev/ttyS0", rig)
    with pytest.raises(ValueError, match="expected udp://HOST:PORT"):
        live.open_stream("udp://localhost", rig)
    with pytest.raises(ValueError, match="stream 'tcp://x:1': expected udp://"):
        live.open_stream("tcp://x:1", rig)


def test_fictrac_line(rig, replay_run):
    from gridvision import live

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    s = live.open_stream(f"fictrac+udp://127.0.0.1:{rx.getsockname()[1]}", rig)
    recs = [r for r in _records(replay_run) if r.live.estimate.R_stator_from_rotor is not None]
    for r in recs:
        s.send(r)
    lines = [rx.recv(65536).decode() for _ in recs]
    s.close()
    rx.close()
    C = rig.cameras[0].R_stator_from_cam.T
    prev = None
    for k, (line, r) in enumerate(zip(lines, recs)):
        assert line.startswith("FT, ") and line.endswith("\n")
        v = [float(x) for x in line[4:].split(", ")]
        assert len(v) == 25
        R = r.live.estimate.R_stator_from_rotor
        assert v[0] == k + 1 and v[22] == k + 1  # frame and sequence counters
        np.testing.assert_allclose(v[11:14], Rotation.from_matrix(R).as_rotvec(), atol=1e-12)  # abs lab
        np.testing.assert_allclose(v[8:11], Rotation.from_matrix(C @ R).as_rotvec(), atol=1e-12)  # abs cam
        d = Rotation.from_matrix(R @ prev.T).as_rotvec() if prev is not None else np.zeros(3)
        np.testing.assert_allclose(v[5:8], d, atol=1e-12)  # delta lab
        np.testing.assert_allclose(v[1:4], C @ d, atol=1e-12)  # delta cam
        assert v[18] == pytest.approx(math.hypot(d[0], d[1]), abs=1e-12)  # speed
        assert v[21] == pytest.approx(r["t_capture_s"] * 1e3, abs=1e-6)  # timestamp, ms
        prev = R
    # integrated forward/side motion are the sums of FicTrac's velx = d_y and vely = -d_x
    ds = [
        Rotation.from_matrix(b.live.estimate.R_stator_from_rotor @ a.live.estimate.R_stator_from_rotor.T).as_rotvec()
        for a, b in zip(recs, recs[1:])
    ]
    v = [float(x) for x in lines[-1][4:].split(", ")]
    assert v[19] == pytest.approx(sum(d[1] for d in ds), abs=1e-9)
    assert v[20] == pytest.approx(sum(-d[0] for d in ds), abs=1e-9)


def test_out_file_is_flushed_as_the_run_goes_and_renamed_at_the_end(rig, replay_run, tmp_path):
    import csv

    from gridvision import live

    out, stats, _ = replay_run
    fs = live.FileStream(tmp_path / "p.csv", rig, stats.t_start_s, flush_s=0.5)
    for le in out[:30]:
        fs.send(live.record_of(le))
    time.sleep(1.0)
    # within a second the rows are in FILE.partial, readable; FILE itself is not there yet
    assert not (tmp_path / "p.csv").exists()
    assert len(list(csv.DictReader(open(tmp_path / "p.csv.partial")))) == 30
    for le in out[30:]:
        fs.send(live.record_of(le))
    fs.close()
    assert not (tmp_path / "p.csv.partial").exists()
    assert len(list(csv.DictReader(open(tmp_path / "p.csv")))) == len(out)


def test_out_parquet(rig, replay_run, tmp_path):
    import pyarrow.parquet as pq

    from gridvision import live

    out, stats, _ = replay_run
    fs = live.FileStream(tmp_path / "p.parquet", rig, stats.t_start_s)
    for le in out:
        fs.send(live.record_of(le))
    fs.close()
    t = pq.read_table(tmp_path / "p.parquet").to_pydict()
    assert t["frame"] == [le.frame for le in out]
    assert t["status"] == [le.estimate.status for le in out]
    assert t["t_sent_s"] == pytest.approx([le.t_sent_s for le in out], abs=1e-9)
    q = [_quat_ref(le.estimate.R_stator_from_rotor)[0] for le in out]
    assert t["qw"] == pytest.approx(q, abs=1e-11)


def test_udp_records_carry_the_poses_csv_columns_the_user_selects(rig, replay_run):
    """``--fields``: poses-CSV columns added to the JSON record, typed as JSON (numbers, text,
    null), equal to what the estimate holds; an unknown column is refused naming it."""
    from gridvision import live

    out, stats, _ = replay_run
    fields = live.check_fields(rig, ["gamma_deg", "std_x_deg", "points_Q1", "window_Q2", "t_s", "qw", ""])
    assert fields == ("gamma_deg", "std_x_deg", "points_Q1", "window_Q2", "t_s")  # qw is the record's own
    with pytest.raises(ValueError, match=r"--fields 'spin': not a poses-CSV column of the rig patent-dual"):
        live.check_fields(rig, ["spin"])
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    s = live.open_stream(f"udp://127.0.0.1:{rx.getsockname()[1]}", rig)
    recs = [live.record_of(le, fields, rig, stats.t_start_s) for le in out[:20]]
    for r in recs:
        s.send(r)
    got = [json.loads(rx.recv(65536)) for _ in recs]
    s.close()
    rx.close()
    for msg, r in zip(got, recs):
        le, est = r.live, r.live.estimate
        _check_json(msg, le)
        assert list(msg)[-len(fields) :] == list(fields)
        assert msg["t_s"] == pytest.approx(le.t_capture_s - stats.t_start_s, abs=1e-8)
        assert msg["points_Q1"] == est.points.get("Q1", 0) and isinstance(msg["points_Q1"], int)
        assert msg["window_Q2"] == (str(est.windows["Q2"]) if est.windows.get("Q2") else None)
        if est.R_stator_from_rotor is None:
            assert msg["gamma_deg"] is None and msg["std_x_deg"] is None
            continue
        assert msg["std_x_deg"] == pytest.approx(est.std_deg[0], abs=1e-6)
        # gamma: the shaft's (rotor x's) inclination from the rest shaft, stator X (docs/conventions.md)
        shaft = est.R_stator_from_rotor[:, 0]
        assert msg["gamma_deg"] == pytest.approx(math.degrees(math.acos(np.clip(shaft[0], -1, 1))), abs=1e-7)
