"""Generating synthetic datasets: rig + trajectory -> frames + truth (library API of
``gridvision render``)."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .. import io as gio
from ..core import resources as _resources
from ..core.resources import TRUTH_BYTES_PER_FRAME, check_memory, check_render_memory, clamp_workers, render_bytes
from ..core.version import __version__
from ..motion.trajectory import Trajectory
from ..rig import Rig, rig_to_toml
from ..rig.uncertainty import EXACT
from ..rig.window import Window

__all__ = ["render_dataset", "RenderSummary"]


@dataclass(frozen=True)
class RenderSummary:
    """What :func:`render_dataset` wrote: the folder, frames, sensors, seconds."""

    out_dir: Path
    frames: int
    sensors: tuple[str, ...]
    seconds: float
    workers: int = 1  # processes used (after clamping to CPUs and chunks)


_WORKER: dict = {}


def _init_worker(rig: Rig, backend: str, windows: dict, traj: Trajectory, root: str):
    from . import RigRenderer

    _WORKER.update(renderer=RigRenderer(rig, backend, windows), traj=traj, root=Path(root), rig=rig)


def _init_pool_worker(*args):
    """:func:`_init_worker` in a pool's worker process, which leaves Ctrl-C to the parent."""
    from ..core.interrupt import ignore_sigint

    ignore_sigint()
    _init_worker(*args)


def _render_chunk(indices: list[int]) -> int:
    r, traj, root, rig = (_WORKER[k] for k in ("renderer", "traj", "root", "rig"))
    for i in indices:
        poses = traj.exposure_poses(i, rig.blur.exposure_s, rig.blur.motion_samples)
        for name, img in r.render(poses, frame_index=i).items():
            gio.write_frame(gio.frame_path(root, name, i), img)
    return len(indices)


#: in a Dask worker (:func:`_render_encoded`): the renderer of the last (rig, backend, windows)
_ENGINE_RENDERER: dict = {}


def _render_encoded(rig: Rig, backend: str, windows: dict, frames: list) -> list:
    """A chunk of frames on an engine's worker: ``frames`` = [(index, exposure poses)] ->
    [(index, {sensor: PNG bytes})] (encoded as :func:`gridvision.io.write_frame` writes them)."""
    import cv2

    key = (rig, backend, tuple(sorted(windows.items())))
    if key not in _ENGINE_RENDERER:
        from . import RigRenderer

        for old in _ENGINE_RENDERER.values():
            old.close()
        _ENGINE_RENDERER.clear()
        _ENGINE_RENDERER[key] = RigRenderer(rig, backend, windows)
    r = _ENGINE_RENDERER[key]
    out = []
    for i, poses in frames:
        enc = {}
        for name, img in r.render(poses, frame_index=i).items():
            ok, buf = cv2.imencode(".png", img)
            if not ok:
                raise OSError(f"frame {i} of {name}: could not encode PNG")
            enc[name] = buf.tobytes()
        out.append((i, enc))
    return out


def render_workers(rig: Rig, windows: Mapping[str, Window], workers: int, chunks: int) -> int:
    """Processes for a render: no more than the usable CPUs, the chunks of frames, or the
    renderers that fit in memory; a renderer that does not fit even once is refused
    (:class:`gridvision.core.resources.ResourceError`, with the figures)."""
    workers = clamp_workers(workers, chunks)
    all_windows = {**{c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras}, **dict(windows)}
    avail = _resources.available_memory_bytes()
    if avail is not None and workers > 1:
        workers = max(1, min(workers, int(avail // max(1, render_bytes(rig, all_windows)))))
    check_render_memory(rig, all_windows, copies=workers)
    return workers


def render_dataset(
    rig: Rig,
    trajectory: Trajectory,
    out_dir: str | Path,
    *,
    backend: str = "exact",
    windows: Mapping[str, Window] | None = None,
    workers: int = 1,
    force: bool = False,
    progress: bool = False,
    command: str = "",
    engine=None,
) -> RenderSummary:
    """Render every frame of ``trajectory`` for every sensor of ``rig`` into ``out_dir``.

    The folder is built under a temporary name and renamed into place when complete
    (:func:`gridvision.io.staged_directory`); frames are rendered in parallel over ``workers``
    processes, each with its own renderer; noise is seeded per (frame, sensor), so the result
    does not depend on ``workers``.  ``workers`` is clamped to the usable CPUs, to the
    number of 16-frame chunks and to the renderers that fit in memory; a size that would not
    fit in memory even once is refused up front
    (:class:`gridvision.core.resources.ResourceError`, with the figures).

    ``engine``: a :class:`gridvision.tools.cluster.Engine` (Dask) renders chunks of 64 frames on its
    workers (``workers`` is then unused); they send back the encoded PNGs, which this process
    writes, so the workers need not see ``out_dir``.
    """
    import time

    t0 = time.perf_counter()
    windows = dict(windows or {})
    names = tuple(c.name for c in rig.cameras)
    for name, w in windows.items():
        if name not in names:
            raise ValueError(f"window for unknown sensor {name!r} (sensors: {', '.join(names)})")
        cam = rig.camera(name)
        w.check_fits(cam.width_px, cam.height_px, f"window for {name}")
    n = len(trajectory)
    chunks = [list(range(i, min(n, i + 16))) for i in range(0, n, 16)]
    check_memory(n * TRUTH_BYTES_PER_FRAME, f"writing the truth table of {n} frames")
    if engine is not None:
        check_render_memory(rig, {**{c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras}, **windows})
        workers = engine.workers
    else:
        workers = render_workers(rig, windows, workers, len(chunks))
    with gio.staged_directory(out_dir, force=force) as tmp:
        for name in names:
            (tmp / name).mkdir()
        bar = _progress(n, progress and engine is None)
        if engine is not None:
            e, k = rig.blur.exposure_s, rig.blur.motion_samples
            jobs = (
                [(i, trajectory.exposure_poses(i, e, k)) for i in range(a, min(n, a + 64))] for a in range(0, n, 64)
            )
            for done in engine.map_ordered(
                _render_encoded,
                ((j,) for j in jobs),
                name="render-chunk",
                shared=(rig, backend, windows),
                ordered=False,
            ):
                for i, enc in done:
                    for name, data in enc.items():
                        gio.frame_path(tmp, name, i).write_bytes(data)
        elif workers <= 1:
            _init_worker(rig, backend, windows, trajectory, str(tmp))
            try:
                for c in chunks:
                    bar.update(_render_chunk(c))
            finally:
                _WORKER.pop("renderer").close()
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(
                workers, initializer=_init_pool_worker, initargs=(rig, backend, windows, trajectory, str(tmp))
            ) as pool:
                for done in pool.imap_unordered(_render_chunk, chunks):
                    bar.update(done)
        bar.close()
        gio.write_truth(tmp / "truth.csv", trajectory.t_s, trajectory.R_stator_from_rotor, trajectory.label)
        # the rig a render writes is its frames' truth: exact (gridvision.rig.uncertainty)
        gio.atomic_write_text(tmp / "rig.toml", rig_to_toml(dataclasses.replace(rig, uncertainty=EXACT)))
        gio.atomic_write_text(tmp / "schema.md", resources.files("gridvision").joinpath("schema.md").read_text())
        full = {c.name: Window.full(c.width_px, c.height_px) for c in rig.cameras}
        meta = {
            "format": gio.DATASET_FORMAT,
            "gridvision_version": __version__,
            "rig": rig.name,
            "backend": backend,
            "frames": n,
            # 9 significant digits, as t_s is written: 30.0, not 1 / 0.0333... = 30.000000000000107
            "frame_rate_hz": float(f"{1.0 / np.median(np.diff(trajectory.t_s)):.9g}") if n > 1 else None,
            "command": command,
            "sensors": [
                {
                    "name": c.name,
                    "width_px": c.width_px,
                    "height_px": c.height_px,
                    "bit_depth": c.spec.bit_depth,
                    "window": str(windows.get(c.name, full[c.name])),
                    "frame_pattern": f"{c.name}/{{frame:06d}}.png",
                }
                for c in rig.cameras
            ],
        }
        # allow_nan=False: dataset.json is strict JSON (the trajectory's times are finite)
        gio.atomic_write_text(tmp / "dataset.json", json.dumps(meta, indent=2, allow_nan=False) + "\n")
    return RenderSummary(Path(out_dir), n, names, time.perf_counter() - t0, workers)


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass


def _progress(total: int, enabled: bool):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", file=sys.stderr, disable=None)
