"""The patent's VR spherical motor: model, torque and allocation (:mod:`~gridvision.motor.model`,
re-exported here), its compiled kernels (:mod:`~gridvision.motor.kernels`,
:mod:`~gridvision.motor.rotor`) and the closed loop with the encoder in it
(:mod:`~gridvision.motor.sim`).

May import: core, rig, io, motion, render, encoder.
"""

from .model import (
    CLAMPS,
    METHODS,
    MOTOR_PRESETS,
    MU0_H_PER_M,
    PATENT_REASONS,
    POLYHEDRA,
    Allocation,
    AllocationBatch,
    MotorSpec,
    PermeanceSpec,
    RotorPolesSpec,
    StatorPolesSpec,
    allocate,
    allocate_many,
    coenergy_J,
    energy_lower_bound,
    flux_balance_weights,
    in_cone,
    load_motor,
    motor_from_mapping,
    motor_preset,
    motor_to_json_dict,
    motor_to_toml,
    permeance_H,
    permeance_table_angles_rad,
    pole_angles_rad,
    polyhedron_vertices,
    principal_control_vector,
    rotor_poles_stator,
    shaft_inclination_rad,
    torque_matrices,
    torque_Nm,
)

__all__ = ["MOTOR_PRESETS", "METHODS", "CLAMPS", "POLYHEDRA", "MU0_H_PER_M", "StatorPolesSpec",
    "RotorPolesSpec", "PermeanceSpec", "MotorSpec", "load_motor", "motor_preset", "motor_from_mapping",
    "motor_to_toml", "motor_to_json_dict", "permeance_table_angles_rad", "polyhedron_vertices",
    "permeance_H", "rotor_poles_stator", "pole_angles_rad", "flux_balance_weights", "coenergy_J",
    "torque_Nm", "torque_matrices", "shaft_inclination_rad", "in_cone", "principal_control_vector",
    "energy_lower_bound", "Allocation", "AllocationBatch", "allocate", "allocate_many", "PATENT_REASONS"]
