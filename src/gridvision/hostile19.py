"""Hostile classes of issue 19 (registered in :mod:`gridvision.hostile`'s corpus).

* ``rig-tolerance``: frames of the true rig recovered with a rig file whose every stated
  parameter is off by 1 or 2 of the sigmas it states (``[uncertainty]``, random signs): the
  promise holds, no ``ok`` frame beyond its protection level;
* ``rig-beyond``: the same rig file off by 8 sigma: beyond what it states, so a breach is not a
  broken promise (``Expect(promise=False)``); the bench counts them;
* ``ambiguous``: plain-grid frames acquired without a start (random poses, each a teleport),
  and the same with the two sensors' folders swapped: ``ambiguous`` only where the pose is right
  modulo the set its row names;
* ``weak-no-start``: random poses acquired without a start through a small hole (a disc of 14 px
  of each image left, the rest dark): too little to be ``ok`` or to name a symmetry.

The truth of every case is the pose each image shows (the renders' truth); the line print's own
errors (``grid_line_mm``) are stated but not rendered.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .trajectory import random_cone
from .uncertainty import UncertaintySpec

__all__ = ["BUILDERS", "CLASSES", "DECLARED", "perturbed_rig"]

CLASSES = ("rig-tolerance", "rig-beyond", "ambiguous", "weak-no-start")

#: what the rig files of rig-tolerance / rig-beyond state: a carefully measured rig
DECLARED = UncertaintySpec(principal_point_px=0.3, focal_length_rel=5e-4, mount_rotation_deg=0.02,
                           mount_offset_mm=0.02, radius_mm=0.01, grid_line_mm=0.005)


def perturbed_rig(rig, unc: UncertaintySpec, n_sigma: float, seed: int, clip: float | None = 2.5):
    """``rig`` with every parameter ``unc`` states moved by a random draw of ``n_sigma`` times its
    sigma (normal, clipped at ``clip`` of those; None: exactly ``n_sigma`` with random sign), and
    ``unc`` as its [uncertainty]: the rig file a workshop would write for the true ``rig``.  The
    radius grows with the cameras where they were (their working distance shrinks)."""
    rng = np.random.default_rng(seed)

    def draw(n=1):
        if clip is None:
            return n_sigma * rng.choice([-1.0, 1.0], n)
        return n_sigma * np.clip(rng.normal(0.0, 1.0, n), -clip, clip)

    dr = float(draw()[0]) * unc.radius_mm
    sensors = []
    for s, cam in zip(rig.sensors, rig.cameras):
        dp = draw(2) * unc.principal_point_px
        df = draw(2) * unc.focal_length_rel
        sensors.append(dataclasses.replace(
            s, principal_point_px=(float(cam.cx_px + dp[0]), float(cam.cy_px + dp[1])),
            focal_px=(float(cam.fx_px * (1 + df[0])), float(cam.fy_px * (1 + df[1]))),
            mount_rotation_deg=tuple(float(v) for v in np.add(s.mount_rotation_deg, draw(3) * unc.mount_rotation_deg)),
            mount_offset_mm=tuple(float(v) for v in np.add(s.mount_offset_mm, draw(3) * unc.mount_offset_mm)),
            working_distance_mm=float(s.working_distance_mm - dr)))
    return dataclasses.replace(rig, radius_mm=float(rig.radius_mm + dr), sensors=tuple(sensors), uncertainty=unc)


def _rig_cases(cls: str, n_sigma: float, quick: bool, seed: int):
    from .hostile import Expect, _base, _motion, _seq
    from .rig import preset, with_sensor_noise

    dual = _base()
    single = dataclasses.replace(with_sensor_noise(preset("patent-single")), rated_speed_deg_s=30.0)
    traj = _motion(6 if quick else 12, 20.0, seed=seed)
    promise = cls == "rig-tolerance"
    out = []
    for k in range(2 if quick else 4):
        ns = n_sigma * (1 + k % 2) if promise else n_sigma
        # two sensors show a rig error as residuals (their images disagree); one sensor hides most
        for tag, rig in (("dual", dual), ("single", single)):
            rr = perturbed_rig(rig, DECLARED, ns, seed=100 * seed + k, clip=None)
            out.append(_seq(f"{cls}-{tag}-{ns:g}sigma-draw{k}", cls, rig, traj, recover_rig=rr,
                            expect=Expect(promise=promise),
                            note=f"{rig.name}, tracked from the truth with a rig file whose every stated parameter "
                                 f"is {ns:g} sigma off (random signs, draw {k})"))
    return out


def _rig_tolerance(quick: bool, seed: int = 2):
    return _rig_cases("rig-tolerance", 1.0, quick, seed)


def _rig_beyond(quick: bool, seed: int = 2):
    return _rig_cases("rig-beyond", 8.0, quick, seed)


def _ambiguous(quick: bool, seed: int = 2):
    from .hostile import Expect, _dual, _seq

    dual = _dual()
    cone = random_cone(8 if quick else 30, 45.0, seed=11 + seed)

    def swap_all(frames):
        for fr in frames:
            fr["Q1"], fr["Q2"] = fr["Q2"], fr["Q1"]
        return frames

    return [
        _seq("ambiguous-plain-absolute", "ambiguous", dual, cone, init="absolute", window="full",
             note="issue 19: independent random poses, 2 DN, 0.7 px, --init absolute: ambiguous modulo the spin"),
        _seq("ambiguous-swapped-folders", "ambiguous", dual, cone, swap_all, init="absolute", window="full",
             expect=Expect(not_ok_all=True),
             note="issue 19: the two sensors' folders swapped: ambiguous frames 22-53 deg off modulo the spin"),
    ]


def _weak_no_start(quick: bool, seed: int = 2):
    from .hostile import _darken, _disc_mask, _dual, _seq

    dual = _dual()
    cone = random_cone(6 if quick else 20, 45.0, seed=21 + seed)

    def hole(frames):
        for fr in frames:
            for name, img in fr.items():
                h, w = img.shape
                m = 1.0 - _disc_mask(img.shape, w / 2, h / 2, 14.0)
                fr[name] = _darken(img, m, 5.0)
        return frames

    return [_seq("weak-no-start-hole-14px", "weak-no-start", dual, cone, hole, init="absolute", window="full",
                 note="random poses without a start, each image dark but for a 14 px disc at its centre")]


BUILDERS = {"rig-tolerance": _rig_tolerance, "rig-beyond": _rig_beyond, "ambiguous": _ambiguous,
            "weak-no-start": _weak_no_start}
