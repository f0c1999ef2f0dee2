"""Recovery results in memory and as files: a column table of a poses CSV (the writer is
:func:`gridvision.encoder.batch.recover_folder`), and Parquet (pyarrow, the ``cluster`` extra).

A table is a dict of column name -> numpy array, in the poses CSV's column order
(``docs/schema.md``): numbers as float64 (NaN where the CSV cell is empty), ``frame`` as int64,
text columns (``status``, ``reason``, ``identity``, ...) as str arrays.
"""

from __future__ import annotations

import csv
import io
import os
import tempfile
from pathlib import Path

import numpy as np

from ..core.resources import file_mode

__all__ = ["table_from_csv", "write_parquet", "read_parquet", "TEXT_COLUMNS"]

#: the poses CSV's text columns (docs/schema.md); ``window_*`` and ``element_*`` are text too
TEXT_COLUMNS = ("status", "reason", "identity", "solver", "label", "symmetry", "refine")


def table_from_csv(path: str | Path) -> dict:
    """The poses CSV at ``path`` as a column table (module docstring)."""
    path = Path(path)
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
        if not rows:
            fh.seek(0)
            header = next(csv.reader(fh), [])
            return {h: np.zeros(0) for h in header}
    out = {}
    for col in rows[0]:
        vals = [r[col] for r in rows]
        if col in TEXT_COLUMNS or col.startswith("window"):
            out[col] = np.array(vals, dtype=str)
        elif col == "frame":
            out[col] = np.array([int(v) for v in vals], dtype=np.int64)
        else:
            try:
                out[col] = np.array([float(v) if v not in ("", "n/a") else np.nan for v in vals])
            except ValueError:
                out[col] = np.array(vals, dtype=str)
    return out


def _pyarrow():
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError:
        raise ImportError("Parquet needs pyarrow: pip install 'gridvision[parquet]'") from None
    return pyarrow


def write_parquet(table: dict, path: str | Path) -> Path:
    """Write a column table as Parquet, atomically (a temporary file renamed into place; the
    file gets the user's umask)."""
    pa = _pyarrow()
    path = Path(path)
    t = pa.table({k: pa.array(np.asarray(v)) for k, v in table.items()})
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as fh:
            buf = io.BytesIO()
            pa.parquet.write_table(t, buf)
            fh.write(buf.getvalue())
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_parquet(path: str | Path) -> dict:
    """A Parquet file written by :func:`write_parquet` as a column table."""
    pa = _pyarrow()
    t = pa.parquet.read_table(str(path))
    return {name: t.column(name).to_numpy(zero_copy_only=False) for name in t.column_names}
