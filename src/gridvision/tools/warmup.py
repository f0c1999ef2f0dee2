"""Compile the numba kernels once, ahead of the first real command (``gridvision warmup``).

The compiled inner loops of tracking and rendering (:mod:`gridvision.core.kernels`) and of the motor
(:mod:`gridvision.motor.kernels`, :mod:`gridvision.motor.rotor`) are compiled by
numba on first use and cached on disk (``cache=True``: next to the package's sources in
``__pycache__``, or under ``NUMBA_CACHE_DIR``).  Without a cache the first command would spend
tens of seconds compiling in silence.  :func:`warm_up` runs every kernel once with each
argument type recovery and rendering pass it -- 8- and 16-bit and float frames, whole frames and
readout windows, both solvers, acquisition, the compiled and the numpy image formation, the motor's
allocations and its integrator -- so that
later commands only load the cache.  ``./run``'s install step calls it (``gridvision warmup``);
after a ``pip install`` run it once yourself.  It is idempotent: with a warm cache it takes a
second or two.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["warm_up", "cache_dir"]


def cache_dir() -> str:
    """Where numba keeps the kernels' cache: ``NUMBA_CACHE_DIR`` if set, else the package's
    ``__pycache__`` (numba falls back to a user-wide directory when that is not writable)."""
    import os
    from pathlib import Path

    from numba.core.config import CACHE_DIR

    return CACHE_DIR or os.environ.get("NUMBA_CACHE_DIR") or str(Path(__file__).parent / "__pycache__")


def warm_up() -> float:
    """Compile (or load from numba's on-disk cache) every kernel of tracking, rendering and the
    motor for the argument types they are called with; returns the seconds it took."""
    from ..core import kernels as k
    from ..encoder import extract, judge, solvers
    from ..encoder.sequence import drive
    from ..encoder.tracking import RecoverConfig, Tracker
    from ..motion.trajectory import constant_rate
    from ..render import RigRenderer
    from ..render.frames import rendered
    from ..rig.readout import quarter_window
    from ..rig.spec import preset, with_sensor_noise

    t0 = time.perf_counter()
    base = preset("patent-dual")
    noisy = with_sensor_noise(base)
    # rendering: the compiled plain-grid pass and formation, a readout window, the noisy formation
    R0 = np.eye(3)
    RigRenderer(base).render(R0)
    RigRenderer(base, windows={"Q1": quarter_window(base.sensors[0])}).render(R0)
    cam0 = base.cameras[0]
    ones = np.ones((3, 4), np.float32)
    k.expose(ones, ones, ones, 4095.0, 0.0, np.empty((3, 4), np.uint16))
    # tracking: a few frames of a slow turn, tracked (quarter window and full frame, both solvers)
    # and acquired without a start
    traj = constant_rate((1.0, 0.0, 0.0), 30.0, 0.1, 30.0)
    frames = list(rendered(noisy, traj))
    for window in ("quarter", "full"):
        for solver in ("lsq", "patent"):
            trk = Tracker(noisy, RecoverConfig(window=window, solver=solver), init_R=traj.R_stator_from_rotor[0])
            for _ in drive(frames, {"t": trk}):
                pass
    for _ in drive(frames[:1], {"a": Tracker(noisy)}):
        pass
    # 16-bit and float frames, whole and windowed, through the measurement
    img8, full = frames[0].images[cam0.name]
    win = quarter_window(base.sensors[0])
    R = traj.R_stator_from_rotor[0]
    g = base.grid
    for img, depth in ((img8.astype(np.uint16) * 16, 12), (extract.normalise_image(img8, 8), None)):
        for w in (full, win):
            lp = extract.measure_lines(img, w, cam0, R, g, base.radius_mm, 3.0, 3.4, image_window=full, bit_depth=depth)
    extract.count_nodes(lp, g.n_beta_lines)
    # frames that arrive read-only (memory-mapped files), whole and windowed
    for img in (img8, img8.astype(np.uint16)):
        ro = img.copy()
        ro.flags.writeable = False
        for a in (ro, ro[win.slices]):
            k.fractions(a, np.float32(1.0))
    # the public numpy-facing wrappers
    obs = solvers.LineObservations(
        lp.d_stator, lp.family, lp.index, lp.mm_per_px, np.zeros(len(lp), np.int64), lp.edge, lp.frac
    )
    r, H, _ = solvers.normal_equations(R, obs, g, base.radius_mm, 0.5, np.ones(len(lp), bool))
    solvers.residuals_px(R, obs, g, base.radius_mm)
    judge.protection_rad(H, r, judge.Thresholds())
    judge.local_scatter_px(r, lp.index, lp.frac, np.ones(len(lp), bool))
    # a lens's inverse (rigs with distortion: rendering, calibration, the rig term of protection)
    k.undistort_points(np.zeros((1, 2)), 1, np.zeros(5), 20)
    # the profile line fit's model pixel (recover --line-fit profile, calibrate's blur estimate)
    x2 = np.zeros((2, 3))
    k.profile_ink(x2, np.ones((2, 1)), np.ones((2, 1)), np.ones((2, 1)), x2, np.ones(3), 0.0)
    _warm_motor()
    return time.perf_counter() - t0


def _warm_motor() -> None:
    """The motor's compiled kernels (:mod:`gridvision.motor.kernels`, :mod:`gridvision.motor.rotor`):
    one allocation of each kind and a few integrator steps of the closed loop."""
    from ..motor import sim as ms
    from ..motor.model import MOTOR_PRESETS, allocate, allocate_many, load_motor

    R = np.eye(3)
    tau = np.array([0.3, -0.2, 0.1])
    for name in MOTOR_PRESETS:
        m = load_motor(name)
        allocate(m, R, tau, method="patent")
        allocate(m, R, tau, method="patent", clamp="scale")
        allocate_many(m, np.repeat(R[None], 4, 0), np.repeat(tau[None], 4, 0), method="patent")
        act = ms.motor_actuator(m)
        act(R, tau)
        plant = ms.RotorPlant.from_motor(m)
        ms.propagate(plant, R, np.zeros(3), tau, 0.002, 0.001)
