"""Comparing any two pose files by time (library API of ``gridvision compare``).

A *pose file* is a CSV with ``t_s`` (s) and one set of orientation columns of
R_stator_from_rotor, found by header (``gridvision.motion.trajectory.CSV_CONVENTIONS``): the grid
encoder's poses CSV (``gridvision recover``: a ``status`` per row, orientation columns empty when
there is no pose, ``protection_deg``, ``spin_ambiguity_deg``; ``docs/schema.md``), the incremental
encoder's (``gridvision incremental recover``: one row per computer cycle), a fused estimate, or
a ``truth.csv``.  Where a file holds several conventions (the poses CSV and ``truth.csv`` hold the
quaternion and both angle sets) the first of quaternion, rotation vector, the patent's angles,
the paper's angles is read: the quaternion is the exact one.

Alignment is by time, not by row: the truth is interpolated at each pose's ``t_s`` by slerp
between its two neighbouring rows (exact where the times coincide, as for frames rendered with
that truth), so 10,071 incremental-encoder cycles compare with a truth of 70,501 sensor frames;
poses outside the truth's time span are not compared (counted).

Errors of an estimate R_est against the interpolated truth R_true, degrees:

* ``total``: the angle of R_est R_true^T (``scipy.spatial.transform.Rotation.magnitude``);
* ``about_x/y/z``: the components of its rotation vector about stator X, Y, Z (signed);
* the paper's ``phi_x, phi_y, phi_z`` (Lee & Zhou eq. 10) and the patent's ``A, Phi, Theta, spin``
  (patent eq. 1-2): estimate minus truth, wrapped to [-180, 180) so that a spin of 179 deg
  against -179 deg is 2 deg, not 358.

With ``modulo_spin`` an ``ambiguous`` row whose ``spin_ambiguity_deg`` is s > 0 (a plain grid
acquired without a start) is compared as the nearest of R_est Rot_u(m s), the poses its images
cannot tell apart.  Statistics are per status (``ok``, ``ambiguous``, ``lost``, ``bad-image``;
``unjudged`` for files without a status column) and over all rows; rows without a pose are
counted.  **wrong-ok**: ``ok`` rows whose total error exceeds their ``protection_deg`` (or that
have none), where the poses file has that column.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..core import conventions as cv
from ..core.config import ConfigError
from ..motion.trajectory import CSV_CONVENTIONS, matrix_from_columns, read_csv_rows

__all__ = [
    "PoseTable",
    "Comparison",
    "ERROR_COLUMNS",
    "STATUS_ORDER",
    "read_pose_table",
    "compare_poses",
    "compare_files",
    "summary_lines",
    "errors_csv_text",
    "summary_json",
    "plot_errors_over_time",
    "plot_error_histogram",
    "wrap_deg",
]

#: the orientation conventions in the order they are preferred when a file holds several
PREFERENCE = ("quaternion", "rotvec", "patent", "paper", "euler")

#: statuses in the order they are reported; ``unjudged``: a file without a status column
STATUS_ORDER = ("ok", "ambiguous", "lost", "bad-image", "unjudged")

#: per-row error columns, deg (see the module docstring)
ERROR_COLUMNS = (
    "err_total_deg",
    "err_about_x_deg",
    "err_about_y_deg",
    "err_about_z_deg",
    "err_phi_x_deg",
    "err_phi_y_deg",
    "err_phi_z_deg",
    "err_A_deg",
    "err_Phi_deg",
    "err_Theta_deg",
    "err_spin_deg",
)

#: what each error column is called in tables and plots
DOF_LABELS = {
    "err_total_deg": "total",
    "err_about_x_deg": "about X",
    "err_about_y_deg": "about Y",
    "err_about_z_deg": "about Z",
    "err_phi_x_deg": "phi_X",
    "err_phi_y_deg": "phi_Y",
    "err_phi_z_deg": "phi_z",
    "err_A_deg": "A",
    "err_Phi_deg": "Phi",
    "err_Theta_deg": "Theta",
    "err_spin_deg": "spin",
}

#: a pose time within this of the truth's first or last time is taken as that time (s): both are
#: written with 9 significant digits
TIME_TOLERANCE_S = 1e-6

#: status colours of the plots
STATUS_COLOURS = {"ok": "C2", "ambiguous": "C1", "lost": "C3", "bad-image": "0.4", "unjudged": "C0"}


def wrap_deg(d) -> np.ndarray:
    """Angle differences (deg) wrapped to [-180, 180)."""
    return (np.asarray(d, float) + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class PoseTable:
    """A pose file as read by :func:`read_pose_table`.

    Attributes
    ----------
    path : Path
    t_s : (n,) float, s
    R_stator_from_rotor : (n, 3, 3) float, NaN on rows without a pose
    status : (n,) str; ``unjudged`` on every row of a file without a ``status`` column
    protection_deg, spin_ambiguity_deg : (n,) float (NaN where empty), or None without the column
    frame : (n,) int, or None without a ``frame`` column
    convention : the orientation columns read (a key of ``CSV_CONVENTIONS``)
    has_status : whether the file has a ``status`` column
    line : (n,) int, each row's line in the file (the header is line 1 when no comment precedes it)
    """

    path: Path
    t_s: np.ndarray
    R_stator_from_rotor: np.ndarray
    status: np.ndarray
    protection_deg: np.ndarray | None
    spin_ambiguity_deg: np.ndarray | None
    frame: np.ndarray | None
    convention: str
    has_status: bool
    line: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def has_pose(self) -> np.ndarray:
        """(n,) bool: rows with an orientation."""
        return np.isfinite(self.R_stator_from_rotor).all(axis=(1, 2))

    def describe(self) -> str:
        """One line: what kind of file this is, its rows, times and columns."""
        kind = (
            "grid encoder poses (status" + (", protection_deg" if self.protection_deg is not None else "") + ")"
            if self.has_status
            else "orientations without status (truth, incremental or fused)"
        )
        span = f"{self.t_s[0]:.6g} .. {self.t_s[-1]:.6g} s" if len(self) else "no rows"
        cols = ", ".join(CSV_CONVENTIONS[self.convention])
        return f"{self.path}: {kind}, {len(self):,} rows, {span}, orientation from {cols}"


def _number(text: str, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"{where}: not a number: {text!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{where}: {text.strip()!r} is not a finite number")
    return v


def read_pose_table(path: str | Path, what: str = "pose file", require_pose: bool = False) -> PoseTable:
    """Read a pose file (module docstring) by its header.

    Blank lines and lines starting with ``#`` are skipped.  Refused with the file, the row (row 1
    is the header) and the column named: no ``t_s`` column or no complete set of orientation
    columns, a repeated column, a row with more or fewer fields than the header, a time or value
    that is not a finite number, orientation columns filled on part of a row, a zero quaternion
    or one whose norm is more than 5 % from 1 (nearer ones are normalised); with
    ``require_pose`` (a truth) also a row without an orientation.
    """
    path = Path(path)
    header, body, linenos = read_csv_rows(path, what)
    if "t_s" not in header:
        raise ConfigError(f"{path}: missing column 't_s' (columns: {', '.join(header)})")
    found = [c for c in PREFERENCE if set(CSV_CONVENTIONS[c]) <= set(header)]
    if not found:
        want = "; ".join(f"{k}: {', '.join(v)}" for k, v in CSV_CONVENTIONS.items())
        raise ConfigError(f"{path}: no complete set of orientation columns ({want}); columns: {', '.join(header)}")
    conv = found[0]
    ocols = CSV_CONVENTIONS[conv]
    col = {h: i for i, h in enumerate(header)}
    n = len(body)
    t = np.empty(n)
    vals = np.full((n, len(ocols)), np.nan)
    have = np.zeros(n, bool)
    status = np.full(n, "unjudged", dtype=object)
    prot = np.full(n, np.nan) if "protection_deg" in col else None
    amb = np.full(n, np.nan) if "spin_ambiguity_deg" in col else None
    frame = np.zeros(n, np.int64) if "frame" in col else None
    for i, (line, rec) in enumerate(zip(linenos, body)):
        if len(rec) != len(header):
            raise ConfigError(
                f"{path}: row {line}: {len(rec)} fields, the header has {len(header)} ({', '.join(header)})"
            )
        t[i] = _number(rec[col["t_s"]], f"{path}: row {line}, column 't_s'")
        fields = [rec[col[c]].strip() for c in ocols]
        if any(fields):
            if not all(fields):
                c = ocols[[bool(f) for f in fields].index(False)]
                raise ConfigError(
                    f"{path}: row {line}, column {c!r}: empty while the other orientation columns are filled"
                )
            vals[i] = [_number(f, f"{path}: row {line}, column {c!r}") for f, c in zip(fields, ocols)]
            have[i] = True
        elif require_pose:
            raise ConfigError(
                f"{path}: row {line}: no orientation ({', '.join(ocols)} empty); every row of a truth needs one"
            )
        if "status" in col:
            status[i] = rec[col["status"]].strip() or "unjudged"
        for arr, name in ((prot, "protection_deg"), (amb, "spin_ambiguity_deg")):
            if arr is not None and rec[col[name]].strip():
                arr[i] = _number(rec[col[name]], f"{path}: row {line}, column {name!r}")
        if frame is not None:
            frame[i] = int(_number(rec[col["frame"]], f"{path}: row {line}, column 'frame'"))
    R = np.full((n, 3, 3), np.nan)
    idx = np.flatnonzero(have)
    if len(idx):
        R[idx] = matrix_from_columns(conv, vals[idx], lambda k: f"{path}: row {linenos[idx[k]]}", str(path))
    return PoseTable(path, t, R, status.astype(str), prot, amb, frame, conv, "status" in col, np.array(linenos))


@dataclass
class Comparison:
    """Errors of a pose file against a truth, per row of the pose file (:func:`compare_poses`).

    Attributes
    ----------
    poses, truth : PoseTable
    errors : (n, len(ERROR_COLUMNS)) float, deg; NaN where not compared
    compared : (n,) bool: a pose at a time within the truth's span
    exact_time : (n,) bool: the pose's time is one of the truth's (no interpolation)
    wrong_ok : (n,) bool: ``ok`` with a total error above its protection level (or without one);
        all False when the poses have no ``protection_deg`` column
    modulo_spin : bool
    notes : lines saying how the files were aligned
    """

    poses: PoseTable
    truth: PoseTable
    errors: np.ndarray
    compared: np.ndarray
    exact_time: np.ndarray
    wrong_ok: np.ndarray
    modulo_spin: bool = False
    notes: list = field(default_factory=list)

    def column(self, name: str) -> np.ndarray:
        """One error column (a name of ``ERROR_COLUMNS``), deg."""
        return self.errors[:, ERROR_COLUMNS.index(name)]

    def statuses(self) -> list[str]:
        """The statuses present, in ``STATUS_ORDER`` (others after, sorted)."""
        present = set(self.poses.status.tolist())
        return [s for s in STATUS_ORDER if s in present] + sorted(present - set(STATUS_ORDER))

    def stats(self) -> dict:
        """Per status and ``all``: rows, rows with a pose, rows compared, wrong-ok (None without
        ``protection_deg``), the largest error / protection ratio of ok rows, and per error column
        max |e|, RMS, median |e| and p95 |e| (deg; None where nothing was compared)."""
        out = {}
        has_prot = self.poses.protection_deg is not None
        for s in [*self.statuses(), "all"]:
            sel = np.ones(len(self.poses), bool) if s == "all" else self.poses.status == s
            c = sel & self.compared
            e = np.abs(self.errors[c])
            d = {
                "rows": int(sel.sum()),
                "with_pose": int((sel & self.poses.has_pose).sum()),
                "compared": int(c.sum()),
                "wrong_ok": int((sel & self.wrong_ok).sum()) if has_prot else None,
            }
            okc = c & (self.poses.status == "ok")
            if has_prot and okc.any():
                p = self.poses.protection_deg[okc]
                ratio = np.where(p > 0, self.column("err_total_deg")[okc] / np.where(p > 0, p, 1.0), np.inf)
                d["max_error_over_protection"] = float(np.max(ratio))
            else:
                d["max_error_over_protection"] = None
            for k, name in enumerate(ERROR_COLUMNS):
                col = e[:, k] if len(e) else np.zeros(0)
                d[name] = (
                    {
                        "max": float(col.max()),
                        "rms": float(np.sqrt(np.mean(col**2))),
                        "median": float(np.median(col)),
                        "p95": float(np.percentile(col, 95)),
                    }
                    if len(col)
                    else None
                )
            out[s] = d
        return out


def _nearest_spin_copies(R_est: np.ndarray, R_true: np.ndarray, sym_deg: np.ndarray) -> np.ndarray:
    """Per row, of R_est Rot_u(m s) (m = 0 .. 360 / s - 1, a rotation about the rotor's shaft u =
    rotor x) the one nearest R_true; rows with s <= 0 or NaN are kept."""
    out = R_est.copy()
    for i in np.flatnonzero(np.isfinite(sym_deg) & (sym_deg > 0)):
        m = int(round(360.0 / sym_deg[i]))
        S = Rotation.from_rotvec(np.outer(np.deg2rad(sym_deg[i]) * np.arange(m), [1.0, 0.0, 0.0])).as_matrix()
        cands = R_est[i] @ S
        ang = Rotation.from_matrix(cands @ R_true[i].T).magnitude()
        out[i] = cands[int(np.argmin(ang))]
    return out


def _errors(R_est: np.ndarray, R_true: np.ndarray) -> np.ndarray:
    """``(n, len(ERROR_COLUMNS))`` errors, deg, of finite rows (module docstring)."""
    E = Rotation.from_matrix(R_est @ np.swapaxes(R_true, -1, -2))
    rv = np.rad2deg(E.as_rotvec())
    total = np.rad2deg(E.magnitude())
    pap = wrap_deg(np.rad2deg(cv.paper_angles_from_matrix(R_est)[:, :3] - cv.paper_angles_from_matrix(R_true)[:, :3]))
    pat = wrap_deg(np.rad2deg(cv.patent_angles_from_matrix(R_est) - cv.patent_angles_from_matrix(R_true)))
    return np.column_stack([total, rv, pap, pat])


def compare_poses(poses: PoseTable, truth: PoseTable, modulo_spin: bool = False) -> Comparison:
    """Errors of every pose against the truth interpolated (slerp) at its time; see the module
    docstring.  The truth's times must increase strictly and every truth row needs an orientation
    (a :class:`ConfigError` names the row)."""
    tt = truth.t_s
    if not truth.has_pose.all():
        i = int(np.argmin(truth.has_pose))
        raise ConfigError(f"{truth.path}: row {truth.line[i]}: no orientation; every row of a truth needs one")
    bad = np.flatnonzero(np.diff(tt) <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        raise ConfigError(
            f"{truth.path}: row {truth.line[i]}: t_s = {tt[i]:.9g} after {tt[i - 1]:.9g}; a truth's "
            f"times must increase strictly"
        )
    t = poses.t_s
    inside = (t >= tt[0] - TIME_TOLERANCE_S) & (t <= tt[-1] + TIME_TOLERANCE_S)
    compared = inside & poses.has_pose
    j = np.clip(np.searchsorted(tt, t), 0, len(tt) - 1)
    jm = np.clip(j - 1, 0, len(tt) - 1)
    nearest = np.where(np.abs(tt[jm] - t) < np.abs(tt[j] - t), jm, j)
    exact = inside & (np.abs(tt[nearest] - t) <= 1e-9 * np.maximum(1.0, np.abs(t)))
    R_true = np.full((len(poses), 3, 3), np.nan)
    R_true[exact] = truth.R_stator_from_rotor[nearest[exact]]
    interp = inside & ~exact
    if interp.any():
        if len(tt) < 2:
            inside &= exact
            compared &= exact
        else:
            slerp = Slerp(tt, Rotation.from_matrix(truth.R_stator_from_rotor))
            R_true[interp] = slerp(np.clip(t[interp], tt[0], tt[-1])).as_matrix()
    errors = np.full((len(poses), len(ERROR_COLUMNS)), np.nan)
    R_est = poses.R_stator_from_rotor
    if compared.any():
        Re = R_est[compared]
        if modulo_spin and poses.spin_ambiguity_deg is not None:
            sym = np.where(poses.status[compared] == "ambiguous", poses.spin_ambiguity_deg[compared], np.nan)
            Re = _nearest_spin_copies(Re, R_true[compared], sym)
        errors[compared] = _errors(Re, R_true[compared])
    wrong = np.zeros(len(poses), bool)
    if poses.protection_deg is not None:
        ok = (poses.status == "ok") & compared
        wrong = ok & ~(errors[:, 0] <= poses.protection_deg)
    notes = [f"poses: {poses.describe()}", f"truth: {truth.describe()}"]
    n_out = int((poses.has_pose & ~inside).sum())
    if exact[poses.has_pose].all() and poses.has_pose.any():
        notes.append(
            f"aligned by time: every pose's t_s is a truth time (compared row for row, no interpolation); "
            f"{len(poses):,} poses, {len(truth):,} truth rows"
        )
    else:
        notes.append(
            f"aligned by time: the truth ({len(truth):,} rows) slerp-interpolated at each pose's t_s "
            f"({len(poses):,} poses; {int((interp & poses.has_pose).sum()):,} between truth rows, "
            f"{int((exact & poses.has_pose).sum()):,} on a truth time)"
        )
    if n_out:
        notes.append(f"{n_out:,} poses outside the truth's time span ({tt[0]:.6g} .. {tt[-1]:.6g} s) are not compared")
    if modulo_spin:
        notes.append("ambiguous rows with a spin ambiguity s: compared as the nearest of R_est Rot_u(m s)")
    return Comparison(poses, truth, errors, compared, exact, wrong, modulo_spin, notes)


def compare_files(poses_csv: str | Path, truth_csv: str | Path, modulo_spin: bool = False) -> Comparison:
    """:func:`compare_poses` of two files read by :func:`read_pose_table`."""
    truth = read_pose_table(truth_csv, "truth file", require_pose=True)
    poses = read_pose_table(poses_csv, "poses file")
    return compare_poses(poses, truth, modulo_spin)


def _num(v, fmt: str = ".4g") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def summary_lines(cmp: Comparison) -> list[str]:
    """The printed report: the alignment notes, a table per status (rows, poses, compared; total
    error max / RMS / p95; wrong-ok) and a table of the largest |error| and RMS per DOF."""
    st = cmp.stats()
    lines = list(cmp.notes) + [""]
    head = (
        f"{'status':<11}{'rows':>9}{'with pose':>11}{'compared':>10}{'max (deg)':>12}{'RMS (deg)':>12}"
        f"{'p95 (deg)':>12}{'wrong-ok':>10}{'max err/prot':>14}"
    )
    lines += ["total rotation error (angle of R_est R_true^T)", head]
    for s, d in st.items():
        tot = d["err_total_deg"] or {}
        lines.append(
            f"{s:<11}{d['rows']:>9,}{d['with_pose']:>11,}{d['compared']:>10,}{_num(tot.get('max')):>12}"
            f"{_num(tot.get('rms')):>12}{_num(tot.get('p95')):>12}"
            f"{_num(d['wrong_ok'], 'd'):>10}{_num(d['max_error_over_protection'], '.3g'):>14}"
        )
    lines += [
        "",
        "error per DOF, max |e| / RMS (deg): rotation vector about stator X, Y, Z; the paper's phi_X, "
        "phi_Y, phi_z; the patent's A, Phi, Theta, spin (differences wrapped to [-180, 180))",
    ]
    for cols in (ERROR_COLUMNS[1:7], ERROR_COLUMNS[7:]):
        lines.append(f"{'status':<11}" + "".join(f"{DOF_LABELS[c]:>22}" for c in cols))
        for s, d in st.items():
            cells = [f"{_num(d[c]['max'], '.3g')} / {_num(d[c]['rms'], '.3g')}" if d[c] else "n/a" for c in cols]
            lines.append(f"{s:<11}" + "".join(f"{x:>22}" for x in cells))
    return lines


def errors_csv_text(cmp: Comparison) -> str:
    """Per pose row: frame (when the poses have one), t_s, status, whether it has a pose and was
    compared, the error columns (deg; empty where not compared), protection_deg, wrong_ok."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    has_frame = cmp.poses.frame is not None
    w.writerow(
        (["frame"] if has_frame else [])
        + ["t_s", "status", "has_pose", "compared", "exact_time", *ERROR_COLUMNS, "protection_deg", "wrong_ok"]
    )
    p = cmp.poses
    for i in range(len(p)):
        e = ["" if not np.isfinite(v) else f"{v:.9g}" for v in cmp.errors[i]]
        prot = "" if p.protection_deg is None or not np.isfinite(p.protection_deg[i]) else f"{p.protection_deg[i]:.6g}"
        wrong = "" if p.protection_deg is None or p.status[i] != "ok" else int(cmp.wrong_ok[i])
        w.writerow(
            ([int(p.frame[i])] if has_frame else [])
            + [
                f"{p.t_s[i]:.9g}",
                p.status[i],
                int(p.has_pose[i]),
                int(cmp.compared[i]),
                int(cmp.exact_time[i]),
                *e,
                prot,
                wrong,
            ]
        )
    return buf.getvalue()


def _strict(v):
    """JSON-ready: NaN and infinities as null, numpy scalars as Python numbers."""
    if isinstance(v, dict):
        return {k: _strict(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_strict(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def summary_json(cmp: Comparison) -> str:
    """The statistics (:meth:`Comparison.stats`), the files and the alignment as strict JSON
    (no NaN: null where nothing was compared); errors in deg."""
    data = {
        "poses": str(cmp.poses.path),
        "truth": str(cmp.truth.path),
        "poses_convention": cmp.poses.convention,
        "truth_convention": cmp.truth.convention,
        "poses_rows": len(cmp.poses),
        "truth_rows": len(cmp.truth),
        "compared": int(cmp.compared.sum()),
        "interpolated": int((cmp.compared & ~cmp.exact_time).sum()),
        "modulo_spin": cmp.modulo_spin,
        "notes": cmp.notes,
        "error_columns": list(ERROR_COLUMNS),
        "by_status": cmp.stats(),
    }
    return json.dumps(_strict(data), indent=2) + "\n"


# --------------------------------------------------------------------------- plots


def _floor(values: np.ndarray, below: float = 10.0) -> float:
    """A log axis' floor for |errors|: ``below`` times under the smallest positive one (1e-9
    without)."""
    pos = values[np.isfinite(values) & (values > 0)]
    return float(pos.min()) / below if len(pos) else 1e-9


def plot_errors_over_time(cmp: Comparison, path: Path) -> Path:
    """Errors against time: the total and |phi_X|, |phi_Y|, |phi_z| (deg, log axis), one dot per
    compared row coloured by status (N per status in the legend), the ok rows' protection level
    as a thin line, and the rows without a pose as ticks at the bottom of the first panel."""
    from ..motion.plots import pyplot, save

    plt = pyplot()
    names = ("err_total_deg", "err_phi_x_deg", "err_phi_y_deg", "err_phi_z_deg")
    fig, ax = plt.subplots(len(names), 1, figsize=(8, 8), sharex=True)
    t = cmp.poses.t_s
    p = cmp.poses.protection_deg
    ok_p = (cmp.poses.status == "ok") & np.isfinite(p) if p is not None else np.zeros(len(t), bool)
    lo0 = _floor(np.abs(cmp.column(names[0])))
    for k, name in enumerate(names):
        e = np.abs(cmp.column(name))
        lo = _floor(e)
        top = np.concatenate([e[np.isfinite(e)], p[ok_p] if k == 0 and p is not None else []])
        hi = float(top.max()) * 2.0 if len(top) else 1.0
        for s in cmp.statuses():
            sel = (cmp.poses.status == s) & cmp.compared
            if sel.any():
                ax[k].plot(
                    t[sel],
                    np.maximum(e[sel], lo),
                    ".",
                    ms=3,
                    color=STATUS_COLOURS.get(s, "k"),
                    label=f"{s} (N = {int(sel.sum()):,})",
                )
        ax[k].set_yscale("log")
        ax[k].set_ylim(lo / 2.0, max(hi, lo * 10.0))
        ax[k].set_ylabel(f"|{DOF_LABELS[name]}| (deg)" if k else "total (deg)")
    if ok_p.any():
        ax[0].plot(t[ok_p], p[ok_p], "-", lw=0.6, color="k", alpha=0.6, label="protection_deg of ok rows")
    missing = ~cmp.poses.has_pose
    for s in cmp.statuses():
        sel = missing & (cmp.poses.status == s)
        if sel.any():
            ax[0].plot(
                t[sel],
                np.full(int(sel.sum()), lo0 / 1.6),
                "|",
                ms=8,
                color=STATUS_COLOURS.get(s, "k"),
                label=f"{s}, no pose (N = {int(sel.sum()):,})",
            )
    ax[0].legend(fontsize=7, loc="upper right", ncol=2)
    ax[0].set_title(
        f"{cmp.poses.path.name} against {cmp.truth.path.name}: |error| by time, log axes "
        f"(an error of exactly 0 is drawn at the panel's floor)",
        fontsize=9,
    )
    ax[-1].set_xlabel("time (s)")
    return save(fig, path)


def plot_error_histogram(cmp: Comparison, path: Path) -> Path:
    """Histograms on log-spaced bins spanning the errors actually seen (from a decade under the
    smallest positive one to the largest, so every gross error is drawn): (a) the total error per
    status, (b) |phi_X|, |phi_Y|, |phi_z| of every compared row; N (and exact zeros) in the
    legend, curves drawn with markers and offset by 4 % along the axis so that identical ones stay
    visible; counts on a linear axis, so a single gross error shows as its marker at 1."""
    from ..motion.plots import pyplot, save

    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    groups = [
        (
            "a",
            [(s, np.abs(cmp.column("err_total_deg"))[(cmp.poses.status == s) & cmp.compared]) for s in cmp.statuses()],
        )
    ]
    groups.append(
        (
            "b",
            [
                (DOF_LABELS[n], np.abs(cmp.column(n))[cmp.compared])
                for n in ("err_phi_x_deg", "err_phi_y_deg", "err_phi_z_deg")
            ],
        )
    )
    markers = "os^vD"
    for a, (tag, series) in zip(ax, groups):
        vals = np.concatenate([v for _, v in series]) if series else np.zeros(0)
        lo = _floor(vals, 1.5)
        hi = float(vals.max()) * 1.5 if len(vals) else 1.0
        lo = min(lo, hi / 10.0)  # at least a decade, so the axis is labelled
        bins = int(np.clip(2 * np.sqrt(max(len(vals), 1)), 10, 60))
        edges = np.logspace(np.log10(lo), np.log10(hi), bins + 1)
        for k, (label, v) in enumerate(series):
            if len(v) == 0:
                continue
            h, _ = np.histogram(np.clip(v, lo, None), edges)
            centres = np.sqrt(edges[1:] * edges[:-1])
            zeros = int((v == 0).sum())
            colour = STATUS_COLOURS.get(label, f"C{k}") if tag == "a" else f"C{k}"
            hh = np.where(h > 0, h, np.nan).astype(float)
            a.plot(
                centres * (1.0 + 0.04 * k),
                hh,
                drawstyle="steps-mid",
                marker=markers[k % len(markers)],
                ms=4,
                mfc="none",
                lw=1.0,
                color=colour,
                label=f"{label}: N = {len(v):,}, max {v.max():.3g} deg" + (f", {zeros} exactly 0" if zeros else ""),
            )
        a.set_xscale("log")
        a.set_xlim(lo, hi)
        a.set_ylim(bottom=0)
        from matplotlib.ticker import MaxNLocator, NullFormatter

        a.xaxis.set_minor_formatter(NullFormatter())  # no crowded labels on a short log range
        a.yaxis.set_major_locator(MaxNLocator(integer=True))
        a.set_xlabel("|error| (deg)")
        a.set_ylabel("rows per bin")
        if any(len(v) for _, v in series):
            a.legend(fontsize=7)
    ax[0].set_title("(a) total rotation error, by status", fontsize=9)
    ax[1].set_title("(b) the paper's angles, every compared row", fontsize=9)
    return save(fig, path)
