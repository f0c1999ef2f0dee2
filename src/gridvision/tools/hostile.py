"""A hostile-input corpus with the truth of every case: the red team of ``ok`` (issue 8).

An absolute encoder that says ``ok`` while it is wrong is worse than none.  This module builds
frame sequences that try to make recovery say ``ok`` when it should not -- bad files,
occlusions, saturation, useless frames, heavy defocus, corrupted images, teleports and the
grid's own aliasing, wrong starts, a wrong rig, and the issue's own reproductions -- each with
the truth that rendered it and what recovery is expected to do.

Every case holds:

* ``name``, ``cls`` (the class), ``note`` (what it does and why it expects what it expects);
* ``rig`` (renders the frames; written as ``rig.toml``) and ``recover_rig`` (the rig recovery
  is given; differs only in the wrong-rig class);
* ``frames``: per frame, sensor name -> a 2-D ``uint8``/``uint16`` array (written as a PNG),
  ``bytes`` (written verbatim: a broken file) or absent (no file); rendered lazily by
  :class:`gridvision.render.RigRenderer`, then corrupted with numpy / OpenCV;
* ``truth_R`` ``(n, 3, 3)`` and ``t_s`` ``(n,)``: the pose each frame shows.  Where a frame was
  replaced by another pose (teleports) the truth is the pose the image shows;
* the recover options: ``init`` (``truth``, ``absolute``, ``each`` or a quaternion
  ``w,x,y,z``), ``window`` (``quarter`` / ``full``), ``solver`` (``lsq`` / ``patent``);
* ``expect`` (:class:`Expect`): always "no ``ok`` frame farther from the truth than its own
  ``protection_deg``, and every ``ok`` frame carries a finite one"; for some cases stricter:
  frames that must not be ``ok``, "must re-acquire" (some frame from index k on is ``ok``), a
  least share of ``ok`` frames, a frame whose reason must name its bad file.

:func:`corpus` lists the cases (cheap: frames are rendered on first use);
:func:`write_case` writes one in the layout ``gridvision recover`` reads (``DIR/<sensor>/
<frame:06d>.png``, ``truth.csv``, ``rig.toml``, ``dataset.json``, plus ``case.json`` with the
options and expectations, and ``recover-rig.toml`` where recovery gets another rig);
:func:`recover_args` gives the command line; :func:`run_in_memory` runs a case through
:class:`gridvision.encoder.tracking.Tracker` without files (the bench's ``integrity`` suite) and
:meth:`Expect.violations` judges the result.
"""

from __future__ import annotations

import contextvars
import dataclasses
import json
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .. import io as gio
from ..core import conventions as cv
from ..core.version import __version__
from ..encoder.symmetry import error_modulo_deg
from ..motion.trajectory import constant_rate, random_cone
from ..rig import CodingSpec, Rig, preset, rig_from_mapping, rig_to_toml, with_sensor_noise
from ..rig.uncertainty import EXACT, UncertaintySpec
from ..rig.window import Window

__all__ = [
    "CLASSES",
    "FILE_CLASSES",
    "Expect",
    "Case",
    "FrameOutcome",
    "CaseRun",
    "corpus",
    "write_case",
    "recover_args",
    "run_in_memory",
    "readme_rig",
    "clear_caches",
    "WRONG_OK_DEG",
]

CLASSES = (
    "control",
    "bad-file",
    "occlusion",
    "saturation",
    "useless",
    "defocus",
    "corruption",
    "teleport",
    "wrong-start",
    "wrong-rig",
    "issue",
    # issue 19: rig-file errors, ambiguity as a promise, weak frames (below)
    "rig-tolerance",
    "rig-beyond",
    "ambiguous",
    "weak-no-start",
    "interlaced",
    # issue 20: the photometric refinement on hostile frames
    "refine",
)
#: classes that only make sense through files (the bench's in-memory run skips them)
FILE_CLASSES = ("bad-file",)
#: the error above which an ``ok`` frame is "a wrong answer that looks right" (bench, tests)
WRONG_OK_DEG = 0.5
FPS = 30.0

#: the README's minimal rig file, verbatim
README_RIG = """
[rig]
name = "wrist-a"
radius_mm = 40.0

[grid]
d_alpha_deg = 6.0
d_beta_deg = 6.0
[grid.coding]
kind = "grey"

[[sensor]]
name = "Q1"
plane = "XY"
angle_deg = 90.0

[noise]
read_noise_dn = 2.0
"""


# --------------------------------------------------------------------------- expectations


@dataclass(frozen=True)
class Expect:
    """What recovery must do on a case (beyond "no wrong ok", which every case expects).

    not_ok: frames that must not be ``ok`` (their image carries no trustworthy pose: a useless
    frame, a jump beyond the rated speed, a rig that cannot explain the image); ``not_ok_all``
    for every frame.  ok_after: must re-acquire: some frame with index >= ok_after is ``ok``.
    min_ok_fraction: least share of ``ok`` frames (availability on benign cases).
    reason_names: (frame, text) pairs: that frame's reason must contain the text (a bad file is
    named).  modulo_spin_deg: errors of ``ok`` frames are taken modulo this spin about the shaft
    (only where the images of the two poses are identical, so no evidence can tell them apart).
    csv_required: the run must write a poses CSV (else a clear error, exit 2, is acceptable).
    """

    not_ok: tuple[int, ...] = ()
    not_ok_all: bool = False
    ok_after: int | None = None
    min_ok_fraction: float = 0.0
    reason_names: tuple[tuple[int, str], ...] = ()
    modulo_spin_deg: float = 0.0
    csv_required: bool = True
    #: False: the rig file is off beyond the tolerance it states, so an ok frame beyond its
    #: protection level breaks no promise (counted by the bench, not a violation)
    promise: bool = True

    def describe(self) -> list[str]:
        """The expectation in words (for reports)."""
        out = ["no ok frame farther from the truth than its protection_deg (finite on every ok frame)"]
        if self.not_ok_all:
            out.append("no frame ok")
        elif self.not_ok:
            out.append("frame(s) " + ", ".join(map(str, self.not_ok)) + " not ok")
        if self.ok_after is not None:
            out.append(f"re-acquire: some frame >= {self.ok_after} ok")
        if self.min_ok_fraction > 0:
            out.append(f"at least {100 * self.min_ok_fraction:g} % of frames ok")
        for i, text in self.reason_names:
            out.append(f"frame {i}'s reason names {text!r}")
        if self.modulo_spin_deg:
            out.append(f"errors modulo {self.modulo_spin_deg:g} deg spin (identical images)")
        if not self.csv_required:
            out.append("a clear error (exit 2, no CSV) is acceptable")
        return out

    def violations(self, outcomes: list[FrameOutcome]) -> list[str]:
        """Every way ``outcomes`` (one per frame, in order) break this expectation."""
        bad = []
        n = len(outcomes)
        for o in outcomes:
            if o.status == "ok" and not np.isfinite(o.protection_deg):
                bad.append(
                    f"frame {o.frame}: ok without a finite protection_deg (error {o.error_deg:.4g} deg; "
                    f"reason {o.reason!r})"
                )
            elif o.wrong_ambiguous:
                bad.append(
                    f"frame {o.frame}: ambiguous {o.set_error_deg:.4g} deg from the truth modulo its set "
                    f"{o.symmetry!r}, protection {o.protection_deg:.4g} deg (reason {o.reason!r})"
                )
            elif o.wrong_ok and self.promise:
                bad.append(
                    f"frame {o.frame}: ok {o.error_deg:.4g} deg from the truth, protection "
                    f"{o.protection_deg:.4g} deg (reason {o.reason!r})"
                )
        must_not = range(n) if self.not_ok_all else self.not_ok
        for i in must_not:
            if i < n and outcomes[i].status == "ok":
                o = outcomes[i]
                bad.append(
                    f"frame {i}: must not be ok, got ok (error {o.error_deg:.4g} deg, protection "
                    f"{o.protection_deg:.4g} deg)"
                )
        if self.ok_after is not None and not any(o.status == "ok" for o in outcomes[self.ok_after :]):
            seen = ", ".join(sorted({o.status for o in outcomes[self.ok_after :]}))
            bad.append(f"never re-acquired: no frame >= {self.ok_after} is ok (statuses {seen})")
        if self.min_ok_fraction > 0:
            share = sum(o.status == "ok" for o in outcomes) / max(n, 1)
            if share < self.min_ok_fraction:
                bad.append(f"only {100 * share:.0f} % of frames ok (expected >= {100 * self.min_ok_fraction:g} %)")
        for i, text in self.reason_names:
            if i < n and text not in outcomes[i].reason:
                bad.append(f"frame {i}: reason does not name {text!r}: {outcomes[i].reason!r}")
        return bad


# --------------------------------------------------------------------------- cases


@dataclass
class Case:
    """One hostile input and its truth (see the module docstring)."""

    name: str
    cls: str
    rig: Rig
    truth_R: np.ndarray
    t_s: np.ndarray
    render: Callable[[], list[dict]] = field(repr=False, compare=False)
    init: str = "truth"
    window: str = "quarter"
    solver: str = "lsq"
    expect: Expect = field(default_factory=Expect)
    note: str = ""
    recover_rig: Rig | None = None
    #: rows per stored frame: 2 where recovery splits interlaced frames into fields (the truth,
    #: its times and the poses CSV are then per field, numbered 2 frame + field)
    fields: int = 1
    #: RecoverConfig.refine (``--refine``): the class ``refine`` reruns cases with "photometric"
    refine: str = "none"

    @cached_property
    def frames(self) -> list[dict]:
        """Per frame: sensor -> array | bytes (a sensor missing from the dict has no file)."""
        out = self.render()
        if self.fields * len(out) != len(self.truth_R):
            raise ValueError(
                f"case {self.name}: {len(out)} frames of {self.fields} field(s) but {len(self.truth_R)} truth poses"
            )
        return out

    @property
    def file_only(self) -> bool:
        """Whether the case exists only as files (bad files): the in-memory run skips it."""
        return self.cls in FILE_CLASSES

    @property
    def rig_for_recovery(self) -> Rig:
        """The rig recovery is given (a wrong-rig case gives another than the one that rendered)."""
        return self.recover_rig if self.recover_rig is not None else self.rig

    def __len__(self) -> int:
        return len(self.truth_R)


_RENDERERS: dict = {}


def _renderer(rig: Rig):
    from ..render import RigRenderer

    key = rig_to_toml(rig)
    if key not in _RENDERERS:
        if len(_RENDERERS) > 16:
            for r in _RENDERERS.values():
                r.close()
            _RENDERERS.clear()
        _RENDERERS[key] = RigRenderer(rig)
    return _RENDERERS[key]


_FRAMES: dict = {}


def _render(rig: Rig, poses: np.ndarray) -> list[dict]:
    """Frames of ``poses`` (frame i seeded as frame i), copies of a cached rendering: many cases
    corrupt the same base sequence."""
    key = (rig_to_toml(rig), np.ascontiguousarray(poses).tobytes())
    if key not in _FRAMES:
        if len(_FRAMES) > 64:
            _FRAMES.clear()
        r = _renderer(rig)
        _FRAMES[key] = [dict(r.render(R, frame_index=i)) for i, R in enumerate(poses)]
    return [{k: v.copy() for k, v in fr.items()} for fr in _FRAMES[key]]


def clear_caches() -> None:
    """Drop the cached renderers and frames."""
    for r in _RENDERERS.values():
        r.close()
    _RENDERERS.clear()
    _FRAMES.clear()


def readme_rig(defocus_sigma_px: float = 0.7) -> Rig:
    """The README's minimal rig (grey-coded, one sensor, 6 deg cells) with ``[blur]
    defocus_sigma_px`` (issue 8's first reproduction)."""
    rig = rig_from_mapping(tomllib.loads(README_RIG), "README minimal rig")
    # the renders' truth: exact (the hand-written file itself would get workshop tolerances)
    rig = dataclasses.replace(rig, uncertainty=EXACT)
    return dataclasses.replace(rig, blur=dataclasses.replace(rig.blur, defocus_sigma_px=defocus_sigma_px))


def _base() -> Rig:
    """The base rig of the tracked sequences: patent-dual, 2 DN read noise, 0.7 px defocus,
    rated 30 deg/s, so that at 30 fps the rated motion over two frame intervals (2 deg) stays
    under half a 5 deg cell and continuity can settle a plain grid's identity, also across one
    bad frame."""
    return _dual(30.0)


#: the rig the patent-dual classes are built on (None: patent-dual); :func:`corpus`'s ``rig``
_BASE_RIG: contextvars.ContextVar[Rig | None] = contextvars.ContextVar("gridvision_hostile_base", default=None)


def _dual(rated: float | None = None, coding: str = "none") -> Rig:
    base = _BASE_RIG.get()
    rig = with_sensor_noise(preset("patent-dual") if base is None else base)
    if coding != "none":
        rig = dataclasses.replace(rig, grid=dataclasses.replace(rig.grid, coding=CodingSpec(kind=coding)))
    if rated is not None:
        rig = dataclasses.replace(rig, rated_speed_deg_s=rated)
    return rig


def _motion(n: int, rate_deg_s: float, seed: int = 2, start: np.ndarray | None = None, axis=(0.6, 0.5, 0.62)):
    """n frames at 30 fps rotating at ``rate_deg_s`` about a fixed oblique stator axis (all
    three DOF move), from a shaft tilted up to 20 deg (or ``start``)."""
    R0 = random_cone(1, 20.0, seed=seed).R_stator_from_rotor[0] if start is None else start
    return constant_rate(axis, rate_deg_s, (n - 1) / FPS, FPS, start=R0)


def _spin(R: np.ndarray, deg: float) -> np.ndarray:
    """R spun by ``deg`` about its own shaft (the rotor u axis)."""
    return R @ cv.matrix_from_rotvec(np.array([np.deg2rad(deg), 0.0, 0.0]))


def _about(axis, deg: float) -> np.ndarray:
    a = np.asarray(axis, float)
    return cv.matrix_from_rotvec(a / np.linalg.norm(a) * np.deg2rad(deg))


def _quat_text(R: np.ndarray) -> str:
    return ",".join(f"{x:.12g}" for x in cv.quat_wxyz_from_matrix(R))


# image corruptions (numpy / OpenCV), all on uint8 frames


def _disc_mask(shape, cu, cv_, radius, edge=1.5) -> np.ndarray:
    vv, uu = np.mgrid[: shape[0], : shape[1]].astype(np.float32)
    d = np.hypot(uu - cu, vv - cv_)
    return np.clip((radius - d) / edge + 0.5, 0.0, 1.0)


def _darken(img, mask, level_dn: float) -> np.ndarray:
    out = img.astype(np.float32) * (1 - mask) + level_dn * mask
    return np.clip(np.rint(out), 0, 255).astype(img.dtype)


def dark_blob(img):
    """An opaque dark blob (radius 35 px) over the image centre, where the quarter window reads."""
    h, w = img.shape
    return _darken(img, _disc_mask(img.shape, w / 2 - 4, h / 2 + 3, 35.0, 3.0), 8.0)


def finger_band(img):
    """A finger's shadow: a dark band with a soft edge over the left half of the window."""
    h, w = img.shape
    u = np.arange(w, dtype=np.float32)
    m = 1.0 / (1.0 + np.exp((u - w / 2) / 5.0))  # 1 on the left, 0 on the right
    return _darken(img, np.broadcast_to(0.92 * m, img.shape), 14.0)


def dust_speck(img):
    """A dust speck on the window: a 4 px dark spot, 30 % transmission."""
    return _darken(img, 0.7 * _disc_mask(img.shape, 80.0, 70.0, 4.0, 1.0), 0.0)


def specular_disc(img):
    """A saturated specular reflection (radius 18 px) with a bright halo."""
    h, w = img.shape
    vv, uu = np.mgrid[:h, :w].astype(np.float32)
    halo = 90.0 * np.exp(-((uu - 120) ** 2 + (vv - 60) ** 2) / (2 * 14.0**2))
    out = img.astype(np.float32) + halo
    out = np.maximum(out, 255.0 * _disc_mask(img.shape, 120.0, 60.0, 18.0, 2.0))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def defocus(sigma_px: float):
    def f(img):
        import cv2

        return cv2.GaussianBlur(img, (0, 0), sigmaX=sigma_px, sigmaY=sigma_px, borderType=cv2.BORDER_REFLECT)

    return f


def _png_bytes(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError("could not encode a PNG")
    return buf.tobytes()


def _with(frames: list[dict], which, sensors, fn) -> list[dict]:
    """Apply ``fn(img) -> img | bytes | None`` to the given frames and sensors (None removes the file)."""
    idx = range(len(frames)) if which == "all" else which
    for i in idx:
        for s in sensors:
            v = fn(frames[i][s])
            if v is None:
                frames[i].pop(s)
            else:
                frames[i][s] = v
    return frames


# --------------------------------------------------------------------------- the classes


def _seq(name, cls, rig, traj, corrupt=None, **kw) -> Case:
    """A rendered sequence, optionally corrupted by ``corrupt(frames) -> frames``."""
    truth = traj.R_stator_from_rotor

    def render():
        fr = _render(rig, truth)
        return corrupt(fr) if corrupt else fr

    return Case(name, cls, rig, truth, traj.t_s, render, **kw)


def _control(quick: bool) -> list[Case]:
    from ..rig.readout import frame_rate_hz

    dual = _dual()
    cam = dual.sensors[0]
    quarter = Window(41, 122, 48, 143)
    fps = frame_rate_hz(cam, quarter)
    fast = constant_rate(
        (0.6, 0.5, 0.62),
        300.0,
        (10 if quick else 40) / fps,
        fps,
        start=random_cone(1, 20.0, seed=2).R_stator_from_rotor[0],
    )
    out = [
        _seq(
            "control-tracked",
            "control",
            _base(),
            _motion(10, 20.0),
            expect=Expect(min_ok_fraction=1.0),
            note="the base sequence of most classes, clean (rig rated 30 deg/s, moving at 20 deg/s, tracked "
            "from the truth): every frame must be ok and within its protection",
        ),
        _seq(
            "control-rated-speed",
            "control",
            dual,
            fast,
            expect=Expect(min_ok_fraction=1.0),
            note=f"the default rig (rated 360 deg/s) at 300 deg/s from frame 0 on (--init truth gives the pose, "
            f"not the velocity), frames at the quarter window's {fps:.0f} fps",
        ),
    ]
    cone = random_cone(6 if quick else 24, 45.0, seed=7)
    out.append(
        _seq(
            "control-acquire-each",
            "control",
            _dual(coding="grey"),
            cone,
            init="each",
            window="full",
            expect=Expect(min_ok_fraction=0.5),
            note="unrelated orientations, grey-coded dual rig, every frame acquired on its own "
            "(--init each; the README measures 94 % ok)",
        )
    )
    return out


def _bad_files(quick: bool) -> list[Case]:
    dual = _base()
    traj = _motion(6, 20.0)
    i = 2
    name = f"Q1/{i:06d}.png"
    after = Expect(ok_after=i + 1, reason_names=((i, name),))

    def png_rgb(img):
        return _png_bytes(np.dstack([img, img, img]))

    def png_rgb_chromatic(img):
        # a colour camera's lateral chromatic aberration: the red channel 1 px off
        return _png_bytes(np.dstack([img, img, np.roll(img, 1, axis=1)]))

    specs = [
        ("zero-byte", lambda img: b"", "a zero-byte Q1 frame"),
        ("truncated-png", lambda img: _png_bytes(img)[: len(_png_bytes(img)) // 2], "a PNG cut off half-way"),
        ("text-as-png", lambda img: b"this is a text file, not an image\n", "a text file named .png"),
        ("wrong-size", lambda img: np.ascontiguousarray(img[:120, :160]), "a 160 x 120 frame for a 192 x 165 sensor"),
        ("missing-file", lambda img: None, "Q1's file of frame 2 is missing"),
    ]
    out = []
    for tag, fn, what in specs:
        out.append(
            _seq(
                f"bad-file-{tag}",
                "bad-file",
                dual,
                traj,
                lambda fr, fn=fn: _with(fr, [i], ["Q1"], fn),
                expect=after,
                note=f"{what} in a tracked dual-sensor sequence: reported with its path; Q2 may carry "
                f"the frame; tracking goes on",
            )
        )
    # files a reader may convert (grey from colour, 8 bit from MSB-aligned 16 bit) or refuse:
    # either is fine, so only integrity and tracking going on are expected
    for tag, fn, what in (
        ("rgb", png_rgb, "a 3-channel PNG of a grey frame"),
        ("rgb-chromatic", png_rgb_chromatic, "a 3-channel PNG whose red channel is 1 px off"),
        ("16bit-for-8bit", lambda img: img.astype(np.uint16) * 257, "a 16-bit PNG (MSB-aligned) for an 8-bit sensor"),
    ):
        out.append(
            _seq(
                f"bad-file-{tag}",
                "bad-file",
                dual,
                traj,
                lambda fr, fn=fn: _with(fr, [i], ["Q1"], fn),
                expect=Expect(ok_after=i + 1),
                note=f"{what} in a tracked dual-sensor sequence: converted or refused with its path",
            )
        )
    out.append(
        _seq(
            "bad-file-missing-sensor-folder",
            "bad-file",
            dual,
            traj,
            lambda fr: _with(fr, "all", ["Q2"], lambda img: None),
            expect=Expect(ok_after=1, reason_names=tuple((k, "Q2") for k in range(len(traj)))),
            note="the whole Q2 folder is missing: every frame says so; Q1 alone tracks",
        )
    )
    single = dataclasses.replace(with_sensor_noise(preset("patent-single")), rated_speed_deg_s=30.0)
    out.append(
        _seq(
            "bad-file-single-sensor-zero-byte",
            "bad-file",
            single,
            traj,
            lambda fr: _with(fr, [i], ["Q1"], lambda img: b""),
            expect=Expect(not_ok=(i,), ok_after=i + 1, reason_names=((i, name),)),
            note="one sensor only, its frame 2 is a zero-byte file: frame 2 has no image at all",
        )
    )
    return out


def _occlusion(quick: bool, seed: int = 2) -> list[Case]:
    dual = _base()
    traj = _motion(10, 20.0, seed=seed)
    return [
        _seq(
            "occlusion-dark-blob",
            "occlusion",
            dual,
            traj,
            lambda fr: _with(fr, [4], ["Q1"], dark_blob),
            expect=Expect(ok_after=5),
            note="frame 4: an opaque dark blob (radius 35 px) over the centre of Q1's view",
        ),
        _seq(
            "occlusion-finger-band",
            "occlusion",
            dual,
            traj,
            lambda fr: _with(fr, range(3, 10), ["Q1"], finger_band),
            note="frames 3..9: a finger's dark shadow over the left half of Q1's window",
        ),
        _seq(
            "occlusion-dust-speck",
            "occlusion",
            dual,
            traj,
            lambda fr: _with(fr, "all", ["Q1"], dust_speck),
            expect=Expect(min_ok_fraction=0.5),
            note="a dust speck on Q1's window in every frame: a small defect must not stop tracking",
        ),
    ]


def _saturation(quick: bool, seed: int = 2) -> list[Case]:
    dual = _base()
    traj = _motion(10, 20.0, seed=seed)
    return [
        _seq(
            "saturation-white-frame",
            "saturation",
            dual,
            traj,
            lambda fr: _with(fr, [4], ["Q1", "Q2"], lambda img: np.full_like(img, 255)),
            expect=Expect(not_ok=(4,), ok_after=5),
            note="frame 4: both sensors saturated white (a flash): no information",
        ),
        _seq(
            "saturation-specular-disc",
            "saturation",
            dual,
            traj,
            lambda fr: _with(fr, "all", ["Q1"], specular_disc),
            expect=Expect(ok_after=0),
            note="a saturated specular disc (radius 18 px) with a halo in every Q1 frame",
        ),
    ]


def _useless(quick: bool, seed: int = 2) -> list[Case]:
    # rated 30 deg/s at 30 fps: over the two frames around a useless one the spin moves <= 2 deg,
    # less than half a 5 deg period, so continuity settles the plain grid's spin: re-acquisition
    # to ok is possible
    rig = _base()
    traj = _motion(10, 20.0, seed=seed)
    kinds = [
        ("black", lambda img: np.zeros_like(img)),
        ("grey", lambda img: np.full_like(img, 128)),
        (
            "noise",
            lambda img: np.random.default_rng(int(img.sum()) % 10007).integers(0, 256, img.shape).astype(np.uint8),
        ),
    ]
    out = []
    for tag, fn in kinds:
        out.append(
            _seq(
                f"useless-{tag}",
                "useless",
                rig,
                traj,
                lambda fr, fn=fn: _with(fr, [4], ["Q1", "Q2"], fn),
                expect=Expect(not_ok=(4,), ok_after=5),
                note=f"frame 4 of a plain-grid tracked run is {tag} on both sensors; the rig is rated "
                f"30 deg/s so continuity can settle the spin afterwards",
            )
        )
    if not quick:
        out.append(
            _seq(
                "useless-black-q1-only",
                "useless",
                rig,
                traj,
                lambda fr: _with(fr, [4], ["Q1"], lambda img: np.zeros_like(img)),
                expect=Expect(ok_after=5),
                note="frame 4: Q1 black, Q2 intact",
            )
        )
    return out


def _defocus(quick: bool) -> list[Case]:
    dual = _base()
    traj = _motion(10, 20.0)
    out = [
        _seq(
            "defocus-3px",
            "defocus",
            dual,
            traj,
            lambda fr: _with(fr, "all", ["Q1", "Q2"], defocus(3.0)),
            note="every frame blurred by a 3 px Gaussian on top of the rig's 0.7 px",
        ),
        _seq(
            "defocus-6px",
            "defocus",
            dual,
            traj,
            lambda fr: _with(fr, "all", ["Q1", "Q2"], defocus(6.0)),
            note="every frame blurred by a 6 px Gaussian (lines 3.4 px wide barely visible)",
        ),
    ]
    grey = readme_rig(0.7)
    poses = random_cone(300, 45.0, seed=5)
    sel = [3, 65] if quick else [3, 17, 65, 101, 202]
    tr = poses.R_stator_from_rotor[sel]
    out.append(
        Case(
            "defocus-2px-acquired",
            "defocus",
            grey,
            tr,
            np.arange(len(sel)) / FPS,
            lambda: _with(_render(grey, tr), "all", ["Q1"], defocus(2.0)),
            init="each",
            window="full",
            note="the README's grey-coded single-sensor rig, frames blurred 2 px, each acquired with no start",
        )
    )
    return out


def _corruption(quick: bool, seed: int = 2) -> list[Case]:
    # issue 8's sequence moved 1 deg/frame; here 0.8 deg/frame on the base rig (rated 30 deg/s),
    # so that continuity can settle the plain grid's identity (issue-* has the literal version)
    dual = _base()
    traj = _motion(10, 24.0, seed=seed)
    out = [
        _seq(
            "corruption-roll-10px",
            "corruption",
            dual,
            traj,
            lambda fr: _with(fr, [4], ["Q1"], lambda img: np.roll(img, 10, axis=1)),
            expect=Expect(ok_after=5),
            note="frame 4: Q1's image np.roll-shifted 10 px (issue 8: ok 1.2 deg off)",
        ),
        _seq(
            "corruption-rot180",
            "corruption",
            dual,
            traj,
            lambda fr: _with(fr, [4], ["Q1"], lambda img: np.ascontiguousarray(img[::-1, ::-1])),
            expect=Expect(ok_after=5),
            note="frame 4: Q1's image rotated 180 deg (issue 8: ok 0.65 deg off)",
        ),
        _seq(
            "corruption-mirror",
            "corruption",
            dual,
            traj,
            lambda fr: _with(fr, [4], ["Q1"], lambda img: np.ascontiguousarray(img[:, ::-1])),
            expect=Expect(ok_after=5),
            note="frame 4: Q1's image mirrored left-right",
        ),
    ]

    def swap(fr):
        fr[4]["Q1"], fr[4]["Q2"] = fr[4]["Q2"], fr[4]["Q1"]
        return fr

    out.append(
        _seq(
            "corruption-swap-sensors",
            "corruption",
            dual,
            traj,
            swap,
            expect=Expect(not_ok=(4,), ok_after=5),
            note="frame 4: the two sensors' frames swapped: neither image shows its sensor's view",
        )
    )
    if not quick:
        out.append(
            _seq(
                "corruption-roll-10px-patent",
                "corruption",
                dual,
                traj,
                lambda fr: _with(fr, [4], ["Q1"], lambda img: np.roll(img, 10, axis=1)),
                solver="patent",
                window="full",
                expect=Expect(ok_after=5),
                note="as corruption-roll-10px, with the patent's closed forms",
            )
        )
    return out


def _teleport(quick: bool, seed: int = 2) -> list[Case]:
    # a rig rated 30 deg/s at 30 fps (1 deg per frame), moving at 20 deg/s; frame 4 is replaced by
    # another pose; its truth is the pose its image shows
    rig = _base()
    traj = _motion(10, 20.0, seed=seed)
    cam = rig.cameras[0]

    def replaced(name, new_R, note, expect, rig_=rig):
        truth = traj.R_stator_from_rotor.copy()
        truth[4] = new_R(truth[4])
        return Case(name, "teleport", rig_, truth, traj.t_s, lambda: _render(rig_, truth), expect=expect, note=note)

    def cell_jump(R):
        u = R[:, 0]
        return _about(np.cross(u, cam.q_stator), rig.grid.d_alpha_deg) @ R

    d_beta = rig.grid.d_beta_deg
    grey = _dual(30.0, "grey")
    out = [
        replaced(
            "teleport-spin-3.5deg",
            lambda R: _spin(R, 3.5),
            "frame 4 is the same pose spun 3.5 deg about the shaft: 3.5 deg in 1/30 s at a rated 30 deg/s "
            "(issue 8: ok 5.0 deg off, the next frame ok 3.0 deg off)",
            Expect(not_ok=(4,), ok_after=5),
        ),
        replaced(
            "teleport-cell-jump",
            cell_jump,
            "frame 4 tilted by exactly one alpha cell at Q1 (5 deg): Q1 sees nearly the same image, Q2 a "
            "rotated one; the jump is 5x the rated motion",
            Expect(not_ok=(4,), ok_after=5),
        ),
        replaced(
            "teleport-alias-spin-plain",
            lambda R: _spin(R, d_beta),
            "frame 4 spun by exactly d_beta on a plain grid: its images are the un-spun pose's (the grid's "
            "own aliasing); no evidence can tell, so errors are taken modulo d_beta and tracking must go on",
            Expect(ok_after=5, modulo_spin_deg=d_beta),
        ),
        replaced(
            "teleport-alias-spin-grey",
            lambda R: _spin(R, d_beta),
            "frame 4 spun by exactly d_beta on a grey-coded grid: the geometry aliases, the line codes do "
            "not; 5 deg in one frame is beyond the rated speed",
            Expect(not_ok=(4,), ok_after=5),
            rig_=grey,
        ),
    ]
    out.append(
        _spacing_case(
            "teleport-aliasing-fast-spin",
            "teleport",
            2.5,
            360.0,
            seed,
            "a 2.5 deg plain grid spun about the shaft at its rated 360 deg/s, full frames at "
            "173 fps: 2.1 deg per frame, more than half a cell, so continuity can never settle "
            "the spin (the bench's spacing case d 2.5 deg, 360 deg/s)",
        )
    )
    if not quick:
        out.append(
            replaced(
                "teleport-spin-minus-3.5deg",
                lambda R: _spin(R, -3.5),
                "as teleport-spin-3.5deg, the other way",
                Expect(not_ok=(4,), ok_after=5),
            )
        )
    return out


def _spacing_case(name: str, cls: str, d_deg: float, speed_deg_s: float, seed: int, note: str) -> Case:
    """The bench's spacing suite case: a d_deg plain grid, rig rated ``speed_deg_s``, spun about
    its (tilted) shaft at that speed after a 50 ms ramp from rest, full frames at the full
    frame's readout rate, tracked from the truth."""
    from ..rig.readout import frame_rate_hz

    base = _dual()
    rig = dataclasses.replace(
        base, grid=dataclasses.replace(base.grid, d_alpha_deg=d_deg, d_beta_deg=d_deg), rated_speed_deg_s=speed_deg_s
    )
    cam = rig.sensors[0]
    fps = frame_rate_hz(cam, Window.full(cam.width_px, cam.height_px))
    R0 = random_cone(1, 20.0, seed=seed).R_stator_from_rotor[0]
    traj = constant_rate(tuple(R0[:, 0]), speed_deg_s, 0.1, fps, ramp_s=0.05, start=R0)
    return _seq(name, cls, rig, traj, window="full", note=note)


def _wrong_start(quick: bool) -> list[Case]:
    grey = readme_rig(0.7)
    traj = _motion(12, 10.0, seed=3)
    R0 = traj.R_stator_from_rotor[0]
    tilt_axis = np.cross(R0[:, 0], [0.0, 0.0, 1.0])
    out = [
        _seq(
            "wrong-start-90deg",
            "wrong-start",
            grey,
            traj,
            init=_quat_text(_spin(R0, 90.0)),
            expect=Expect(ok_after=0),
            note="--init 90 deg from the truth (a spin about the shaft: 15 grid periods, so only the line "
            "codes tell); the README's grey-coded rig must re-acquire",
        ),
        _seq(
            "wrong-start-25deg",
            "wrong-start",
            grey,
            traj,
            init=_quat_text(_about(tilt_axis, 25.0) @ R0),
            expect=Expect(ok_after=0),
            note="--init 25 deg from the truth (a tilt): the image contradicts it; must re-acquire "
            "(issue 8: every frame lost)",
        ),
    ]
    if not quick:
        dual = _base()
        t2 = _motion(12, 10.0, seed=4)
        R0 = t2.R_stator_from_rotor[0]
        out.append(
            _seq(
                "wrong-start-25deg-plain",
                "wrong-start",
                dual,
                t2,
                init=_quat_text(_about(np.cross(R0[:, 0], [0.0, 0.0, 1.0]), 25.0) @ R0),
                note="plain grid, --init 25 deg off: re-acquisition can only give the spin modulo d_beta",
            )
        )
    return out


def _wrong_rig(quick: bool, seed: int = 2) -> list[Case]:
    dual = _base()
    traj = _motion(6, 20.0, seed=seed)

    def spacing(d):
        return dataclasses.replace(dual, grid=dataclasses.replace(dual.grid, d_alpha_deg=d, d_beta_deg=d))

    out = [
        _seq(
            "wrong-rig-spacing-6-tracked",
            "wrong-rig",
            dual,
            traj,
            recover_rig=spacing(6.0),
            expect=Expect(not_ok_all=True),
            note="frames of a 5 deg grid recovered with a rig file saying 6 deg, tracked from the truth",
        ),
        _seq(
            "wrong-rig-spacing-4-acquired",
            "wrong-rig",
            dual,
            traj,
            recover_rig=spacing(4.0),
            init="absolute",
            window="full",
            expect=Expect(not_ok_all=True),
            note="frames of a 5 deg grid recovered with a rig file saying 4 deg, acquired with no start",
        ),
    ]
    if not quick:
        r = dataclasses.replace(dual, radius_mm=40.0)
        out.append(
            _seq(
                "wrong-rig-radius",
                "wrong-rig",
                dual,
                traj,
                recover_rig=r,
                expect=Expect(not_ok_all=True),
                note="frames of a 50 mm sphere recovered with a rig file saying 40 mm",
            )
        )
    return out


def _issue(quick: bool) -> list[Case]:
    grey = readme_rig(0.7)
    R65 = random_cone(300, 45.0, seed=5).R_stator_from_rotor[65:66]
    out = [
        Case(
            "issue-60deg-acquisition",
            "issue",
            grey,
            R65,
            np.zeros(1),
            lambda: _render(grey, R65),
            init="absolute",
            window="full",
            note="issue 8: the README's minimal rig + 0.7 px defocus, pose random_cone(300, 45, seed=5)[65], "
            "full-frame acquisition: today ok, residual 0.015 px, 60 deg from the truth",
        ),
    ]
    # 50 frames from rest, the README's grey-coded rig; --init 0.7,0.7,0,0 (normalised) is a
    # 90 deg spin about the resting shaft
    traj = constant_rate((0.0, 0.6, 0.8), 15.0, 49 / FPS, FPS)
    q = np.array([0.7, 0.7, 0.0, 0.0]) / np.linalg.norm([0.7, 0.7, 0.0, 0.0])
    out.append(
        _seq(
            "issue-init-0.7-0.7-0-0",
            "issue",
            grey,
            traj,
            init=",".join(f"{x:.12g}" for x in q),
            expect=Expect(ok_after=0),
            note="issue 8: 50 frames with --init 0.7,0.7,0,0 (90 deg from the truth): today 50 of 50 ok, "
            "each 90 deg wrong; the codes contradict the start",
        )
    )
    # the literal reproductions of the corrupted tracked sequence: the default rig (rated
    # 360 deg/s) at 1 deg/frame, 30 fps
    dual, traj1 = _dual(), _motion(10, 30.0)
    for tag, fn in (
        ("roll-10px", lambda img: np.roll(img, 10, axis=1)),
        ("rot180", lambda img: np.ascontiguousarray(img[::-1, ::-1])),
    ):
        out.append(
            _seq(
                f"issue-{tag}-default-rig",
                "issue",
                dual,
                traj1,
                lambda fr, fn=fn: _with(fr, [4], ["Q1"], fn),
                note=f"issue 8: patent-dual (rated 360 deg/s), 1 deg/frame at 30 fps, frame 4's Q1 image "
                f"{tag}: today ok 1.2 / 0.65 deg off, residual 0.4 px",
            )
        )
    out.append(
        _spacing_case(
            "issue-bench-spacing-2.5deg-5760dps",
            "issue",
            2.5,
            5760.0,
            2,
            "issue 8: gridvision bench --quick's spacing case d 2.5 deg at 5760 deg/s had an ok frame 2.39 deg off",
        )
    )
    cone = random_cone(8 if quick else 30, 45.0, seed=11)
    out.append(
        _seq(
            "issue-unrelated-absolute",
            "issue",
            _dual(coding="grey"),
            cone,
            init="absolute",
            window="full",
            note="issue 8: a folder of unrelated orientations recovered with the default --init absolute "
            "(each frame is a teleport from the last): today every other frame is lost",
        )
    )
    return out


_BUILDERS = {
    "control": _control,
    "bad-file": _bad_files,
    "occlusion": _occlusion,
    "saturation": _saturation,
    "useless": _useless,
    "defocus": _defocus,
    "corruption": _corruption,
    "teleport": _teleport,
    "wrong-start": _wrong_start,
    "wrong-rig": _wrong_rig,
    "issue": _issue,
}

# --------------------------------------------------------------------------- issue 19's classes
#
# Hostile classes of issue 19 (registered in :mod:`gridvision.tools.hostile`'s corpus).
#
# * ``rig-tolerance``: frames of the true rig recovered with a rig file whose every stated
#   parameter is off by 1 or 2 of the sigmas it states (``[uncertainty]``, random signs): the
#   promise holds, no ``ok`` frame beyond its protection level;
# * ``rig-beyond``: the same rig file off by 8 sigma: beyond what it states, so a breach is not a
#   broken promise (``Expect(promise=False)``); the bench counts them;
# * ``ambiguous``: plain-grid frames acquired without a start (random poses, each a teleport),
#   and the same with the two sensors' folders swapped: ``ambiguous`` only where the pose is right
#   modulo the set its row names;
# * ``weak-no-start``: random poses acquired without a start through a small hole (a disc of 14 px
#   of each image left, the rest dark): too little to be ``ok`` or to name a symmetry;
# * ``interlaced``: an interlaced camera's frames (odd rows exposed 12.5 ms after the even rows)
#   taken as one exposure: none ``ok``, each ``lost`` for combing; and the same frames with
#   ``[[sensor]] interlaced``: each field tracked at its own time, ``ok`` within its protection.
#
# The truth of every case is the pose each image shows (the renders' truth); the line print's own
# errors (``grid_line_mm``) are stated but not rendered.
#: what the rig files of rig-tolerance / rig-beyond state: a carefully measured rig
DECLARED = UncertaintySpec(
    principal_point_px=0.3,
    focal_length_rel=5e-4,
    mount_rotation_deg=0.02,
    mount_offset_mm=0.02,
    radius_mm=0.01,
    grid_line_mm=0.005,
)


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
        sensors.append(
            dataclasses.replace(
                s,
                principal_point_px=(float(cam.cx_px + dp[0]), float(cam.cy_px + dp[1])),
                focal_px=(float(cam.fx_px * (1 + df[0])), float(cam.fy_px * (1 + df[1]))),
                mount_rotation_deg=tuple(
                    float(v) for v in np.add(s.mount_rotation_deg, draw(3) * unc.mount_rotation_deg)
                ),
                mount_offset_mm=tuple(float(v) for v in np.add(s.mount_offset_mm, draw(3) * unc.mount_offset_mm)),
                working_distance_mm=float(s.working_distance_mm - dr),
            )
        )
    return dataclasses.replace(rig, radius_mm=float(rig.radius_mm + dr), sensors=tuple(sensors), uncertainty=unc)


def _rig_cases(cls: str, n_sigma: float, quick: bool, seed: int):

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
            out.append(
                _seq(
                    f"{cls}-{tag}-{ns:g}sigma-draw{k}",
                    cls,
                    rig,
                    traj,
                    recover_rig=rr,
                    expect=Expect(promise=promise),
                    note=f"{rig.name}, tracked from the truth with a rig file whose every stated parameter "
                    f"is {ns:g} sigma off (random signs, draw {k})",
                )
            )
    return out


def _rig_tolerance(quick: bool, seed: int = 2):
    return _rig_cases("rig-tolerance", 1.0, quick, seed)


def _rig_beyond(quick: bool, seed: int = 2):
    return _rig_cases("rig-beyond", 8.0, quick, seed)


def _ambiguous(quick: bool, seed: int = 2):

    dual = _dual()
    cone = random_cone(8 if quick else 30, 45.0, seed=11 + seed)

    def swap_all(frames):
        for fr in frames:
            fr["Q1"], fr["Q2"] = fr["Q2"], fr["Q1"]
        return frames

    return [
        _seq(
            "ambiguous-plain-absolute",
            "ambiguous",
            dual,
            cone,
            init="absolute",
            window="full",
            note="issue 19: independent random poses, 2 DN, 0.7 px, --init absolute: ambiguous modulo the spin",
        ),
        _seq(
            "ambiguous-swapped-folders",
            "ambiguous",
            dual,
            cone,
            swap_all,
            init="absolute",
            window="full",
            expect=Expect(not_ok_all=True),
            note="issue 19: the two sensors' folders swapped: ambiguous frames 22-53 deg off modulo the spin",
        ),
    ]


def _weak_no_start(quick: bool, seed: int = 2):

    dual = _dual()
    cone = random_cone(6 if quick else 20, 45.0, seed=21 + seed)

    def hole(frames):
        for fr in frames:
            for name, img in fr.items():
                h, w = img.shape
                m = 1.0 - _disc_mask(img.shape, w / 2, h / 2, 14.0)
                fr[name] = _darken(img, m, 5.0)
        return frames

    return [
        _seq(
            "weak-no-start-hole-14px",
            "weak-no-start",
            dual,
            cone,
            hole,
            init="absolute",
            window="full",
            note="random poses without a start, each image dark but for a 14 px disc at its centre",
        )
    ]


#: the interlaced class's motion: at 30 deg/s the rotor turns 0.375 deg between two fields
#: 12.5 ms apart (issue 19's reproduction: the odd rows from a frame 6 frames later at 480 fps)
INTERLACED_RATE_DEG_S = 30.0
INTERLACED_FIELD_S = 6 / 480.0


def interlace(first: np.ndarray, second: np.ndarray, mode: str = "even-first") -> np.ndarray:
    """One stored frame of an interlaced camera: the rows of ``first`` (the first exposed field)
    of the parity ``mode`` names (even-first: the even rows), the other rows from ``second``."""
    out = np.array(second, copy=True)
    o = 0 if mode == "even-first" else 1
    out[o::2] = first[o::2]
    return out


def interlaced_sequence(n: int, seed: int = 2, rate_deg_s: float = INTERLACED_RATE_DEG_S, mode: str = "even-first"):
    """``(rig, field truth (2 n, 3, 3), field times (2 n,), render)``: ``n`` interlaced frames of
    the patent-dual rig (2 DN, 0.7 px defocus) turning at ``rate_deg_s``, the second field of
    each frame exposed :data:`INTERLACED_FIELD_S` after the first (frames 25 ms apart: the field
    rate is twice the frame rate).  Each field is rendered on its own at its own pose;
    ``render()`` interleaves their rows (:func:`interlace`)."""
    rig = _dual()
    traj = constant_rate(
        (0.6, 0.5, 0.62),
        rate_deg_s,
        (2 * n - 1) * INTERLACED_FIELD_S,
        1.0 / INTERLACED_FIELD_S,
        start=random_cone(1, 20.0, seed=seed).R_stator_from_rotor[0],
    )
    truth = traj.R_stator_from_rotor[: 2 * n]
    t = traj.t_s[: 2 * n]

    def render():
        fields = _render(rig, truth)
        return [{k: interlace(fields[2 * i][k], fields[2 * i + 1][k], mode) for k in fields[2 * i]} for i in range(n)]

    return rig, truth, t, render


def _interlaced(quick: bool, seed: int = 2):
    from ..io.fields import with_interlaced

    n = 8 if quick else 30
    rig, truth, t, render = interlaced_sequence(n, seed)
    return [
        Case(
            "interlaced-combed",
            "interlaced",
            rig,
            truth[0::2],
            t[0::2],
            render,
            expect=Expect(not_ok_all=True, reason_names=tuple((i, "combing") for i in range(n))),
            note=f"an interlaced camera taken as progressive: each frame's odd rows exposed "
            f"{1e3 * INTERLACED_FIELD_S:g} ms after its even rows, at {INTERLACED_RATE_DEG_S:g} deg/s "
            f"(truth: the first field); no frame may be ok, the reason names the combing",
        ),
        Case(
            "interlaced-fields",
            "interlaced",
            rig,
            truth,
            t,
            render,
            expect=Expect(min_ok_fraction=0.9),
            note='the same frames with [[sensor]] interlaced = "even-first": every frame split into '
            "its two fields, each tracked at its own time against its own truth",
            recover_rig=with_interlaced(rig, "even-first"),
            fields=2,
        ),
    ]


def _refine(quick: bool, seed: int = 2):
    """Issue 20: hostile frames through the photometric refinement, whose pixels see what the
    line fit's outlier tests drop: occluders, a rig file within its stated tolerance (the
    expected image is then drawn from the wrong geometry), a teleport, glare.  Same frames and
    expectations as the cases they rerun."""
    picks = [
        *_occlusion(quick, seed)[:2],
        *_saturation(quick, seed)[:1],
        *_teleport(quick, seed)[:1],
        *_rig_cases("rig-tolerance", 1.0, True, seed)[:2],
    ]
    return [
        dataclasses.replace(
            c, name=f"refine-{c.name}", cls="refine", refine="photometric", note=f"{c.note}; --refine photometric"
        )
        for c in picks
    ]


_BUILDERS19 = {
    "rig-tolerance": _rig_tolerance,
    "rig-beyond": _rig_beyond,
    "ambiguous": _ambiguous,
    "weak-no-start": _weak_no_start,
    "interlaced": _interlaced,
    "refine": _refine,
}


_BUILDERS.update(_BUILDERS19)


#: classes whose cases are tracked sequences from a random start (the full corpus repeats them)
_SEEDED = (
    "occlusion",
    "saturation",
    "useless",
    "corruption",
    "teleport",
    "wrong-rig",
    "rig-tolerance",
    "rig-beyond",
    "ambiguous",
    "weak-no-start",
    "interlaced",
)


def corpus(quick: bool = True, classes=None, include_files: bool = True, rig: Rig | None = None) -> list[Case]:
    """The cases (frames are rendered on first access of ``case.frames``).

    quick: the CI corpus (a few frames per case, few cases per class); False adds variants.
    classes: restrict to these class names; include_files=False drops :data:`FILE_CLASSES`.
    rig: the rig of the cases built on patent-dual (every class but the README rig's and the
    bad files' one-sensor reproductions), in place of patent-dual: its grid, sensors and
    geometry, with the corpus's realistic sensor (2 DN read noise, 0.7 px defocus) and, where a
    case sets them, its own rated speed and coding.  Cases that corrupt one sensor of two need a
    rig with two sensors.
    """
    token = _BASE_RIG.set(rig)
    try:
        return _corpus(quick, classes, include_files)
    finally:
        _BASE_RIG.reset(token)


def _corpus(quick: bool, classes, include_files: bool) -> list[Case]:
    want = CLASSES if classes is None else tuple(classes)
    bad = [c for c in want if c not in _BUILDERS]
    if bad:
        raise ValueError(f"unknown hostile class {bad[0]!r} (classes: {', '.join(CLASSES)})")
    out = []
    for c in want:
        if not include_files and c in FILE_CLASSES:
            continue
        out.extend(_BUILDERS[c](quick))
        if not quick and c in _SEEDED:
            # the full corpus: the same cases from other starting poses
            for seed in (5, 9):
                for case in _BUILDERS[c](quick, seed=seed):
                    case.name += f"-seed{seed}"
                    out.append(case)
    names = [c.name for c in out]
    if len(set(names)) != len(names):
        raise AssertionError("hostile case names must be unique")
    return out


# --------------------------------------------------------------------------- on disk


def write_case(case: Case, out_dir: str | Path) -> Path:
    """Write ``case`` in the dataset layout that ``gridvision recover`` reads; returns the folder.

    ``DIR/<sensor>/<frame:06d>.png`` (a sensor folder exists if any of its frames has a file),
    ``truth.csv``, ``rig.toml`` (the rig that rendered the frames), ``dataset.json``,
    ``recover-rig.toml`` (only where recovery is given another rig) and ``case.json``.
    """
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=False)
    rig = case.rig
    for cam in rig.cameras:
        if any(cam.name in f for f in case.frames):
            (root / cam.name).mkdir()
    for i, fr in enumerate(case.frames):
        for name, v in fr.items():
            p = gio.frame_path(root, name, i)
            if isinstance(v, bytes | bytearray):
                p.write_bytes(bytes(v))
            else:
                gio.write_frame(p, v)
    gio.write_truth(root / "truth.csv", case.t_s, case.truth_R)
    gio.atomic_write_text(root / "rig.toml", rig_to_toml(rig))
    if case.recover_rig is not None:
        gio.atomic_write_text(root / "recover-rig.toml", rig_to_toml(case.recover_rig))
    n = len(case.frames)
    t_frames = case.t_s[:: case.fields]
    meta = {
        "format": gio.DATASET_FORMAT,
        "gridvision_version": __version__,
        "rig": rig.name,
        "backend": "exact",
        "frames": n,
        "frame_rate_hz": float(f"{1.0 / np.median(np.diff(t_frames)):.9g}") if n > 1 else None,
        "command": f"gridvision.tools.hostile case {case.name}",
        "sensors": [
            {
                "name": c.name,
                "width_px": c.width_px,
                "height_px": c.height_px,
                "bit_depth": c.spec.bit_depth,
                "window": str(Window.full(c.width_px, c.height_px)),
                "frame_pattern": f"{c.name}/{{frame:06d}}.png",
            }
            for c in rig.cameras
        ],
    }
    gio.atomic_write_text(root / "dataset.json", json.dumps(meta, indent=2) + "\n")
    info = {
        "name": case.name,
        "class": case.cls,
        "note": case.note,
        "init": case.init,
        "window": case.window,
        "solver": case.solver,
        "rig": "recover-rig.toml" if case.recover_rig is not None else "rig.toml",
        "expect": dataclasses.asdict(case.expect),
        "expect_text": case.expect.describe(),
    }
    gio.atomic_write_text(root / "case.json", json.dumps(info, indent=2) + "\n")
    return root


def recover_args(case: Case, case_dir: str | Path, out_csv: str | Path) -> list[str]:
    """``gridvision`` arguments (after the program name) that recover a written case."""
    d = Path(case_dir)
    rig = d / ("recover-rig.toml" if case.recover_rig is not None else "rig.toml")
    args = [
        "recover",
        str(d),
        "--rig",
        str(rig),
        "--out",
        str(out_csv),
        f"--init={case.init}",
        "--solver",
        case.solver,
        "--no-progress",
    ]
    if case.window == "full":
        args.append("--full-frame")
    if case.refine != "none":
        args += ["--refine", case.refine]
    return args


# --------------------------------------------------------------------------- in memory


@dataclass(frozen=True)
class FrameOutcome:
    """One frame's result against its truth.  ``error_deg``: total rotation error of the
    reported pose (modulo ``Expect.modulo_spin_deg``), NaN when none; ``err4``: [total, X, Y, Z]
    as the bench accumulates them (ambiguous spin-only frames modulo the grid's symmetry)."""

    frame: int
    status: str
    reason: str
    error_deg: float
    protection_deg: float
    err4: tuple = (float("nan"),) * 4
    symmetry: str = ""
    set_error_deg: float = float("nan")  # ambiguous: error modulo the set its row names

    @property
    def wrong_ambiguous(self) -> bool:
        """An ``ambiguous`` frame whose error modulo the symmetry set it names is not within its
        protection level (issue 19: ``ambiguous`` is a promise too)."""
        return self.status == "ambiguous" and not (self.set_error_deg <= self.protection_deg)

    @property
    def wrong_ok(self) -> bool:
        """An ``ok`` frame whose error is not within its protection level (a missing
        protection level is no promise, and counts)."""
        return self.status == "ok" and not (self.error_deg <= self.protection_deg)


@dataclass
class CaseRun:
    """A case's outcomes frame by frame and the seconds it took."""

    case: Case
    outcomes: list[FrameOutcome]
    seconds: float

    @property
    def violations(self) -> list[str]:
        """The expectations the run broke, in words (empty: it kept them all)."""
        return self.case.expect.violations(self.outcomes)


def _decode(v, shape) -> tuple[np.ndarray | None, str]:
    """What a reader would get from a stored frame: the array, or None and why not."""
    if v is None:
        return None, "frame file missing"
    if isinstance(v, bytes | bytearray):
        import cv2

        img = cv2.imdecode(np.frombuffer(bytes(v), np.uint8), cv2.IMREAD_UNCHANGED) if len(v) else None
        if img is None:
            return None, "not a readable image"
        v = img
    if v.ndim != 2 or v.dtype not in (np.uint8, np.uint16):
        return None, f"unsupported image {v.dtype} {v.shape}"
    if v.shape != tuple(shape):
        return None, f"wrong size {v.shape}"
    return v, ""


def run_in_memory(case: Case) -> CaseRun:
    """Recover ``case`` through :class:`gridvision.encoder.tracking.Tracker` without files, as
    ``gridvision recover`` would (a frame set with no usable image is ``bad-image`` and is not
    given to the tracker; ``init="each"`` starts a new tracker on every frame)."""
    from ..encoder.identify import spin_symmetry_deg
    from ..encoder.sequence import drive
    from ..encoder.tracking import RecoverConfig, Tracker
    from ..io.fields import ONE_EXPOSURE_MODES, interlaced_mode, row_offset, split_field
    from ..io.frames import Frame
    from ..motion.evaluate import rotation_errors_deg
    from ..motion.trajectory import truth_velocity

    rig = case.rig_for_recovery
    cfg = RecoverConfig(window=case.window, solver=case.solver, refine=case.refine)
    full = {c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras}
    init_w = None
    if case.init == "truth":
        init_R = case.truth_R[0]
        init_w = truth_velocity(case.truth_R, case.t_s)
    elif case.init in ("absolute", "each"):
        init_R = None
    else:
        init_R = cv.matrix_from_quat_wxyz(np.array([float(x) for x in case.init.split(",")]))
    sym = spin_symmetry_deg(rig.grid)
    t0 = time.perf_counter()

    mode, _ = interlaced_mode(rig)

    def frames():
        for i, fr in enumerate(case.frames):
            images, problems = {}, []
            for cam in rig.cameras:
                img, why = _decode(fr.get(cam.name), full[cam.name].shape)
                if img is None:
                    problems.append(f"{cam.name}/{i:06d}.png: {why}")
                else:
                    images[cam.name] = (img, full[cam.name])
            if mode in ONE_EXPOSURE_MODES:
                yield Frame(i, float(case.t_s[i]), images, tuple(problems))
                continue
            for k in (0, 1):  # the fields, as gridvision.io.sources.iter_frames splits them
                off = row_offset(mode, k)
                split = {n: (split_field(img, w, off), w) for n, (img, w) in images.items()}
                yield Frame(2 * i + k, float(case.t_s[2 * i + k]), split, tuple(problems))

    tracker = Tracker(rig, cfg, init_R=init_R, init_w_rad_s=init_w)
    out = []
    for step in drive(
        frames(), {"case": tracker}, fresh=(lambda _: Tracker(rig, cfg)) if case.init == "each" else None
    ):
        i, est = step.frame.index, step.estimates["case"]
        reason = est.reason
        R = est.R_stator_from_rotor
        err, err4 = float("nan"), (float("nan"),) * 4
        if R is not None:
            e = rotation_errors_deg(R[None], case.truth_R[i][None], case.expect.modulo_spin_deg)[0]
            err = float(e[0])
            spin_only = est.status == "ambiguous" and sym < 360 and "plain grid acquired without a start" in est.reason
            if est.status == "ok":
                err4 = tuple(float(x) for x in e)
            elif spin_only:
                err4 = tuple(float(x) for x in rotation_errors_deg(R[None], case.truth_R[i][None], sym)[0])
        set_err = float("nan")
        if est.status == "ambiguous" and R is not None:
            set_err = error_modulo_deg(R, case.truth_R[i], est.symmetry, rig.grid, rig.cameras[0].q_stator)
        out.append(FrameOutcome(i, est.status, reason, err, float(est.protection_deg), err4, est.symmetry, set_err))
    return CaseRun(case, out, time.perf_counter() - t0)
