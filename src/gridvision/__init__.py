"""gridvision: the vision-based absolute orientation encoder of a spherical joint.

Data flows one way: **rig + pose -> images -> features -> pose -> report or stream**, and so do
the subpackages, each owning one stage (its docstring says what it may import;
``tests/test_layering.py`` holds it):

==========================  ==============================================================
:mod:`gridvision.core`      conventions (frames, angles), TOML config, resources, kernels
:mod:`gridvision.rig`       rig, sensors, camera model, readout window and timing, the grid
:mod:`gridvision.io`        dataset files, the frame type, frame sources on disk, results
:mod:`gridvision.motion`    trajectories, errors against truth, figures
:mod:`gridvision.render`    exact and pyrender backends, image formation, datasets, printout
:mod:`gridvision.encoder`   extract, identify, solve, judge, track, drive, batch recover
:mod:`gridvision.calibrate` bundle adjustment of a real rig and its report
:mod:`gridvision.incremental` the paper's optical-sensor encoder, its study, fusion
:mod:`gridvision.live`      cameras to poses on streams, in real time
:mod:`gridvision.limit`     the Cramér-Rao bound of a rig
:mod:`gridvision.motor`     the patent's spherical motor and the closed loop
:mod:`gridvision.tools`     bench, report, sweep, cluster, hostile corpus, compare, inspect
:mod:`gridvision.cli`       the ``gridvision`` command, a thin shell over the above
==========================  ==============================================================

The names a user needs most are importable from here: :class:`Rig`, :func:`load_rig`,
:func:`preset`, :class:`Window`, :class:`Tracker`, :class:`RecoverConfig`,
:class:`PoseEstimate`, :class:`RigRenderer`, :class:`Frame`, :func:`recover`.  The flat module
names of gridvision 0.1 (``gridvision.tracking``, ``gridvision.camera``, ...) still import,
as aliases of their new homes (:data:`MOVED`), with a DeprecationWarning.
"""

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

from .core.version import __version__
from .rig.spec import ConfigError, Rig, load_rig, preset
from .rig.window import Window

__all__ = [
    "ConfigError",
    "Rig",
    "Window",
    "load_rig",
    "preset",
    "recover",
    "Tracker",
    "RecoverConfig",
    "PoseEstimate",
    "RigRenderer",
    "Frame",
    "MOVED",
    "__version__",
]

#: old flat module name -> its home since the subpackages (gridvision 0.2)
MOVED = {
    "conventions": "core.conventions",
    "camera": "rig.camera",
    "window": "rig.window",
    "readout": "rig.readout",
    "optics": "rig.optics",
    "pattern": "rig.pattern",
    "results": "io.results",
    "sources": "io.sources",
    "trajectory": "motion.trajectory",
    "evaluate": "motion.evaluate",
    "plots": "motion.plots",
    "printout": "render.printout",
    "dataset": "render.dataset",
    "extract": "encoder.extract",
    "identify": "encoder.identify",
    "solvers": "encoder.solvers",
    "patent": "encoder.patent",
    "judge": "encoder.judge",
    "tracking": "encoder.tracking",
    "sequence": "encoder.sequence",
    "batch": "encoder.batch",
    "calreport": "calibrate.report",
    "mousesensor": "incremental.mousesensor",
    "paperstudy": "incremental.paperstudy",
    "fusion": "incremental.fusion",
    "motorsim": "motor.sim",
    "bench": "tools.bench",
    "report": "tools.report",
    "sweep": "tools.sweep",
    "cluster": "tools.cluster",
    "hostile": "tools.hostile",
    "compare": "tools.compare",
    "overlay": "tools.overlay",
    "demo": "tools.demo",
    "warmup": "tools.warmup",
    "paramdoc": "tools.paramdoc",
}

_LAZY = {
    "Tracker": "encoder.tracking",
    "RecoverConfig": "encoder.tracking",
    "PoseEstimate": "encoder.tracking",
    "RigRenderer": "render",
    "Frame": "io.frames",
}
_SUBPACKAGES = (
    "core",
    "rig",
    "io",
    "motion",
    "render",
    "encoder",
    "calibrate",
    "incremental",
    "live",
    "motor",
    "tools",
    "cli",
)


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """``import gridvision.tracking`` (a 0.1 name) gives the module at its new home."""

    def find_spec(self, fullname, path=None, target=None):
        head, _, tail = fullname.partition(".")
        if head != __name__ or tail not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        new = f"{__name__}.{MOVED[spec.name.partition('.')[2]]}"
        warnings.warn(f"{spec.name} moved to {new}", DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module):
        pass


if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
    sys.meta_path.append(_MovedModules())


def recover(
    folder,
    rig,
    out=None,
    *,
    init: str = "absolute",
    solver: str = "lsq",
    window: str = "quarter",
    workers: int = 1,
    frame_rate_hz: float | None = None,
    force: bool = False,
):
    """Recover orientations for every frame in ``folder`` and return them in memory:
    (summary, list of :class:`gridvision.encoder.tracking.PoseEstimate` (``.rotation`` is a scipy
    Rotation), the poses table: column name -> numpy array, as :func:`gridvision.io.results.table_from_csv`).

    ``out``: also write the poses there -- ``.csv`` (the recover CSV) or ``.parquet`` (needs
    pyarrow); None writes nothing.  An existing file is replaced only with ``force``.  ``rig``
    is a :class:`Rig` or a path/preset name.  For frame-by-frame use in your own loop, see
    :class:`gridvision.encoder.tracking.Tracker`.
    """
    import tempfile
    from pathlib import Path

    from .encoder.batch import recover_folder
    from .encoder.tracking import RecoverConfig as _Cfg
    from .io import files as _gio
    from .io.results import table_from_csv, write_parquet

    if not isinstance(rig, Rig):
        rig = load_rig(rig)
    target = None if out is None else _gio.check_output_file(out, force=force)
    if target is not None and target.suffix.lower() not in (".csv", ".parquet"):
        raise ValueError(f"{target}: expected a .csv or .parquet file")
    with tempfile.TemporaryDirectory(prefix="gridvision-recover-") as tmp:
        csv_path = target if target is not None and target.suffix.lower() == ".csv" else Path(tmp) / "poses.csv"
        summary, estimates = recover_folder(
            folder,
            rig,
            csv_path,
            init=init,
            config=_Cfg(window=window, solver=solver),
            workers=workers,
            frame_rate_hz=frame_rate_hz,
        )
        table = table_from_csv(csv_path)
    if target is not None and target.suffix.lower() == ".parquet":
        write_parquet(table, target)
    return summary, estimates, table


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    if name in _SUBPACKAGES or name in MOVED:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
