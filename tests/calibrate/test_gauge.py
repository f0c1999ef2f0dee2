"""The stator frame of a calibration with --home (gridvision.calibrate.gauge)."""

from __future__ import annotations

import numpy as np
import pytest

from gridvision.calibrate.gauge import home_turn, turned_stator
from gridvision.core.conventions import angle_between_rotations, exp_so3
from gridvision.render import RigRenderer
from gridvision.rig import Window, preset, with_sensor_noise


def test_a_turned_stator_turns_every_camera_about_the_centre():
    rig = preset("patent-dual-misbuilt")
    C = exp_so3(np.array([0.01, -0.02, 0.015]))
    for a, b in zip(rig.cameras, turned_stator(rig, C).cameras):
        np.testing.assert_allclose(b.R_stator_from_cam, C @ a.R_stator_from_cam, atol=1e-12)
        np.testing.assert_allclose(b.center_stator_mm, C @ a.center_stator_mm, atol=1e-9)
        assert (b.fx_px, b.cx_px) == (a.fx_px, a.cx_px)
    # the images of a turned rig at the turned pose are the rig's own
    R = exp_so3(np.array([0.2, 0.1, -0.3]))
    one, two = RigRenderer(rig).render(R), RigRenderer(turned_stator(rig, C)).render(C @ R)
    for n in one:
        assert np.abs(one[n].astype(int) - two[n].astype(int)).max() <= 1


@pytest.mark.parametrize("home_rotvec", [(0.0, 0.0, 0.0), (0.15, -0.1, 0.2)])
def test_the_home_turn_takes_a_stator_frame_off_by_a_small_turn_back(home_rotvec):
    """A rig whose stator frame is turned 0.002 deg from the truth's: the refined home frame
    measures the turn (the bound here is ~0.0002 deg), and turning by it restores the frame; at
    the rest pose and at a home that is not the identity (where C = R_home R^T differs from
    R^T R_home)."""
    truth = with_sensor_noise(preset("patent-dual"))
    home = exp_so3(np.array(home_rotvec))
    frames = RigRenderer(truth).render(home, frame_index=0)
    full = {n: (img, Window.full(img.shape[1], img.shape[0])) for n, img in frames.items()}
    off = exp_so3(np.radians([0.0, 0.0015, 0.0013]))
    wrong = turned_stator(truth, off)
    C, note = home_turn(wrong, full, home)
    assert C is not None, note
    assert np.degrees(angle_between_rotations(C @ off, np.eye(3))) < 0.0004
    assert note.startswith("stator frame turned ")
    assert float(note.split()[3]) == pytest.approx(np.degrees(angle_between_rotations(off, np.eye(3))), abs=0.0003)
    # the turned rig measures the home frame at the home pose
    C2, _ = home_turn(turned_stator(wrong, C), full, home)
    assert np.degrees(angle_between_rotations(C2, np.eye(3))) < 0.0001
