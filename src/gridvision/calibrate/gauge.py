"""The stator frame of a calibration with ``--home``, set by the best estimator of the home pose.

With ``home`` the bundle adjustment holds the first frame's pose at the given home pose, so that
the line points of that one frame decide how the whole stator frame is turned (images cannot show
a turn of every camera and every pose together).  Their measurement error -- noise and the line
centres' pixel-phase bias, which adds up at the rest pose, where the lines lie along the pixel
axes -- then stays in every pose recovered with the calibrated rig as one constant rotation
(``docs/guide/calibrating.md``: 0.00023 deg on ``benchmarks/calibration.py``'s recording, about
the shaft).  Here the home frame is measured once more with the calibrated rig (its blur
estimated) and the photometric refinement (:mod:`gridvision.encoder.refine`, the estimator at the
Cramér-Rao bound, ``docs/limit.md``), and the rig is turned so that this measurement is the home
pose: every camera's mounting, ``R_stator_from_cam <- C R_stator_from_cam`` and its centre
``c <- C c``, with ``C = R_home R_measured^T`` (:func:`turned_stator`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core.conventions import angle_between_rotations, log_so3
from ..encoder.tracking import RecoverConfig, Tracker
from ..rig.spec import Rig

__all__ = ["turned_stator", "home_turn"]


def turned_stator(rig: Rig, C: np.ndarray) -> Rig:
    """``rig`` with every camera turned by ``C`` (3x3, new stator frame from old) about the sphere's
    centre: mounting rotation and offset rewritten in each sensor's nominal frame (closed form:
    ``R_stator_from_cam = R_nominal exp(rv)``, ``c = (R1 + d) q + R_nominal off``)."""
    C = np.asarray(C, float)
    sensors = []
    for spec, cam in zip(rig.sensors, rig.cameras):
        Rn = cam.R_stator_from_nominal_cam
        base = cam.center_stator_mm - Rn @ np.asarray(spec.mount_offset_mm, float)
        rv = log_so3(Rn.T @ C @ cam.R_stator_from_cam)
        off = Rn.T @ (C @ cam.center_stator_mm - base)
        sensors.append(
            dataclasses.replace(
                spec,
                mount_rotation_deg=tuple(float(v) for v in np.degrees(rv)),
                mount_offset_mm=tuple(float(v) for v in off),
            )
        )
    return dataclasses.replace(rig, sensors=tuple(sensors))


def home_turn(rig: Rig, frame_images: dict, home: np.ndarray) -> tuple[np.ndarray | None, str]:
    """The turn ``C`` (3x3) that makes the refined measurement of the home frame the home pose,
    and a line saying what was done; ``(None, why)`` when the frame could not be measured ``ok``
    and refined (the line-fit gauge is then kept).  ``frame_images``: the home frame's images as
    :class:`gridvision.io.Frame` holds them (sensor -> (image, Window))."""
    home = np.asarray(home, float)
    names = {c.name for c in rig.cameras}
    images = {n: v for n, v in frame_images.items() if n in names}  # as associate: other folders ignored
    est = Tracker(rig, RecoverConfig(window="full", refine="photometric"), init_R=home).step(images, 0.0)
    if est.status != "ok" or est.refine != "photometric":
        why = est.reason if est.status != "ok" else est.refine
        return None, f"home frame not refined ({est.status}: {why}); the stator frame is the line fit's"
    C = home @ est.R_stator_from_rotor.T
    turn = float(np.degrees(angle_between_rotations(np.eye(3), C)))
    return C, f"stator frame turned {turn:.2g} deg so that the home frame's refined pose is the home pose"
