"""Files and frames: the dataset layout, truth tables, frame files and atomic writes
(:mod:`~gridvision.io.files`, re-exported here), the one frame type
(:mod:`~gridvision.io.frames`), frame sources of any camera on disk
(:mod:`~gridvision.io.sources`), interlaced frames split into their fields
(:mod:`~gridvision.io.fields`) and result tables (:mod:`~gridvision.io.results`).

May import: core, rig.
"""

from .files import (
    CHANNEL_SHIFT_MARGIN,
    DATASET_FORMAT,
    TRUTH_COLUMNS,
    FrameError,
    atomic_write_text,
    check_output_dir,
    check_output_file,
    csv_text,
    frame_from_array,
    frame_path,
    read_dataset_meta,
    read_frame,
    read_timestamps,
    read_truth,
    staged_directory,
    to_bit_depth,
    truth_rows,
    write_frame,
    write_truth,
)
from .frames import Frame

__all__ = [
    "CHANNEL_SHIFT_MARGIN",
    "DATASET_FORMAT",
    "TRUTH_COLUMNS",
    "FrameError",
    "atomic_write_text",
    "check_output_dir",
    "check_output_file",
    "csv_text",
    "frame_from_array",
    "frame_path",
    "read_dataset_meta",
    "read_frame",
    "read_timestamps",
    "read_truth",
    "staged_directory",
    "to_bit_depth",
    "truth_rows",
    "write_frame",
    "write_truth",
    "Frame",
]
