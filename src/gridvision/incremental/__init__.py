"""The paper's dual optical-sensor incremental encoder: kinematics, count model and recovery
(:mod:`~gridvision.incremental.model`, re-exported here), optical-mouse sensor emulation
(:mod:`~gridvision.incremental.mousesensor`), the paper's experiments
(:mod:`~gridvision.incremental.paperstudy`) and fusion with the grid encoder
(:mod:`~gridvision.incremental.fusion`).

May import: core, rig, io, motion.
"""

from .model import (
    COUNTS_COLUMNS,
    MODES,
    CountModel,
    IncrementalResult,
    IncrementalSpec,
    angular_rates,
    cycle_frames,
    forward,
    forward_matrix,
    integrate_counts,
    inverse,
    paper_step,
    read_counts,
    shaft_angles,
    simulate_counts,
    universal_joint_out,
    write_counts,
)

__all__ = [
    "IncrementalSpec",
    "forward_matrix",
    "forward",
    "inverse",
    "shaft_angles",
    "paper_step",
    "universal_joint_out",
    "angular_rates",
    "CountModel",
    "simulate_counts",
    "cycle_frames",
    "integrate_counts",
    "IncrementalResult",
    "MODES",
    "COUNTS_COLUMNS",
    "read_counts",
    "write_counts",
]
