"""Files: truth round trip, frames, atomic staging."""

import json
import os

import numpy as np
import pytest

from gridvision.core import conventions as cv
from gridvision.core import resources as _resources
from gridvision.io import files as gio
from gridvision.motion.trajectory import random_cone

from tolerances import CSV_ROUNDTRIP_RAD


def test_truth_roundtrip_and_columns(tmp_path):
    tr = random_cone(50, 45, seed=9)
    gio.write_truth(tmp_path / "truth.csv", tr.t_s, tr.R_stator_from_rotor)
    header = (tmp_path / "truth.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == gio.TRUTH_COLUMNS
    frame, t, R = gio.read_truth(tmp_path / "truth.csv")
    assert np.array_equal(frame, np.arange(50)) and np.allclose(t, tr.t_s)
    assert cv.angle_between_rotations(R, tr.R_stator_from_rotor).max() < CSV_ROUNDTRIP_RAD
    # the angle columns agree with the quaternion (independent reading of the same row)
    import csv

    rows = list(csv.DictReader((tmp_path / "truth.csv").open()))
    ang = np.deg2rad([[float(r[k]) for k in ("A_deg", "Phi_deg", "Theta_deg", "spin_deg")] for r in rows])
    R2 = cv.matrix_from_patent_angles(*ang.T)
    assert cv.angle_between_rotations(R2, R).max() < 1e-7


def test_frames_8_and_16_bit(tmp_path):
    a = np.random.default_rng(0).integers(0, 256, (165, 192), dtype=np.uint8)
    b = np.random.default_rng(0).integers(0, 4096, (165, 192), dtype=np.uint16)
    gio.write_frame(tmp_path / "a.png", a)
    gio.write_frame(tmp_path / "b.png", b)
    assert np.array_equal(gio.read_frame(tmp_path / "a.png", (165, 192)), a)
    assert np.array_equal(gio.read_frame(tmp_path / "b.png"), b)


def test_frame_errors_name_the_path(tmp_path):
    with pytest.raises(gio.FrameError, match="missing"):
        gio.read_frame(tmp_path / "none.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(gio.FrameError, match="junk.png: not a readable image"):
        gio.read_frame(tmp_path / "junk.png")
    gio.write_frame(tmp_path / "small.png", np.zeros((10, 10), np.uint8))
    with pytest.raises(gio.FrameError, match="small.png: expected 192 x 165"):
        gio.read_frame(tmp_path / "small.png", (165, 192))


def test_staged_directory_keeps_old_until_done(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(FileExistsError, match="--force"):
        with gio.staged_directory(out):
            pass
    with pytest.raises(RuntimeError):
        with gio.staged_directory(out, force=True) as tmp:
            (tmp / "new.txt").write_text("new")
            raise RuntimeError("interrupted")
    # the interrupted run changed nothing and left no partial folder behind
    assert (out / "old.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    with gio.staged_directory(out, force=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]


# --------------------------------------------------------------------------- file modes (the user's umask)


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_outputs_follow_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        assert _resources.umask() == mask and os.umask(mask) == mask  # read without changing it
        gio.atomic_write_text(tmp_path / "a.txt", "x")
        with gio.staged_directory(tmp_path / "ds") as tmp:
            (tmp / "Q1").mkdir()
            gio.write_frame(tmp / "Q1" / "000000.png", np.zeros((4, 4), np.uint8))
            gio.atomic_write_text(tmp / "truth.csv", "frame\n")
    finally:
        os.umask(old)
    mode = lambda p: p.stat().st_mode & 0o777  # noqa: E731
    assert mode(tmp_path / "a.txt") == 0o666 & ~mask
    assert mode(tmp_path / "ds") == 0o777 & ~mask and mode(tmp_path / "ds" / "Q1") == 0o777 & ~mask
    assert mode(tmp_path / "ds" / "truth.csv") == 0o666 & ~mask
    assert mode(tmp_path / "ds" / "Q1" / "000000.png") == 0o666 & ~mask


def test_staged_directory_replaces_a_file_only_with_force(tmp_path):
    out = tmp_path / "out"
    out.write_text("a file")
    with pytest.raises(FileExistsError, match="is a file"):
        gio.check_output_dir(out)
    with gio.staged_directory(out, force=True) as tmp:
        (tmp / "x").write_text("new")
    assert (out / "x").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_check_output_file(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(IsADirectoryError, match="is a folder"):
        gio.check_output_file(tmp_path / "d", force=True)
    (tmp_path / "p.csv").write_text("x")
    with pytest.raises(FileExistsError, match="--force"):
        gio.check_output_file(tmp_path / "p.csv")
    gio.check_output_file(tmp_path / "p.csv", force=True)
    gio.check_output_file(tmp_path / "new" / "p.csv")
    with pytest.raises(NotADirectoryError, match="is a file, not a folder"):
        gio.check_output_file(tmp_path / "p.csv" / "q.csv", force=True)


# --------------------------------------------------------------------------- frames of other depths and colour


def test_frames_are_brought_to_the_rigs_bit_depth(tmp_path):
    import cv2

    a = np.random.default_rng(1).integers(0, 256, (20, 30), dtype=np.uint8)
    raw12 = np.random.default_rng(2).integers(0, 4096, (20, 30), dtype=np.uint16)
    cases = {
        "full16.png": (a.astype(np.uint16) * 257, 8, a),  # full-range 16-bit: >> 8
        "msb16.png": (a.astype(np.uint16) << 8, 8, a),  # MSB-aligned: >> 8
        "raw8in16.png": (a.astype(np.uint16), 8, a),  # raw DN that fit: as they are
        "raw12.png": (raw12, 12, raw12),  # gridvision's own 12-bit frames
        "msb12.png": (raw12 << 4, 12, raw12),  # 12-bit data MSB-aligned in 16
        "eight_for_12.png": (a, 12, a.astype(np.uint16) << 4),  # 8-bit frame, 12-bit rig
        "eight.png": (a, 8, a),
    }
    for name, (img, depth, want) in cases.items():
        gio.write_frame(tmp_path / name, img)
        got = gio.read_frame(tmp_path / name, (20, 30), bit_depth=depth)
        assert got.dtype == want.dtype and np.array_equal(got, want), name
    notes = []
    gio.read_frame(tmp_path / "full16.png", bit_depth=8, notes=notes)
    gio.read_frame(tmp_path / "eight.png", bit_depth=8, notes=notes)
    assert notes == [
        f"{tmp_path / 'full16.png'}: 16-bit frame brought to the sensor's 8 bits as value >> 8 "
        f"(MSB-aligned 16-bit data)"
    ]
    # colour frames are converted to grey (BT.601), 3 or 4 channels
    cv2.imwrite(str(tmp_path / "rgb.png"), np.dstack([a] * 3))
    cv2.imwrite(str(tmp_path / "rgba.png"), np.dstack([a, a, a, np.full_like(a, 255)]))
    notes = []
    assert np.array_equal(gio.read_frame(tmp_path / "rgb.png", (20, 30), bit_depth=8, notes=notes), a)
    assert np.array_equal(gio.read_frame(tmp_path / "rgba.png", (20, 30), notes=notes), a)
    assert [n.split(": ", 1)[1] for n in notes] == [
        "colour frame (3 channels) converted to grey",
        "colour frame (4 channels) converted to grey",
    ]
    # channels that show different images (one shifted by a pixel) cannot be made grey
    from gridvision.render import RigRenderer
    from gridvision.rig.spec import preset

    g = RigRenderer(preset("patent-dual")).render(np.eye(3))["Q1"]
    cv2.imwrite(str(tmp_path / "misregistered.png"), np.dstack([g, g, np.roll(g, 1, axis=1)]))
    with pytest.raises(gio.FrameError, match="misregistered.png: colour channels misregistered"):
        gio.read_frame(tmp_path / "misregistered.png")
    cv2.imwrite(str(tmp_path / "balanced.png"), np.dstack([g, (g * 0.8).astype(np.uint8), g // 2 + 20]))
    assert gio.read_frame(tmp_path / "balanced.png").shape == g.shape  # white balance is fine
    (tmp_path / "sub.png").mkdir()
    with pytest.raises(gio.FrameError, match="sub.png: not a file"):
        gio.read_frame(tmp_path / "sub.png")


# --------------------------------------------------------------------------- truth.csv and dataset.json


def _truth_text(n=4):
    tr = random_cone(n, 45, seed=2)
    return gio.csv_text(gio.truth_rows(tr.t_s, tr.R_stator_from_rotor), gio.TRUTH_COLUMNS).splitlines()


def _set(lines, row, col, value):
    cells = lines[row - 1].split(",")
    cells[gio.TRUTH_COLUMNS.index(col)] = value
    lines[row - 1] = ",".join(cells)
    return lines


@pytest.mark.parametrize(
    "edit, msg",
    [
        (lambda L: _set(L, 3, "qw", "nan"), "row 3: quaternion (nan,"),
        (lambda L: _set(L, 4, "qx", "inf"), "row 4: quaternion"),
        (
            lambda L: _set(_set(_set(_set(L, 2, "qw", "0"), 2, "qx", "0"), 2, "qy", "0"), 2, "qz", "0"),
            "row 2: quaternion (0, 0, 0, 0) is zero",
        ),
        (
            lambda L: _set(_set(_set(_set(L, 5, "qw", "2"), 5, "qx", "0"), 5, "qy", "0"), 5, "qz", "0"),
            "row 5: quaternion (2, 0, 0, 0) has norm 2",
        ),
        (lambda L: _set(L, 3, "t_s", "nan"), "row 3: t_s = 'nan' is not finite"),
        (lambda L: _set(L, 4, "t_s", "0"), "row 4: t_s = 0 after"),
        (lambda L: L[:3] + [L[3] + ",extra"] + L[4:], "row 4: 17 fields, the header has 16"),
        (lambda L: L[:2] + [L[2].rsplit(",", 3)[0]] + L[3:], "row 3: 13 fields, the header has 16"),
        (lambda L: _set(L, 2, "frame", "one"), "row 2: invalid literal"),
    ],
)
def test_truth_errors_name_the_row(tmp_path, edit, msg):
    p = tmp_path / "truth.csv"
    p.write_text("\n".join(edit(_truth_text())) + "\n")
    with pytest.raises(ValueError) as exc:
        gio.read_truth(p)
    assert str(exc.value).startswith(f"{p}: ") and msg in str(exc.value), str(exc.value)


def test_truth_quaternions_near_unit_are_normalised(tmp_path):
    lines = _set(_set(_set(_set(_truth_text(), 2, "qw", "1.02"), 2, "qx", "0"), 2, "qy", "0"), 2, "qz", "0")
    (tmp_path / "truth.csv").write_text("\n".join(lines) + "\n")
    _, _, R = gio.read_truth(tmp_path / "truth.csv")
    assert np.allclose(R[0], np.eye(3))
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ValueError, match="bin.csv: not a text truth file"):
        gio.read_truth(tmp_path / "bin.csv")


def test_dataset_json_errors_name_the_file_and_key(tmp_path):
    good = {
        "format": gio.DATASET_FORMAT,
        "frames": 3,
        "frame_rate_hz": 30.0,
        "sensors": [{"name": "Q1", "width_px": 192, "height_px": 165, "window": "0-164:0-191"}],
    }
    for meta, msg in [
        ("{", "not valid JSON"),
        ("[]", "expected a JSON object, got list"),
        ({**good, "format": "other/1"}, "unknown format 'other/1'"),
        ({**good, "frames": -1}, "frames: expected a whole number >= 0, got -1"),
        ({**good, "frames": True}, "frames: expected a whole number"),
        ({**good, "frame_rate_hz": 0}, "frame_rate_hz: expected a number > 0 or null"),
        ({**good, "frame_rate_hz": "30"}, "frame_rate_hz: expected a number > 0 or null"),
        ('{"format": "gridvision-dataset/1", "frame_rate_hz": Infinity}', "Infinity is not a valid JSON value"),
        ({**good, "sensors": {"Q1": {}}}, "sensors: expected a list"),
        ({**good, "sensors": ["Q1"]}, "sensors[0]: expected an object"),
        ({**good, "sensors": [{"window": "0-1:0-1"}]}, "sensors[0].name: expected a string"),
        ({**good, "sensors": [{"name": "Q1", "width_px": 0}]}, "sensors[0].width_px: expected a whole number > 0"),
        ({**good, "sensors": [{"name": "Q1", "window": "1-2"}]}, "sensors[0].window: window '1-2'"),
    ]:
        (tmp_path / "dataset.json").write_text(meta if isinstance(meta, str) else json.dumps(meta))
        with pytest.raises(ValueError) as exc:
            gio.read_dataset_meta(tmp_path)
        assert str(exc.value).startswith(f"{tmp_path / 'dataset.json'}: ") and msg in str(exc.value), str(exc.value)
    (tmp_path / "dataset.json").write_bytes(b"\x00\xff")
    with pytest.raises(ValueError, match="not a text dataset.json"):
        gio.read_dataset_meta(tmp_path)
    # a sensor without a window is accepted (it stands for the full frame)
    (tmp_path / "dataset.json").write_text(json.dumps({**good, "sensors": [{"name": "Q1"}]}))
    assert gio.read_dataset_meta(tmp_path)["sensors"] == [{"name": "Q1"}]


# --------------------------------------------------------------------------- bit depths up to 16, colour cameras


@pytest.mark.parametrize("depth", [9, 10, 12, 14, 16])
def test_bit_depths_up_to_16(tmp_path, depth):
    rng = np.random.default_rng(depth)
    raw = rng.integers(0, 1 << depth, (12, 17), dtype=np.uint16)
    raw[0, 0] = (1 << depth) - 1  # full scale present
    a8 = rng.integers(0, 256, (12, 17), dtype=np.uint8)
    gio.write_frame(tmp_path / "raw.png", raw)
    gio.write_frame(tmp_path / "msb.tif", raw << (16 - depth))  # a camera's MSB-aligned 16-bit file
    gio.write_frame(tmp_path / "eight.png", a8)
    assert np.array_equal(gio.read_frame(tmp_path / "raw.png", bit_depth=depth), raw)
    assert np.array_equal(gio.read_frame(tmp_path / "msb.tif", bit_depth=depth), raw)
    got = gio.read_frame(tmp_path / "eight.png", bit_depth=depth)
    assert got.dtype == np.uint16 and np.array_equal(got, a8.astype(np.uint16) * (1 << (depth - 8)))
    with pytest.raises(ValueError, match="from 8 to 16"):
        gio.to_bit_depth(raw, 17)
    with pytest.raises(ValueError, match="from 8 to 16"):
        gio.to_bit_depth(raw, 7)


def test_a_16_bit_rig_reads_16_bit_files_as_they_are(tmp_path):
    full = np.random.default_rng(3).integers(0, 65536, (9, 11), dtype=np.uint16)
    gio.write_frame(tmp_path / "f.png", full)
    notes = []
    assert np.array_equal(gio.read_frame(tmp_path / "f.png", bit_depth=16, notes=notes), full) and notes == []


def _bayer_colour(g, rng):
    """A colour camera's view of a grey grid: an RGGB mosaic of the grey image with per-channel
    gain (white balance) and independent photosite noise, demosaiced by OpenCV (bilinear)."""
    import cv2

    gain = {0: 0.55, 1: 1.0, 2: 0.8}  # R, G, B sensitivities
    h, w = g.shape
    mosaic = np.empty((h, w))
    chan = np.empty((h, w), int)
    chan[0::2, 0::2], chan[0::2, 1::2], chan[1::2, 0::2], chan[1::2, 1::2] = 0, 1, 1, 2
    for c, k in gain.items():
        mosaic[chan == c] = g[chan == c] * k
    mosaic = np.clip(mosaic + rng.normal(0, 3.0, (h, w)), 0, 255).astype(np.uint8)
    return cv2.cvtColor(mosaic, cv2.COLOR_BayerRG2BGR)


def test_colour_cameras_are_accepted_and_misregistered_channels_refused(tmp_path):
    """A demosaiced colour camera's channels differ by colour, noise and interpolation: accepted;
    one channel shifted by a pixel (any direction) is refused, naming the shift."""
    from gridvision.render import RigRenderer
    from gridvision.rig.spec import preset

    rng = np.random.default_rng(5)
    g = RigRenderer(preset("patent-dual")).render(np.eye(3))["Q1"]
    bgr = _bayer_colour(g.astype(float), rng)
    out = gio.frame_from_array(bgr, "bayer")
    assert out.shape == g.shape and np.abs(out.astype(float) - g.astype(float) * 0.8).mean() < 20
    # a dark, noisy frame (low contrast: every correlation small) is still accepted
    dark = _bayer_colour(g.astype(float) * 0.1, rng)
    gio.frame_from_array(dark, "dark")
    for dy, dx in [(0, 1), (1, 0), (-1, -1), (0, -2)]:
        shifted = bgr.copy()
        shifted[..., 2] = np.roll(bgr[..., 2], (dy, dx), axis=(0, 1))
        with pytest.raises(gio.FrameError, match="shifted: colour channels misregistered"):
            gio.frame_from_array(shifted, "shifted")
    # RGB order (tifffile) is converted with the weights in that order: a pure-red frame
    red = np.zeros((8, 8, 3), np.uint8)
    red[..., 0] = 200
    assert int(gio.frame_from_array(red, "r", order="rgb")[0, 0]) == round(0.299 * 200)
    assert int(gio.frame_from_array(red, "b", order="bgr")[0, 0]) == round(0.114 * 200)


# --------------------------------------------------------------------------- timestamps


def test_timestamps_csv(tmp_path):
    p = tmp_path / "ts.csv"
    p.write_text("t_s,frame,exposure\n0.5,3,x\n0.1,1,y\n0.3,2,z\n")
    frame, t = gio.read_timestamps(p)  # columns by header, sorted by frame, extra columns ignored
    assert frame.tolist() == [1, 2, 3] and t.tolist() == [0.1, 0.3, 0.5]


@pytest.mark.parametrize(
    "text, msg",
    [
        ("frame,time\n0,0\n", "missing column 't_s'"),
        ("frame,t_s\n", "no rows"),
        ("frame,t_s\n0,0\n1,nan\n", "row 3: t_s = 'nan' is not finite"),
        ("frame,t_s\n0,0\n1,inf\n", "row 3: t_s = 'inf' is not finite"),
        ("frame,t_s\n0,0\n1,abc\n", "row 3: t_s = 'abc' is not a number"),
        ("frame,t_s\n0,0\nx,1\n", "row 3: frame = 'x' is not a whole number"),
        ("frame,t_s\n0,0\n-1,1\n", "row 3: frame = -1 is negative"),
        ("frame,t_s\n0,0\n1,1\n0,2\n", "row 4: frame 0 again (first on row 2)"),
        ("frame,t_s\n0,0\n1,0.2\n2,0.1\n", "row 4: frame 2 at t_s = 0.1, not after frame 1"),
        ("frame,t_s\n0,0\n1,1,9\n", "row 3: 3 fields, the header has 2"),
        ("frame,t_s\n0,0\n1\n", "row 3: 1 fields, the header has 2"),
    ],
)
def test_timestamps_errors_name_the_file_and_row(tmp_path, text, msg):
    p = tmp_path / "ts.csv"
    p.write_text(text)
    with pytest.raises(ValueError) as exc:
        gio.read_timestamps(p)
    assert str(exc.value).startswith(f"{p}: ") and msg in str(exc.value), str(exc.value)


# --------------------------------------------------------------------------- frame numbers in file names


def test_frame_numbers_from_names():
    from gridvision.io.sources import frame_numbers

    # the run that changes, wherever it is; sorted numerically, not by text
    names = [f"img-{k}_cam0.tif" for k in (9, 10, 11, 100)]
    nums, pattern, skipped, note = frame_numbers(names, "d")
    assert nums == {"img-9_cam0.tif": 9, "img-10_cam0.tif": 10, "img-11_cam0.tif": 11, "img-100_cam0.tif": 100}
    assert pattern.format(12) == "img-12_cam0.tif" and note == "" and skipped == []
    nums, pattern, _, _ = frame_numbers(["frame_0001.png", "frame_0002.png", "notes.png"], "d")
    assert nums == {"frame_0001.png": 1, "frame_0002.png": 2} and pattern.format(7) == "frame_0007.png"
    assert frame_numbers(["frame_0001.png", "notes.png"], "d")[2] == ["notes.png"]
    # one file: its last run; several changing runs: the last one, noted
    assert frame_numbers(["cam2_shot7.png"], "d")[0] == {"cam2_shot7.png": 7}
    nums, _, _, note = frame_numbers(["t100_f1.png", "t133_f2.png", "t167_f3.png"], "d")
    assert sorted(nums.values()) == [1, 2, 3] and "2 runs of digits change" in note
    with pytest.raises(ValueError, match=r"d: frame_01.png and frame_1.png are both frame 1"):
        frame_numbers(["frame_1.png", "frame_2.png", "frame_01.png"], "d")
    with pytest.raises(ValueError, match="2 patterns: frame_1.png .2 files. and calib_1.png"):
        frame_numbers(["frame_1.png", "frame_2.png", "calib_1.png"], "d")
    with pytest.raises(ValueError, match="too large"):
        frame_numbers(["f_99999999999.png"], "d")
