"""The rig: sphere, grid, sensors and their placement as frozen dataclasses loaded from TOML
(:mod:`~gridvision.rig.spec`, re-exported here), the camera model
(:mod:`~gridvision.rig.camera`), readout windows and timing (:mod:`~gridvision.rig.window`,
:mod:`~gridvision.rig.readout`), the optics of a mounted sensor (:mod:`~gridvision.rig.optics`)
and the printed grid (:mod:`~gridvision.rig.pattern`).

May import: core.
"""

from .spec import (
    PRESETS,
    BlurSpec,
    Camera,
    CodingSpec,
    ConfigError,
    GridSpec,
    IlluminationSpec,
    NoiseSpec,
    RenderSpec,
    Rig,
    SensorSpec,
    UncertaintySpec,
    Window,
    dump_toml,
    load_rig,
    preset,
    rig_from_mapping,
    rig_to_toml,
    with_sensor_noise,
)

__all__ = [
    "UncertaintySpec",
    "PRESETS",
    "BlurSpec",
    "Camera",
    "CodingSpec",
    "ConfigError",
    "GridSpec",
    "IlluminationSpec",
    "NoiseSpec",
    "RenderSpec",
    "Rig",
    "SensorSpec",
    "Window",
    "dump_toml",
    "load_rig",
    "preset",
    "rig_from_mapping",
    "rig_to_toml",
    "with_sensor_noise",
]
