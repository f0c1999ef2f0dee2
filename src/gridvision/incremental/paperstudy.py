"""Reproducing the paper's prototype (Lee & Zhou 2003) with the simulated dual optical-sensor
encoder: its Table 2 motions, its Fig. 8 missed-count experiment, and two studies of ours.

What each function measures:

- :func:`reproduce_table2`: each Table 2 group from rest through the count model (integer
  counts, remainder carried) and the inverse kinematics, in **both** integration modes on the
  same counts (``paper``: the angles added as the paper does; ``so3``: the rotation integrated
  exactly), along a stated **path** between the specified orientations (``slerp``: the
  project's :func:`gridvision.motion.trajectory.table2`, a cosine-eased slerp; ``angles``: the three
  paper angles each cosine-eased from step to step).  The paper mode's error is mostly its
  angle adding, which depends on the path; the so3 mode's is the counts' quantisation.
- :func:`fig8_paper`: the paper's Fig. 8 experiment as its sec. 5 describes it: equal values
  on the four readouts (x1 = y1, so the shaft leaves rest along alpha = 45 deg), white noise
  in (-4, 0) counts superimposed, and **one** calculation of eq. 11-13 with and without the
  noise from the same state; the differences of (phi_X, phi_Y, phi_z), (alpha, gamma) and
  r_P.  Nothing accumulates.  The same one-calculation sensitivity is also given for shafts
  already inclined up to Table 1's 45 deg (our extension).
- :func:`missed_count_drift_study` (formerly ``fig8_study``; not the paper's Fig. 8): the
  same noise on every readout of **every** cycle, integrated over a 4 s motion; its mean, -2
  counts per readout per cycle, is a bias that the integration sums.
- :func:`combined_motion_study`: perfect counts (quantisation only) on the project's smooth
  10 s :func:`gridvision.motion.trajectory.wander`, both modes.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from importlib import resources
from pathlib import Path

import numpy as np

from ..core import conventions as cv
from ..motion.trajectory import TABLE2_GROUPS, Trajectory, table2, table2_rows, wander
from . import model as inc

__all__ = [
    "PATHS",
    "FIG8_NOISE",
    "table2_path",
    "reproduce_table2",
    "table2_markdown",
    "path_summary",
    "path_summary_markdown",
    "printed_max_errors",
    "one_calculation_differences",
    "fig8_paper",
    "fig8_markdown",
    "missed_count_drift_study",
    "fig8_study",
    "combined_motion_study",
]

#: paths between Table 2's specified orientations, the default first
PATHS = ("slerp", "angles")
#: the paper's Fig. 8 noise, counts, superimposed on each readout
FIG8_NOISE = (-4.0, 0.0)


def printed_max_errors() -> dict[tuple[str, int], float | None]:
    """The "Max. error" column of Table 2 as the paper prints it, by (group, step); None where
    the paper prints none (the rest rows).  One row, (Y, 2), prints 0.10 where the row's own
    largest deviation is 0.17."""
    text = resources.files("gridvision").joinpath("data", "paper_table2.csv").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#"))
    out = {}
    for r in csv.DictReader(io.StringIO(body)):
        v = r["printed_max_error_deg"].strip()
        out[(r["group"], int(r["step"]))] = float(v) if v else None
    return out


def table2_path(
    group: str, frame_rate_hz: float, dwell_s: float = 0.5, transition_s: float = 1.0, path: str = "slerp"
) -> Trajectory:
    """One Table 2 group from rest along ``path`` (see :data:`PATHS`), with the labels and
    times of :func:`gridvision.motion.trajectory.table2`.

    ``slerp``: the project's trajectory (shortest rotation between the specified
    orientations).  ``angles``: phi_X, phi_Y, phi_z each moved from step to step with the same
    cosine profile, the orientation ``matrix_from_paper_angles`` of the interpolated angles:
    the path of three motors each driven to its commanded angle, if the z motor's angle is
    taken as the body spin (the wrist's universal joint is left out).
    """
    if path not in PATHS:
        raise ValueError(f"path must be one of {', '.join(PATHS)}, got {path!r}")
    tr = table2((group,), frame_rate_hz=frame_rate_hz, dwell_s=dwell_s, transition_s=transition_s)
    if path == "slerp":
        return tr
    steps = [r for r in table2_rows() if r["group"] == group]
    ang = np.deg2rad([[r["spec_phi_x_deg"], r["spec_phi_y_deg"], r["spec_phi_z_deg"]] for r in steps])
    # knots as table2 lays them out: arrive at step k at k (dwell + transition), leave after dwell
    period = dwell_s + transition_s
    k = np.clip(np.floor(tr.t_s / period).astype(int), 0, len(steps) - 1)
    f = np.clip((tr.t_s - k * period - dwell_s) / transition_s, 0.0, 1.0)
    f = np.where(k + 1 < len(steps), f, 0.0)
    e = 0.5 * (1.0 - np.cos(np.pi * f))
    nxt = np.minimum(k + 1, len(steps) - 1)
    phi = ang[k] * (1.0 - e[:, None]) + ang[nxt] * e[:, None]
    return Trajectory(tr.t_s, cv.matrix_from_paper_angles(phi[:, 0], phi[:, 1], phi[:, 2]), tr.label)


def reproduce_table2(
    spec: inc.IncrementalSpec, dwell_s: float = 0.5, transition_s: float = 1.0, path: str = "slerp"
) -> list[dict]:
    """Each Table 2 group from rest, through the count model and the inverse kinematics.

    Per row: the recovered (phi_X, phi_Y, phi_z) (deg) at the end of the dwell at that step,
    in both modes on the same counts and the same readout noise.  Keys: ``spec``, ``paper``
    (the paper's measured values), ``paper_max_err_printed`` (Table 2's column, None on rest
    rows), ``paper_max_err`` (recomputed here: the largest |measured - specified|),
    ``simulated`` / ``simulated_max_err`` (paper mode), ``simulated_so3`` /
    ``simulated_so3_max_err`` (so3 mode), ``path``.
    """
    rows = table2_rows()
    printed = printed_max_errors()
    seeds = np.random.SeedSequence(spec.seed).spawn(len(TABLE2_GROUPS))
    out = []
    for g, seed in zip(TABLE2_GROUPS, seeds):
        tr = table2_path(g, spec.frame_rate_hz, dwell_s, transition_s, path)
        counts = inc.simulate_counts(spec, tr.R_stator_from_rotor, tr.t_s)
        res = {m: inc.integrate_counts(spec, counts, rng=np.random.default_rng(seed), mode=m) for m in inc.MODES}
        idx = np.minimum(np.searchsorted(tr.t_s, res["so3"].t_s), len(tr) - 1)
        labels = np.array(tr.label)[idx]
        for r in (r for r in rows if r["group"] == g):
            sel = np.flatnonzero(labels == f"{g},{r['step']}")
            spec_v = np.array([r["spec_phi_x_deg"], r["spec_phi_y_deg"], r["spec_phi_z_deg"]])
            meas = np.array([r["meas_phi_x_deg"], r["meas_phi_y_deg"], r["meas_phi_z_deg"]])
            rec = {m: np.rad2deg(res[m].phi[sel[-1]]) if len(sel) else np.full(3, np.nan) for m in inc.MODES}
            out.append(
                {
                    "group": g,
                    "step": r["step"],
                    "path": path,
                    "spec": spec_v.tolist(),
                    "paper": meas.tolist(),
                    "paper_max_err_printed": printed[(g, r["step"])],
                    "paper_max_err": float(np.abs(meas - spec_v).max()),
                    "simulated": rec["paper"].tolist(),
                    "simulated_max_err": float(np.abs(rec["paper"] - spec_v).max()),
                    "simulated_so3": rec["so3"].tolist(),
                    "simulated_so3_max_err": float(np.abs(rec["so3"] - spec_v).max()),
                }
            )
    return out


def table2_markdown(rows: list[dict]) -> list[str]:
    """Markdown table of :func:`reproduce_table2` rows (degrees)."""
    f = lambda v: ", ".join(f"{x:.2f}" for x in v)  # noqa: E731
    p = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    lines = [
        "| group | step | specified | paper measured | paper max err, printed | paper max err, "
        "recomputed | simulated, paper mode | max err | simulated, so3 mode | max err |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['group']} | {r['step']} | {f(r['spec'])} | {f(r['paper'])} | "
            f"{p(r['paper_max_err_printed'])} | {r['paper_max_err']:.2f} | {f(r['simulated'])} | "
            f"{r['simulated_max_err']:.2f} | {f(r['simulated_so3'])} | {r['simulated_so3_max_err']:.2f} |"
        )
    return lines


def path_summary(by_path: dict[str, list[dict]]) -> list[dict]:
    """Per group, the largest row error (deg) of the paper (printed) and of each path and mode."""
    out = []
    for g in TABLE2_GROUPS:
        row = {
            "group": g,
            "paper_printed": max(
                (r["paper_max_err_printed"] or 0.0) for r in next(iter(by_path.values())) if r["group"] == g
            ),
        }
        for path, rows in by_path.items():
            mine = [r for r in rows if r["group"] == g]
            row[f"{path}_paper"] = max(r["simulated_max_err"] for r in mine)
            row[f"{path}_so3"] = max(r["simulated_so3_max_err"] for r in mine)
        out.append(row)
    return out


def path_summary_markdown(summary: list[dict], paths=PATHS) -> list[str]:
    """Markdown table of the Table 2 reproduction's largest errors per mode and path."""
    head = " | ".join(f"{p} path, {m} mode" for p in paths for m in ("paper", "so3"))
    lines = [f"| group | paper (printed) | {head} |", "|---|---" + "|---" * (2 * len(paths)) + "|"]
    for r in summary:
        cells = " | ".join(f"{r[f'{p}_{m}']:.3f}" for p in paths for m in ("paper", "so3"))
        lines.append(f"| {r['group']} | {r['paper_printed']:.2f} | {cells} |")
    return lines


def combined_motion_study(spec: inc.IncrementalSpec, duration_s: float = 10.0, seed: int = 1) -> dict:
    """Both modes on perfect counts (quantisation only, no missed counts, the sensor axes
    meeting) of :func:`gridvision.motion.trajectory.wander` (``duration_s``, ``seed``): the largest
    and RMS rotation error (deg, angle of R_est R_true^T) against the truth."""
    from ..motion.evaluate import rotation_errors_deg

    clean = dataclasses.replace(spec, missed_count_low=0.0, missed_count_high=0.0, axis_offset_mm=0.0)
    tr = wander(duration_s, clean.frame_rate_hz, seed=seed)
    counts = inc.simulate_counts(clean, tr.R_stator_from_rotor, tr.t_s)
    out = {"trajectory": f"wander({duration_s:g} s, seed={seed})", "max_error_deg": {}, "rms_error_deg": {}}
    for m in inc.MODES:
        res = inc.integrate_counts(clean, counts, mode=m)
        idx = np.minimum(np.searchsorted(tr.t_s, res.t_s), len(tr) - 1)
        e = rotation_errors_deg(res.R_stator_from_rotor(), tr.R_stator_from_rotor[idx])[:, 0]
        out["max_error_deg"][m] = float(e.max())
        out["rms_error_deg"][m] = float(np.sqrt(np.mean(e**2)))
    return out


def one_calculation_differences(
    spec: inc.IncrementalSpec, phi: np.ndarray, clean_counts: np.ndarray, noise: np.ndarray
) -> dict:
    """Differences (noisy - clean) of one calculation of eq. 11-13 from the same state.

    Parameters
    ----------
    phi : (3, n) float, rad
        States (phi_X, phi_Y, phi_z) before the calculation.
    clean_counts, noise : (n, 4) float, counts
        Readouts (x1, y1, x2, y2) and the noise added to them (x2 is not used by eq. 11: it
        repeats x1).

    Returns
    -------
    dict of arrays: ``d_phi_deg`` (n, 3), ``d_alpha_deg`` (n,) wrapped to [-180, 180),
    ``d_gamma_deg`` (n,), ``d_rP_um`` (n, 3), and the clean calculation's ``gamma_clean_deg``,
    ``alpha_clean_deg`` (n,).
    """
    th = np.deg2rad(spec.theta_deg)
    R = spec.radius_mm

    def step(c):
        d = c[:, [0, 1, 3]].T / spec.counts_per_mm
        return inc.paper_step(phi, d, th, R)

    p0, a0, g0, r0 = step(clean_counts)
    p1, a1, g1, r1 = step(clean_counts + noise)
    return {
        "d_phi_deg": np.rad2deg(p1 - p0).T,  # (n, 3)
        "d_alpha_deg": np.rad2deg((a1 - a0 + np.pi) % (2 * np.pi) - np.pi),  # (n,)
        "d_gamma_deg": np.rad2deg(g1 - g0),
        "d_rP_um": (r1 - r0) * 1000.0,  # (n, 3)
        "gamma_clean_deg": np.rad2deg(g0),
        "alpha_clean_deg": np.rad2deg(a0),
    }


def fig8_paper(
    spec: inc.IncrementalSpec,
    readouts=tuple(range(1, 41)),
    draws: int = 200,
    inclined_gamma_deg=(0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0),
    inclined_readout: float = 2.0,
    seed: int | None = None,
    path: Path | None = None,
) -> dict:
    """The paper's Fig. 8 experiment: the sensitivity of one calculation to missed counts.

    Sec. 5: "white noises (-4, 0) in counts were superimposed to each of the four sensor
    readouts (all of which were assigned equal values; corresponding to a shaft inclination of
    45 deg).  The sensor data (with and without noises) were then used to compute the angles
    (phi_X, phi_Y, phi_z), the inclination (alpha, gamma), and the shaft position r_P."

    Read here as: from rest (alpha = gamma = 0), the four readouts all equal to c counts
    (x1 = y1 = c moves the shaft out along alpha = 45 deg), for each c in ``readouts``;
    ``draws`` independent draws of noise uniform in [-4, 0] counts on each readout
    (``rng.uniform(-4, 0, (len(readouts) * draws, 4))``, readout value major, then the
    inclined states' draws); one
    calculation of eq. 11-13 (:func:`gridvision.incremental.paper_step`) with the clean and
    with the noisy readouts from the same state; the differences.  Nothing is integrated, so
    no bias accumulates.  Our extension: the same from shafts already inclined by
    ``inclined_gamma_deg`` at alpha = 45 deg (spin 0), readouts all ``inclined_readout``.

    Returns a dict: ``readouts`` (counts), ``at_rest`` (per readout value, the largest |.| over
    the draws of d_phi (deg), d_rP (um), d_gamma (deg), and the share of draws with
    |d_alpha| > 45 deg; and the overall largest), ``inclined`` (per gamma, the largest |d_phi|
    and |d_rP|), ``count_um`` (one count on the surface, um).  With ``path`` it writes the plot
    (panels a-c as the paper's Fig. 8: angles, inclination, shaft position).
    """
    rng = np.random.default_rng(spec.seed if seed is None else seed)
    c = np.asarray(readouts, float)
    lo, hi = FIG8_NOISE
    n_c = len(c)
    clean = np.repeat(c, draws)[:, None] * np.ones(4)  # (n_c * draws, 4)
    noise = rng.uniform(lo, hi, size=clean.shape)
    rest = np.zeros((3, len(clean)))
    d = one_calculation_differences(spec, rest, clean, noise)
    per = {k: np.abs(v).reshape(n_c, draws, *v.shape[1:]).max(axis=1) for k, v in d.items() if k.startswith("d_")}
    flips = (np.abs(d["d_alpha_deg"]) > 45.0).reshape(n_c, draws).mean(axis=1)
    gamma_clean = d["gamma_clean_deg"].reshape(n_c, draws)[:, 0]
    at_rest = {
        "gamma_clean_deg": gamma_clean.tolist(),
        "max_abs_d_phi_deg": per["d_phi_deg"].tolist(),
        "max_abs_d_rP_um": per["d_rP_um"].tolist(),
        "max_abs_d_gamma_deg": per["d_gamma_deg"].tolist(),
        "alpha_flip_share": flips.tolist(),
        "overall_max_abs_d_phi_deg": per["d_phi_deg"].max(axis=0).tolist(),
        "overall_max_abs_d_rP_um": per["d_rP_um"].max(axis=0).tolist(),
        "largest_readout_with_alpha_flip": float(c[flips > 0].max()) if np.any(flips > 0) else None,
    }
    # the same one calculation from inclined shafts (alpha = 45 deg)
    gi = np.deg2rad(np.asarray(inclined_gamma_deg, float))
    z = np.stack([np.sin(gi) * np.cos(np.pi / 4), np.sin(gi) * np.sin(np.pi / 4), np.cos(gi)], axis=-1)
    tX, tY = cv.paper_tilt_from_shaft(z)
    state = np.repeat(np.stack([tX, tY, np.zeros_like(tX)]), draws, axis=1)  # (3, n_g * draws)
    clean_i = np.full((state.shape[1], 4), float(inclined_readout))
    di = one_calculation_differences(spec, state, clean_i, rng.uniform(lo, hi, size=clean_i.shape))
    inclined = {
        "gamma_deg": list(map(float, inclined_gamma_deg)),
        "readout": float(inclined_readout),
        "max_abs_d_phi_deg": np.abs(di["d_phi_deg"]).reshape(len(gi), draws, 3).max(axis=1).tolist(),
        "max_abs_d_rP_um": np.abs(di["d_rP_um"]).reshape(len(gi), draws, 3).max(axis=1).tolist(),
    }
    out = {
        "readouts": c.tolist(),
        "draws": draws,
        "noise_counts": [lo, hi],
        "count_um": 1000.0 / spec.counts_per_mm,
        "at_rest": at_rest,
        "inclined": inclined,
    }
    if path is not None:
        from ..motion.plots import pyplot, save

        fig, ax = pyplot().subplots(3, 1, figsize=(7, 8), sharex=True)
        x = np.repeat(c, draws)
        dx = 0.25 * (c[1] - c[0]) if n_c > 1 else 0.25  # series side by side at each c
        for k, name in enumerate(("phi_X", "phi_Y", "phi_z")):
            ax[0].plot(x + (k - 1) * dx, d["d_phi_deg"][:, k], ".", ms=2, label=name)
        ax[0].set_ylabel("(a) angle difference (deg)")
        ax[1].plot(x - dx / 2, d["d_alpha_deg"], ".", ms=2, label="alpha")
        ax[1].plot(x + dx / 2, d["d_gamma_deg"], ".", ms=2, label="gamma")
        ax[1].set_ylabel("(b) inclination difference (deg)")
        for k, name in enumerate(("x_P", "y_P", "z_P")):
            ax[2].plot(x + (k - 1) * dx, d["d_rP_um"][:, k], ".", ms=2, label=name)
        ax[2].set_ylabel("(c) shaft position difference (um)")
        for a in ax:
            a.legend(fontsize=8, markerscale=4)
        ax[0].set_title(
            f"Fig. 8 as the paper describes it: one calculation from rest, readouts all c, "
            f"noise U({lo:g}, {hi:g}) counts",
            fontsize=9,
        )
        ax[-1].set_xlabel("readout value c (counts, on each of the four readouts)")
        save(fig, path)
    return out


def fig8_markdown(f8: dict) -> list[str]:
    """Summary lines of :func:`fig8_paper`."""
    r, i = f8["at_rest"], f8["inclined"]
    ph = ", ".join(f"{v:.3f}" for v in r["overall_max_abs_d_phi_deg"])
    rp = ", ".join(f"{v:.0f}" for v in r["overall_max_abs_d_rP_um"])
    flip = r["largest_readout_with_alpha_flip"]
    lines = [
        f"One calculation from rest, readouts all c = {f8['readouts'][0]:g}..{f8['readouts'][-1]:g} counts, "
        f"{f8['draws']} draws of noise U({f8['noise_counts'][0]:g}, {f8['noise_counts'][1]:g}) counts each "
        f"(one count = {f8['count_um']:.1f} um on the surface):",
        "",
        f"- largest |difference| of (phi_X, phi_Y, phi_z): {ph} deg;",
        f"- largest |difference| of (x_P, y_P, z_P): {rp} um;",
        "- alpha moves by more than 45 deg (e.g. pi/4 to 3pi/4) in "
        + (
            f"some draws up to c = {flip:g} counts (gamma = "
            f"{r['gamma_clean_deg'][f8['readouts'].index(flip)]:.2f} deg after the clean calculation), "
            f"in {100 * r['alpha_flip_share'][0]:.0f} % of the draws at c = {f8['readouts'][0]:g}, "
            f"in none beyond;"
            if flip is not None
            else "no draw;"
        ),
        "",
        f"The same one calculation from an inclined shaft (alpha = 45 deg, readouts all "
        f"{i['readout']:g} counts; our extension):",
        "",
        "| gamma (deg) | max abs d phi_X, phi_Y, phi_z (deg) | max abs d x_P, y_P, z_P (um) |",
        "|---|---|---|",
    ]
    for g, p, q in zip(i["gamma_deg"], i["max_abs_d_phi_deg"], i["max_abs_d_rP_um"]):
        lines.append(f"| {g:g} | {', '.join(f'{v:.3f}' for v in p)} | {', '.join(f'{v:.0f}' for v in q)} |")
    return lines


def missed_count_drift_study(spec: inc.IncrementalSpec, path: Path | None = None, duration_s: float = 4.0) -> dict:
    """Not the paper's Fig. 8: the Fig. 8 noise on every readout of every cycle, integrated.

    The shaft tilts to 45 deg about X in the first second (cosine profile), then spins at
    -20 deg/s; noise uniform in [-4, 0] counts is added to each readout of every computer
    cycle and the counts are integrated in paper mode (the paper's eq. 10-13), against the same
    counts without noise.  The noise's mean, -2 counts per readout per cycle, is a bias: at
    rest it turns the shaft at 2 / counts_per_mm / R rad per cycle, ``bias_rate_deg_s``
    (16.8 deg/s with Table 1 and 7-frame cycles), and the integrated errors grow with it until
    the shaft nears 90 deg and eq. 11 blows up.  It says what a constant missed-count bias does,
    not what the prototype's missed-count rate was.

    Returns the errors (deg, wrapped to [-180, 180): an orientation error, not the turns the
    integrated angles ran away by, which ``final_error_noisy_unwrapped_deg`` keeps) at the end,
    the largest, those at 1 s, and ``bias_rate_deg_s``; writes a plot to ``path``.
    """
    fps = spec.frame_rate_hz
    t = np.arange(int(duration_s * fps) + 1) / fps
    ramp = np.clip(t / 1.0, 0, 1)
    tilt = np.deg2rad(45.0) * 0.5 * (1 - np.cos(np.pi * ramp))
    spin = np.deg2rad(-20.0) * np.clip(t - 1.0, 0, None)
    R = cv.matrix_from_paper_angles(tilt, np.zeros_like(t), spin)
    counts = inc.simulate_counts(spec, R, t)
    lo, hi = FIG8_NOISE
    noisy_spec = dataclasses.replace(spec, missed_count_low=lo, missed_count_high=hi)
    clean = inc.integrate_counts(
        dataclasses.replace(spec, missed_count_low=0.0, missed_count_high=0.0), counts, mode="paper"
    )
    noisy = inc.integrate_counts(noisy_spec, counts, rng=np.random.default_rng(spec.seed), mode="paper")
    idx = np.minimum(np.searchsorted(t, clean.t_s), len(t) - 1)
    truth = cv.paper_angles_from_matrix(R[idx])[:, :3]
    # the integrated angles are not wrapped (phi_z of the noisy run turns several times over once
    # eq. 11 breaks down): an orientation's angle error is the difference wrapped to [-180, 180)
    raw_noisy = np.rad2deg(noisy.phi - truth)
    e_clean = (np.rad2deg(clean.phi - truth) + 180.0) % 360.0 - 180.0
    e_noisy = (raw_noisy + 180.0) % 360.0 - 180.0
    at1 = int(np.searchsorted(clean.t_s, 1.0))
    cycle_s = inc.cycle_frames(spec) / fps
    bias = -0.5 * (lo + hi) / spec.counts_per_mm / spec.radius_mm / cycle_s
    if path is not None:
        from ..motion.plots import pyplot, save

        fig, ax = pyplot().subplots(3, 1, figsize=(7, 7), sharex=True)
        for k, name in enumerate(("phi_X", "phi_Y", "phi_z")):
            ax[k].plot(clean.t_s, e_clean[:, k], label="counts only (quantisation)")
            # no line across a wrap from +180 to -180
            wrapped = np.concatenate([[False], np.abs(np.diff(e_noisy[:, k])) > 180.0])
            ax[k].plot(
                clean.t_s,
                np.where(wrapped, np.nan, e_noisy[:, k]),
                label=f"noise U({lo:g}, {hi:g}) counts on every readout of every cycle",
            )
            ax[k].set_ylabel(f"{name} error (deg)")
            ax[k].set_ylim(-190.0, 190.0)
            ax[k].set_yticks([-180, -90, 0, 90, 180])
        ax[0].legend(fontsize=8)
        ax[0].set_title(
            "Missed-count drift (not the paper's Fig. 8): noise integrated, paper mode; errors wrapped "
            "to [-180, 180) deg",
            fontsize=9,
        )
        ax[-1].set_xlabel("time (s)")
        save(fig, path)
    return {
        "final_error_clean_deg": e_clean[-1].tolist(),
        "final_error_noisy_deg": e_noisy[-1].tolist(),
        "final_error_noisy_unwrapped_deg": raw_noisy[-1].tolist(),
        "max_error_noisy_deg": np.abs(e_noisy).max(axis=0).tolist(),
        "error_noisy_at_1s_deg": e_noisy[min(at1, len(e_noisy) - 1)].tolist(),
        "bias_rate_deg_s": float(np.rad2deg(bias)),
        "cycle_s": cycle_s,
    }


#: former name of :func:`missed_count_drift_study` (it is not the paper's Fig. 8)
fig8_study = missed_count_drift_study
