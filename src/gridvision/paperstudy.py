"""Reproducing the paper's prototype (Lee & Zhou 2003): its Table 2 motions through the
simulated dual optical-sensor encoder, and its Fig. 8 missed-count study."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import conventions as cv
from . import incremental as inc
from .trajectory import TABLE2_GROUPS, table2, table2_rows

__all__ = ["reproduce_table2", "fig8_study", "table2_markdown"]


def reproduce_table2(spec: inc.IncrementalSpec, dwell_s: float = 0.5, transition_s: float = 1.0) -> list[dict]:
    """Each Table 2 group from rest, through the count model and the inverse kinematics; per
    row the recovered (phi_X, phi_Y, phi_z) at the end of the dwell at that step."""
    rows = table2_rows()
    out = []
    rng = np.random.default_rng(spec.seed)
    for g in TABLE2_GROUPS:
        tr = table2((g,), frame_rate_hz=spec.frame_rate_hz, dwell_s=dwell_s, transition_s=transition_s)
        res = inc.integrate_counts(spec, inc.simulate_counts(spec, tr.R_stator_from_rotor, tr.t_s), rng=rng)
        idx = np.minimum(np.searchsorted(tr.t_s, res.t_s), len(tr) - 1)
        labels = np.array(tr.label)[idx]
        for r in (r for r in rows if r["group"] == g):
            sel = np.flatnonzero(labels == f"{g},{r['step']}")
            rec = np.rad2deg(res.phi[sel[-1]]) if len(sel) else np.full(3, np.nan)
            spec_v = np.array([r["spec_phi_x_deg"], r["spec_phi_y_deg"], r["spec_phi_z_deg"]])
            meas = np.array([r["meas_phi_x_deg"], r["meas_phi_y_deg"], r["meas_phi_z_deg"]])
            out.append({"group": g, "step": r["step"], "spec": spec_v.tolist(), "paper": meas.tolist(),
                        "paper_max_err": float(np.abs(meas - spec_v).max()), "simulated": rec.tolist(),
                        "simulated_max_err": float(np.abs(rec - spec_v).max())})
    return out


def table2_markdown(rows: list[dict]) -> list[str]:
    f = lambda v: ", ".join(f"{x:.2f}" for x in v)  # noqa: E731
    lines = ["| group | step | specified | paper measured | paper max err | simulated prototype | sim max err |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['group']} | {r['step']} | {f(r['spec'])} | {f(r['paper'])} | {r['paper_max_err']:.2f} | "
                     f"{f(r['simulated'])} | {r['simulated_max_err']:.2f} |")
    return lines


def fig8_study(spec: inc.IncrementalSpec, path: Path | None = None, duration_s: float = 4.0) -> dict:
    """The paper's Fig. 8 study: white noise of (-4, 0) counts on the four readouts while the
    shaft is at 45 deg inclination and spins; errors of the integrated angles against time,
    with and without the noise.  Returns the final errors (deg) and writes a plot to ``path``."""
    import dataclasses

    fps = spec.frame_rate_hz
    t = np.arange(int(duration_s * fps) + 1) / fps
    # tilt to 45 deg about X in the first second (cosine profile), then spin about the shaft
    ramp = np.clip(t / 1.0, 0, 1)
    tilt = np.deg2rad(45.0) * 0.5 * (1 - np.cos(np.pi * ramp))
    spin = np.deg2rad(-20.0) * np.clip(t - 1.0, 0, None)
    R = cv.matrix_from_paper_angles(tilt, np.zeros_like(t), spin)
    counts = inc.simulate_counts(spec, R, t)
    noisy_spec = dataclasses.replace(spec, missed_count_low=-4.0, missed_count_high=0.0)
    clean = inc.integrate_counts(dataclasses.replace(spec, missed_count_low=0.0, missed_count_high=0.0), counts)
    noisy = inc.integrate_counts(noisy_spec, counts, rng=np.random.default_rng(spec.seed))
    idx = np.minimum(np.searchsorted(t, clean.t_s), len(t) - 1)
    truth = cv.paper_angles_from_matrix(R[idx])[:, :3]
    e_clean = np.rad2deg(clean.phi - truth)
    e_noisy = np.rad2deg(noisy.phi - truth)
    if path is not None:
        from .plots import pyplot, save

        fig, ax = pyplot().subplots(3, 1, figsize=(7, 7), sharex=True)
        for k, name in enumerate(("phi_X", "phi_Y", "phi_z")):
            ax[k].plot(clean.t_s, e_clean[:, k], label="counts only (quantisation)")
            ax[k].plot(clean.t_s, e_noisy[:, k], label="with white noise (-4, 0) counts")
            ax[k].set_ylabel(f"{name} error (deg)")
        ax[0].legend(fontsize=8)
        ax[0].set_title("Fig. 8 study: missed counts at 45 deg inclination (simulated prototype)")
        ax[-1].set_xlabel("time (s)")
        save(fig, path)
    return {"final_error_clean_deg": e_clean[-1].tolist(), "final_error_noisy_deg": e_noisy[-1].tolist(),
            "max_error_noisy_deg": np.abs(e_noisy).max(axis=0).tolist()}
