"""gridvision: the vision-based absolute orientation encoder of a spherical joint.

Data flows one way: rig + pose -> images -> features -> pose -> report.

* :mod:`gridvision.conventions` frames and angle conversions
* :mod:`gridvision.rig` rig, sensor and camera models (TOML)
* :mod:`gridvision.pattern` the grid and its reflectance
* :mod:`gridvision.render` exact and pyrender backends, image formation
* :mod:`gridvision.trajectory` motions
* :mod:`gridvision.dataset` writing and reading datasets
"""

from .rig import ConfigError, Rig, load_rig, preset
from .window import Window

__version__ = "0.1.0"
__all__ = ["ConfigError", "Rig", "Window", "load_rig", "preset", "recover", "Tracker",
           "RecoverConfig", "__version__"]


def recover(folder, rig, out_csv, *, init: str = "absolute", solver: str = "lsq",
            window: str = "quarter", workers: int = 1, frame_rate_hz: float | None = None):
    """Recover orientations for every frame in ``folder`` (the render layout) and write
    ``out_csv``; returns (summary, list of :class:`gridvision.tracking.PoseEstimate`).

    ``rig`` is a :class:`Rig` or a path/preset name.  For frame-by-frame use in your own loop,
    see :class:`gridvision.tracking.Tracker`.
    """
    from .batch import recover_folder
    from .tracking import RecoverConfig as _Cfg

    if not isinstance(rig, Rig):
        rig = load_rig(rig)
    return recover_folder(folder, rig, out_csv, init=init, config=_Cfg(window=window, solver=solver),
                          workers=workers, frame_rate_hz=frame_rate_hz)


def __getattr__(name):
    if name in ("Tracker", "RecoverConfig"):
        from . import tracking

        return getattr(tracking, name)
    raise AttributeError(name)
