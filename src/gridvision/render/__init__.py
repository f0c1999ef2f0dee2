"""Rendering: what the rig's CCDs see of the grid sphere at a pose.

Two backends produce mean reflectance per pixel: ``exact`` (analytic ray tracing, the accuracy
reference, default) and ``pyrender`` (a textured trimesh UV sphere rendered offscreen with
OpenGL, for scene realism).  Both feed the same image formation
(:mod:`gridvision.render.imaging`).

>>> from gridvision import load_rig, render
>>> rig = load_rig("patent-dual")
>>> r = render.RigRenderer(rig)
>>> frames = r.render(np.eye(3), frame_index=0)   # {"Q1": (165, 192) uint8, "Q2": ...}

Also here: the dataset writer (:mod:`~gridvision.render.dataset`), rendered frame sequences
(:mod:`~gridvision.render.frames`) and the printable pattern (:mod:`~gridvision.render.printout`).

May import: core, rig, io, motion.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..core.conventions import as_rotation_matrix
from ..core.resources import check_render_memory
from ..rig.spec import Rig
from ..rig.window import Window
from .exact import ExactRenderer
from .imaging import ImageFormation, frame_rng

__all__ = ["RigRenderer", "ExactRenderer", "ImageFormation", "BACKENDS"]

BACKENDS = ("exact", "pyrender")


class RigRenderer:
    """Renders every sensor of a rig (or a subset of windows) with one backend.

    Parameters
    ----------
    rig : Rig
    backend : {"exact", "pyrender"}
    windows : mapping of sensor name -> Window, optional
        Readout windows; sensors not named render the full frame.
    """

    def __init__(self, rig: Rig, backend: str = "exact", windows: Mapping[str, Window] | None = None):
        if backend not in BACKENDS:
            raise ValueError(f"backend {backend!r}: choose one of {', '.join(BACKENDS)}")
        windows = dict(windows or {})
        unknown = set(windows) - {c.name for c in rig.cameras}
        if unknown:
            raise ValueError(f"window for unknown sensor {sorted(unknown)[0]!r}")
        self.rig = rig
        self.backend = backend
        self.windows = {c.name: windows.get(c.name, Window.full(c.width_px, c.height_px)) for c in rig.cameras}
        # refuse up front (with the figure) a size that would not fit in memory
        check_render_memory(rig, self.windows)
        if backend == "exact":
            self._geom = [ExactRenderer(rig, c, self.windows[c.name]) for c in rig.cameras]
        else:
            from .mesh import MeshRenderer

            self._geom = [MeshRenderer(rig, c, self.windows[c.name]) for c in rig.cameras]
        self._form = [ImageFormation(rig, c, self.windows[c.name]) for c in rig.cameras]

    def reflectance(self, R_stator_from_rotor: np.ndarray) -> dict[str, np.ndarray]:
        """Mean reflectance per pixel of each sensor window at one or several poses.

        ``R_stator_from_rotor``: ``(3, 3)`` or ``(n, 3, 3)`` matrices or a scipy ``Rotation``
        (single or stacked); several poses (the exposure of a moving rotor) are averaged, which
        is motion blur.
        """
        Rs = as_rotation_matrix(R_stator_from_rotor, "R_stator_from_rotor").reshape(-1, 3, 3)
        out = {}
        for cam, geom in zip(self.rig.cameras, self._geom):
            acc = geom.reflectance(Rs[0]).copy()
            for R in Rs[1:]:
                acc += geom.reflectance(R)
            out[cam.name] = acc / np.float32(len(Rs))
        return out

    def render(self, R_stator_from_rotor: np.ndarray, frame_index: int = 0) -> dict[str, np.ndarray]:
        """Digital frames ``{sensor: (h, w) uint8|uint16}`` at a pose (or exposure poses; a
        matrix or a scipy ``Rotation``, see :meth:`reflectance`)."""
        refl = self.reflectance(R_stator_from_rotor)
        out = {}
        for s, (cam, form) in enumerate(zip(self.rig.cameras, self._form)):
            rng = frame_rng(self.rig.noise.seed, frame_index, s)
            out[cam.name] = form(refl[cam.name], rng)
        return out

    def close(self):
        """Release the backend's resources (the OpenGL context of pyrender)."""
        for g in self._geom:
            close = getattr(g, "close", None)
            if close:
                close()
