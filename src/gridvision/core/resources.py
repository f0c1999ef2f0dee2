"""What the machine allows: memory, CPUs, the user's umask; refusals that give the figure.

Sizes that would need more memory than the machine has are refused before anything is
allocated (:func:`check_memory`), with the bytes needed and the bytes available, so that a
typo in a duration or a sensor size is one clear error instead of a swap storm or a
``MemoryError`` traceback.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "ResourceError",
    "available_memory_bytes",
    "check_memory",
    "format_bytes",
    "usable_cpus",
    "clamp_workers",
    "umask",
    "file_mode",
    "dir_mode",
    "render_bytes",
    "TRAJECTORY_BYTES_PER_FRAME",
    "TRUTH_BYTES_PER_FRAME",
    "check_render_memory",
]

# measured peak working set (tracemalloc) of building a trajectory (constant rate, random cone,
# Table 2, slerp resampling: 150-305 bytes per frame), with a margin
TRAJECTORY_BYTES_PER_FRAME = 320
# writing truth.csv holds every row as text first (measured 1.8 kB per frame)
TRUTH_BYTES_PER_FRAME = 2048
# exact renderer, per sample (pixel x samples_per_pixel): measured peak while building it and
# rendering a pose, 240 B (plain grid) to 360 B (texture / defects / gaussian lines); kept
# between frames: 55-75 B
_RENDER_PEAK_BYTES_PER_SAMPLE = 360
_RENDER_KEPT_BYTES_PER_SAMPLE = 80
# image formation, per pixel (float32 / float64 temporaries, the output frame)
_IMAGE_BYTES_PER_PIXEL = 64


class ResourceError(ValueError):
    """A request the machine cannot serve (memory); the message gives the figures.  ``of_rig``:
    the rig's own settings (sensor sizes, samples per pixel) are what asks for it, so a caller
    that knows the rig file names it."""

    of_rig = False


def format_bytes(n: float) -> str:
    """A byte count for a person: ``1536 -> '1.5 KiB'`` (binary units)."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"  # pragma: no cover


def _cgroup_free_bytes() -> int | None:
    """Memory left under this process's cgroup limit (v2 or v1), or None when unlimited."""
    for limit, usage in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes"),
    ):
        try:
            lim = Path(limit).read_text().strip()
            if lim == "max":
                return None
            lim_b, used = int(lim), int(Path(usage).read_text().strip())
        except (OSError, ValueError):
            continue
        if lim_b >= 1 << 60:  # v1 reports "unlimited" as a huge number
            return None
        return max(0, lim_b - used)
    return None


def available_memory_bytes() -> int | None:
    """Memory this process can still get: /proc/meminfo MemAvailable (else the physical
    memory from ``os.sysconf``), capped by a cgroup limit; None when it cannot be told."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    cg = _cgroup_free_bytes()
    if cg is not None:
        avail = cg if avail is None else min(avail, cg)
    return avail


def check_memory(needed_bytes: float, what: str) -> None:
    """Refuse (:class:`ResourceError`) when ``what`` would need more than the available memory."""
    avail = available_memory_bytes()
    if avail is not None and needed_bytes > avail:
        raise ResourceError(
            f"{what} would need about {format_bytes(needed_bytes)} of memory; "
            f"{format_bytes(avail)} is available (make it smaller)"
        )


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def clamp_workers(workers: int, jobs: int) -> int:
    """``workers`` limited to the usable CPUs and to the number of jobs (at least 1)."""
    return max(1, min(int(workers), usable_cpus(), max(1, int(jobs))))


def umask() -> int:
    """The process's umask, read without leaving it changed (``/proc/self/status`` where it
    exists, which is thread-safe; else set and restore)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o077)
    os.umask(old)
    return old


def file_mode() -> int:
    """Mode of a new file as ``open`` would create it: 0o666 minus the umask."""
    return 0o666 & ~umask()


def dir_mode() -> int:
    """Mode of a new folder as ``mkdir`` would create it: 0o777 minus the umask."""
    return 0o777 & ~umask()


def render_bytes(rig, windows=None) -> int:
    """Working set of a renderer of every sensor of ``rig`` (windows: sensor -> Window; full
    frame where not named): all sensors' kept sample tables plus the largest one's peak."""
    spp = rig.render.samples_per_pixel
    sizes = []
    for c in rig.cameras:
        w = (windows or {}).get(c.name)
        h, wd = w.shape if w is not None else (c.height_px, c.width_px)
        sizes.append(h * wd)
    samples = [n * spp for n in sizes]
    return int(
        sum(samples) * _RENDER_KEPT_BYTES_PER_SAMPLE
        + max(samples) * _RENDER_PEAK_BYTES_PER_SAMPLE
        + sum(sizes) * _IMAGE_BYTES_PER_PIXEL
    )


def check_render_memory(rig, windows=None, copies: int = 1) -> None:
    """Refuse a renderer (``copies`` of it, one per worker process) that would not fit in memory."""
    sizes = []
    for c in rig.cameras:
        w = (windows or {}).get(c.name)
        h, wd = w.shape if w is not None else (c.height_px, c.width_px)
        sizes.append(f"{c.name} {wd} x {h} px")
    what = (
        f"rendering rig {rig.name!r} ({', '.join(sizes)}, {rig.render.samples_per_pixel} samples per pixel"
        + (f", {copies} worker processes" if copies > 1 else "")
        + ")"
    )
    try:
        check_memory(render_bytes(rig, windows) * copies, what)
    except ResourceError as exc:
        exc.of_rig = True
        raise
