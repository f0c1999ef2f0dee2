"""``recover --interlaced`` (issue 19, part 3) on an interlaced recording written to disk: the
option splits the frames into fields as the rig key does, and without either the combed frames
are not ok.  Errors against the truth are scipy's."""

import csv

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.cli import main
from gridvision.tools import hostile


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """The hostile corpus's interlaced-fields case (8 frames, truth per field) on disk."""
    case = next(c for c in hostile.corpus(quick=True, classes=["interlaced"]) if c.name == "interlaced-fields")
    return case, hostile.write_case(case, tmp_path_factory.mktemp("il") / "rec")


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_the_option_splits_fields_as_the_rig_key_does(recording, tmp_path, capsys):
    case, d = recording
    base = ["recover", str(d), "--init", "truth", "--no-progress"]
    # rig.toml has no key: the option sets it
    assert (
        main([*base, "--rig", str(d / "rig.toml"), "--interlaced", "even-first", "--out", str(tmp_path / "o.csv")]) == 0
    )
    assert "split into 16 fields" in capsys.readouterr().err
    rows = _rows(tmp_path / "o.csv")
    assert [int(r["frame"]) for r in rows] == list(range(16))
    assert np.allclose([float(r["t_s"]) for r in rows], case.t_s, atol=1e-9)
    for r in rows:
        assert r["status"] == "ok", r["reason"]
        q = Rotation.from_quat([float(r[k]) for k in ("qx", "qy", "qz", "qw")])
        err = np.rad2deg((q * Rotation.from_matrix(case.truth_R[int(r["frame"])]).inv()).magnitude())
        assert err <= float(r["protection_deg"])
    # the rig key gives the same rows, byte for byte
    assert main([*base, "--rig", str(d / "recover-rig.toml"), "--out", str(tmp_path / "k.csv")]) == 0
    assert (tmp_path / "k.csv").read_bytes() == (tmp_path / "o.csv").read_bytes()
    # --interlaced none overrides the key: one row per stored frame, each combed, none ok (exit 3)
    capsys.readouterr()
    out = tmp_path / "n.csv"
    code = main(
        ["recover", str(d), "--rig", str(d / "recover-rig.toml"), "--interlaced", "none", "--no-progress"]
        + ["--init", ",".join(f"{x:.12g}" for x in _quat(case.truth_R[0])), "--start-at-rest", "--out", str(out)]
    )
    assert code == 3
    rows = _rows(out)
    assert len(rows) == 8 and all(r["status"] != "ok" for r in rows)
    assert rows[0]["reason"].startswith("combing: the frame looks interlaced")
    # --interlaced progressive: the rig file vouches for one exposure per frame; the frames are
    # not split and not tested for combing: no reason names it (here the fields' disagreement
    # still fails the residual test on most frames; a declaration is the user's to get right)
    prog = tmp_path / "p.csv"
    main(
        ["recover", str(d), "--rig", str(d / "recover-rig.toml"), "--interlaced", "progressive", "--no-progress"]
        + ["--init", ",".join(f"{x:.12g}" for x in _quat(case.truth_R[0])), "--start-at-rest", "--out", str(prog)]
    )
    rows = _rows(prog)
    assert len(rows) == 8 and not any("combing" in r["reason"] for r in rows)


def _quat(R):
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)


def test_a_bad_choice_is_refused(recording, tmp_path, capsys):
    _, d = recording
    with pytest.raises(SystemExit) as exc:
        main(["recover", str(d), "--rig", str(d / "rig.toml"), "--interlaced", "yes", "--out", str(tmp_path / "x.csv")])
    assert exc.value.code == 2 and "--interlaced" in capsys.readouterr().err
