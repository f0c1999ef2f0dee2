"""``ambiguous`` as a promise (issue 19): the symmetry set a row names, its members, the error
modulo it, and the evidence an ambiguous frame needs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gridvision.encoder import judge
from gridvision.encoder.symmetry import error_modulo_deg, members, parse_label, symmetry_label
from gridvision.rig import preset

RIG = preset("patent-dual")
Q = RIG.cameras[0].q_stator


def _R(seed=3):
    return Rotation.random(random_state=seed).as_matrix()


def test_labels_name_the_set_from_the_reason():
    g = RIG.grid
    assert symmetry_label("plain grid acquired without a start: spin known modulo 5 deg", 5.0, g) == "spin:5"
    why = "another alpha index fits nearly as well (residual 0.1 vs 0.1 px)"
    assert symmetry_label(why, 5.0, g) == "alpha:1,spin:5"
    assert symmetry_label("the rated speed and acceleration allow a one-cell jump", 0.0, g, 3) == "alpha:3,spin:5"
    assert parse_label("alpha:2,spin:5") == {"spin": 5.0, "alpha": 2, "side": False}
    assert parse_label("side")["side"] and parse_label("") == {"spin": None, "alpha": 0, "side": False}
    for bad in ("spin:0", "alpha:-1", "beta:3", "spin:x"):
        with pytest.raises(ValueError, match="is not spin:S"):
            parse_label(bad)


def test_error_modulo_the_set_round_trips():
    """A pose turned by a member of the set is 0 deg off modulo it, and as far off as the turn
    (independent computation: scipy's angle) without it."""
    R = _R()
    spin = Rotation.from_rotvec([math.radians(15.0), 0, 0]).as_matrix()  # 3 spin cells
    truth = R @ spin
    assert error_modulo_deg(R, truth, "spin:5", RIG.grid, Q) == pytest.approx(0.0, abs=1e-6)
    assert error_modulo_deg(R, truth, "", RIG.grid, Q) == pytest.approx(15.0, abs=1e-9)
    # one alpha cell along the meridian through the view, with the same spin
    q = (R @ spin).T @ Q
    axis = np.cross([1.0, 0, 0], q)
    axis /= np.linalg.norm(axis)
    truth2 = R @ spin @ Rotation.from_rotvec(-math.radians(5.0) * axis).as_matrix()
    assert error_modulo_deg(R, truth2, "spin:5", RIG.grid, Q) > 4.0
    assert error_modulo_deg(R, truth2, "alpha:1,spin:5", RIG.grid, Q) == pytest.approx(0.0, abs=1e-6)
    # two cells need alpha:2
    truth3 = R @ spin @ Rotation.from_rotvec(math.radians(10.0) * axis).as_matrix()
    assert error_modulo_deg(R, truth3, "alpha:1,spin:5", RIG.grid, Q) > 4.0
    assert error_modulo_deg(R, truth3, "alpha:2,spin:5", RIG.grid, Q) == pytest.approx(0.0, abs=1e-6)
    assert len(members(R, "alpha:2,spin:5", RIG.grid, Q)) == 72 * 5
    assert len(members(R, "side", RIG.grid, Q)) == 3


def test_an_ambiguous_frame_needs_the_evidence_of_an_ok_one():
    th = judge.Thresholds()
    # issue 19: 29 line points and 0 nodes came back ambiguous, 60 deg off modulo the spin
    why = judge.ambiguous_evidence_fault({"Q1": 29}, {"Q1": 0}, 0.02, th)
    assert "29 line points, 0 nodes" in why
    assert judge.ambiguous_evidence_fault({"Q1": 40, "Q2": 40}, {"Q1": 3, "Q2": 3}, 0.02, th) == ""
    assert "scatter" in judge.ambiguous_evidence_fault({"Q1": 40, "Q2": 40}, {"Q1": 3, "Q2": 3}, float("nan"), th)
    assert judge.ambiguous_evidence_fault({"Q1": 20}, {"Q1": 9}, 0.02, th) != ""
