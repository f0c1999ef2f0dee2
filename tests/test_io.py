"""Files: truth round trip, frames, atomic staging."""

import numpy as np
import pytest

from gridvision import conventions as cv
from gridvision import io as gio
from gridvision.trajectory import random_cone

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
    ang = np.deg2rad([[float(r[k]) for k in ("A_deg", "Phi_deg", "Theta_deg", "spin_deg")]
                      for r in rows])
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
