"""gridvision: the vision-based absolute orientation encoder of a spherical joint.

Data flows one way: rig + pose -> images -> features -> pose -> report.

* :mod:`gridvision.conventions` frames and angle conversions
* :mod:`gridvision.rig` rig, sensor and camera models (TOML)
* :mod:`gridvision.pattern` the grid and its reflectance
* :mod:`gridvision.render` exact and pyrender backends, image formation
* :mod:`gridvision.trajectory` motions
* :mod:`gridvision.dataset` writing and reading datasets
"""

from .rig import ConfigError, Rig, Window, load_rig, preset

__version__ = "0.1.0"
__all__ = ["ConfigError", "Rig", "Window", "load_rig", "preset", "__version__"]
