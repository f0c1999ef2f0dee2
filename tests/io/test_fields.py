"""Interlaced video (issue 19, part 3): fields split from stored frames, their numbers, times and
rows, through the rig key and a recording on disk (:mod:`gridvision.io.fields`)."""

import dataclasses

import numpy as np
import pytest

from gridvision import io as gio
from gridvision.io.fields import field_numbers, row_offset, split_field, with_interlaced
from gridvision.io.sources import iter_frames, open_frames
from gridvision.rig import Window, load_rig, preset, rig_to_toml
from gridvision.rig.spec import rig_from_mapping


def _reference_field(img: np.ndarray, row0: int, offset: int) -> np.ndarray:
    """The field of sensor-row parity ``offset``, written as a plain loop over the rows: a field
    row as it is, a row between two field rows their mean, an edge row its one neighbour."""
    h = img.shape[0]
    out = np.zeros(img.shape)
    for r in range(h):
        if (row0 + r) % 2 == offset:
            out[r] = img[r]
        elif 0 < r < h - 1:
            out[r] = (float(1) * img[r - 1] + img[r + 1]) / 2.0
        elif r == 0:
            out[r] = img[1]
        else:
            out[r] = img[h - 2]
    return out


@pytest.mark.parametrize("row0", [0, 1, 41])
@pytest.mark.parametrize("rows", [9, 10])
@pytest.mark.parametrize("offset", [0, 1])
def test_split_field_against_a_plain_loop(row0, rows, offset):
    rng = np.random.default_rng(row0 * 100 + rows * 10 + offset)
    img = rng.integers(0, 256, (rows, 7), dtype=np.uint8)
    w = Window(row0, row0 + rows - 1, 3, 9)
    got = split_field(img, w, offset)
    assert got.dtype == np.float32 and got.shape == img.shape
    assert np.array_equal(got, _reference_field(img, row0, offset).astype(np.float32))
    # field row i of the field (the i-th sensor row of parity offset in the window) sits on
    # sensor row 2 i + offset: exactly the stored row there
    for sensor_row in range(row0, row0 + rows):
        if sensor_row % 2 == offset:
            assert np.array_equal(got[sensor_row - row0], img[sensor_row - row0])
    # nothing of the other field survives: changing it changes only the rows between
    other = img.copy()
    other[[(r - row0) for r in range(row0, row0 + rows) if r % 2 != offset]] = 0
    kept = [(r - row0) for r in range(row0, row0 + rows) if r % 2 == offset]
    assert np.array_equal(split_field(other, w, offset)[kept], got[kept])
    g2 = split_field(other, w, offset)
    between = [k for k in range(1, rows - 1) if k not in kept]
    assert np.array_equal(g2[between], got[between])  # means of field rows only


def test_split_field_refuses_what_it_cannot_split():
    with pytest.raises(ValueError, match="row offset"):
        split_field(np.zeros((4, 4), np.uint8), Window(0, 3, 0, 3), 2)
    with pytest.raises(ValueError, match="2-D"):
        split_field(np.zeros((4, 4, 3), np.uint8), Window(0, 3, 0, 3), 0)


def test_field_numbers_times_and_offsets():
    # three frames at 30 fps, even rows first: fields 0..5, the second 1/60 s after the first
    nums, src, off, t = field_numbers(np.array([0, 1, 2]), np.array([0.0, 1 / 30, 2 / 30]), "even-first")
    assert nums.tolist() == [0, 1, 2, 3, 4, 5] and src.tolist() == [0, 0, 1, 1, 2, 2]
    assert off.tolist() == [0, 1, 0, 1, 0, 1]
    assert np.allclose(t, [0, 1 / 60, 1 / 30, 1 / 30 + 1 / 60, 2 / 30, 2 / 30 + 1 / 60], atol=1e-15)
    # odd rows first, a stated field interval
    _, _, off, t = field_numbers(np.array([5]), np.array([1.0]), "odd-first", 0.0125)
    assert off.tolist() == [1, 0] and t.tolist() == [1.0, 1.0125]
    # one frame, no interval stated: RS-170's field interval
    _, _, _, t = field_numbers(np.array([0]), np.array([0.0]), "even-first")
    assert t[1] == pytest.approx(1 / 59.94)
    assert row_offset("even-first", 1) == 1 and row_offset("odd-first", 0) == 1
    with pytest.raises(ValueError, match="no fields"):
        row_offset("none", 0)


def test_rig_key_round_trips_and_is_refused_when_the_sensors_differ():
    rig = with_interlaced(preset("patent-dual"), "odd-first", 0.02)
    back = rig_from_mapping(__import__("tomllib").loads(rig_to_toml(rig)), "round trip")
    assert [s.interlaced for s in back.sensors] == ["odd-first", "odd-first"]
    assert [s.field_interval_s for s in back.sensors] == [0.02, 0.02]
    mixed = (rig.sensors[0], dataclasses.replace(rig.sensors[1], interlaced="none"))
    with pytest.raises(ValueError, match="differ in interlaced"):
        dataclasses.replace(rig, sensors=mixed)
    text = rig_to_toml(preset("patent-dual")).replace('interlaced = "none"', 'interlaced = "yes"', 1)
    with pytest.raises(Exception, match="interlaced"):
        rig_from_mapping(__import__("tomllib").loads(text), "bad key")
    assert preset("patent-dual").sensors[0].interlaced == "none"
    with pytest.raises(ValueError, match="interlaced 'both'"):
        with_interlaced(rig, "both")


def _recording(tmp_path, rig, n=3, truth_rows=None):
    """n stored frames of every sensor, frame f's pixel (r, c) = 100 f + r (rows tell their
    frame and row); truth.csv with ``truth_rows`` rows (None: none)."""
    root = tmp_path / "rec"
    for cam in rig.cameras:
        (root / cam.name).mkdir(parents=True)
        for f in range(n):
            img = (100 * f + np.arange(cam.height_px)[:, None] + np.zeros((1, cam.width_px))).astype(np.uint16)
            gio.write_frame(gio.frame_path(root, cam.name, f), np.minimum(img, 255).astype(np.uint8))
    if truth_rows:
        t = np.arange(truth_rows) * 0.01
        R = np.repeat(np.eye(3)[None], truth_rows, 0)
        gio.write_truth(root / "truth.csv", t, R)
    return root


def test_a_recording_is_split_into_fields_with_their_own_time_and_rows(tmp_path):
    rig = preset("patent-single")
    root = _recording(tmp_path, rig, n=2)
    # without the key: one row per stored frame
    fs = open_frames(root, rig, fps=40.0)
    assert fs.frames.tolist() == [0, 1] and fs.source_frames is None
    # with it (even rows first): two fields per frame, 12.5 ms apart at 40 fps
    ri = with_interlaced(rig, "even-first")
    fs = open_frames(root, ri, fps=40.0)
    assert fs.frames.tolist() == [0, 1, 2, 3]
    assert fs.source_frames.tolist() == [0, 0, 1, 1] and fs.row_offsets.tolist() == [0, 1, 0, 1]
    assert np.allclose(fs.t_s, [0.0, 0.0125, 0.025, 0.0375], atol=1e-12)
    assert fs.truth_R is None and any("split into 4 fields" in n for n in fs.notes)
    got = list(iter_frames(ri, fs))
    assert [fr.index for fr in got] == [0, 1, 2, 3]
    h = rig.cameras[0].height_px
    for fr, f, off in zip(got, [0, 0, 1, 1], [0, 1, 0, 1]):
        img, win = fr.images["Q1"]
        assert win == Window.full(rig.cameras[0].width_px, h)
        col = img[:, 0]
        # field rows on their sensor rows 2 i + off with the stored values; the rows between
        # them the mean of the two (the stored frame's rows are 100 f + r, so the mean is the row)
        stored = np.minimum(100 * f + np.arange(h), 255)
        assert np.array_equal(col[off::2], stored[off::2])
        inner = np.arange(1 - off, h, 2)
        inner = inner[(inner > 0) & (inner < h - 1)]
        assert np.allclose(col[inner], (stored[inner - 1] + stored[inner + 1]) / 2.0)


def test_the_fields_truth_comes_from_truth_csv_when_it_has_every_field(tmp_path):
    rig = with_interlaced(preset("patent-single"), "odd-first", 0.004)
    root = _recording(tmp_path, rig, n=2, truth_rows=4)
    fs = open_frames(root, rig)
    assert fs.truth_R is not None and len(fs.truth_R) == 4
    assert np.allclose(fs.t_s, [0.0, 0.01, 0.02, 0.03])  # the truth's own times
    assert fs.row_offsets.tolist() == [1, 0, 1, 0]
    # a truth of the stored frames only: times from it plus the field interval, no truth per field
    root2 = _recording(tmp_path / "b", rig, n=2, truth_rows=2)
    fs2 = open_frames(root2, rig)
    assert fs2.truth_R is None and np.allclose(fs2.t_s, [0.0, 0.004, 0.01, 0.014])
    assert any("no row for every field number" in n for n in fs2.notes)


def test_load_rig_reads_the_key(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text(rig_to_toml(with_interlaced(preset("patent-dual"), "even-first")))
    assert load_rig(p).sensors[1].interlaced == "even-first"
