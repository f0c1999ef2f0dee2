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


def recover(folder, rig, out=None, *, init: str = "absolute", solver: str = "lsq",
            window: str = "quarter", workers: int = 1, frame_rate_hz: float | None = None,
            force: bool = False):
    """Recover orientations for every frame in ``folder`` and return them in memory:
    (summary, list of :class:`gridvision.tracking.PoseEstimate` (``.rotation`` is a scipy
    Rotation), the poses table: column name -> numpy array, as :func:`gridvision.results.table_from_csv`).

    ``out``: also write the poses there -- ``.csv`` (the recover CSV) or ``.parquet`` (needs
    pyarrow); None writes nothing.  An existing file is replaced only with ``force``.  ``rig``
    is a :class:`Rig` or a path/preset name.  For frame-by-frame use in your own loop, see
    :class:`gridvision.tracking.Tracker`.
    """
    import tempfile
    from pathlib import Path

    from . import io as _gio
    from .batch import recover_folder
    from .results import table_from_csv, write_parquet
    from .tracking import RecoverConfig as _Cfg

    if not isinstance(rig, Rig):
        rig = load_rig(rig)
    target = None if out is None else _gio.check_output_file(out, force=force)
    if target is not None and target.suffix.lower() not in (".csv", ".parquet"):
        raise ValueError(f"{target}: expected a .csv or .parquet file")
    with tempfile.TemporaryDirectory(prefix="gridvision-recover-") as tmp:
        csv_path = target if target is not None and target.suffix.lower() == ".csv" else Path(tmp) / "poses.csv"
        summary, estimates = recover_folder(folder, rig, csv_path, init=init, config=_Cfg(window=window, solver=solver),
                                            workers=workers, frame_rate_hz=frame_rate_hz)
        table = table_from_csv(csv_path)
    if target is not None and target.suffix.lower() == ".parquet":
        write_parquet(table, target)
    return summary, estimates, table


def __getattr__(name):
    if name in ("Tracker", "RecoverConfig"):
        from . import tracking

        return getattr(tracking, name)
    raise AttributeError(name)
