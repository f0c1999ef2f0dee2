"""The calibration report: parameters with their 1-sigma uncertainties, residual maps per
sensor, the coverage of the pose cone, and the warnings (:func:`write_report`).

Files in the report folder: ``report.md``, ``calibration.json`` (every figure of the report as
data), ``residuals_<sensor>.png`` (the mean absolute residual over the image, before with the
nominal rig and after with the calibrated one), ``coverage.png`` (the shaft directions of the
recording in the cone and the spin range).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..core.conventions import patent_angles_from_matrix
from ..io import files as gio
from ..rig.spec import Rig
from .bundle import PARAMETERS, UNITS, Calibration

__all__ = ["write_report", "coverage"]


def coverage(R_stator_from_rotor: np.ndarray, max_inclination_deg: float, bins: int = 6) -> dict:
    """How much of the pose cone a recording visited: the shaft's inclination from +X (deg) and
    azimuth about it, binned into ``bins`` rings x 12 sectors over the cone; the share of cells
    visited, the largest inclination, and the spin range (deg) of the recording."""
    R = np.asarray(R_stator_from_rotor, float)
    u = R[:, :, 0]
    incl = np.rad2deg(np.arccos(np.clip(u[:, 0], -1, 1)))
    az = np.rad2deg(np.arctan2(u[:, 2], u[:, 1])) % 360.0
    ring = np.minimum((incl / max(max_inclination_deg, 1e-9) * bins).astype(int), bins - 1)
    sector = (az / 30.0).astype(int) % 12
    cells = set(zip(ring[incl > 1e-6].tolist(), sector[incl > 1e-6].tolist()))
    spin = patent_angles_from_matrix(R)[:, 3]
    spin_deg = np.rad2deg(np.unwrap(spin))
    return {
        "cells_visited": len(cells),
        "cells": bins * 12,
        "share": len(cells) / (bins * 12),
        "max_inclination_deg": float(incl.max()),
        "spin_range_deg": float(np.ptp(spin_deg)),
        "inclination_deg": incl,
        "azimuth_deg": az,
    }


def _residual_map(cam, assoc, residuals, sensor_index, cell_px: int = 12):
    sel = assoc.sensor == sensor_index
    h, w = cam.height_px, cam.width_px
    ny, nx = int(np.ceil(h / cell_px)), int(np.ceil(w / cell_px))
    uv = assoc.uv_px[sel]
    iy = np.clip((uv[:, 1] + 0.5) // cell_px, 0, ny - 1).astype(int)
    ix = np.clip((uv[:, 0] + 0.5) // cell_px, 0, nx - 1).astype(int)
    tot = np.zeros((ny, nx))
    cnt = np.zeros((ny, nx))
    np.add.at(tot, (iy, ix), np.abs(residuals[sel]))
    np.add.at(cnt, (iy, ix), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, tot / cnt, np.nan)


def _figures(cal: Calibration, nominal: Rig, tmp: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    for s, cam in enumerate(nominal.cameras):
        before = _residual_map(cam, cal.first_association, cal.residuals_before, s)
        after = _residual_map(cal.rig.cameras[s], cal.association, cal.residuals_after, s)
        fig, axs = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
        for ax, m, title in ((axs[0], before, "nominal rig"), (axs[1], after, "calibrated rig")):
            ok = np.isfinite(m).any()
            rms = np.sqrt(np.nanmean(m**2)) if ok else float("nan")
            im = ax.imshow(
                m,
                cmap="viridis",
                vmin=0.0,
                vmax=np.nanmax(m) if ok else 1.0,
                extent=(-0.5, cam.width_px - 0.5, cam.height_px - 0.5, -0.5),
            )
            ax.set_title(
                f"{cam.name}, {title}: mean |residual| per 12 px cell\n(cell RMS {rms:.3f} px; own colour scale)",
                fontsize=8,
            )
            ax.set_xlabel("u (px)")
            ax.set_ylabel("v (px)")
            fig.colorbar(im, ax=ax, label="px")
        fn = f"residuals_{cam.name}.png"
        fig.savefig(tmp / fn, dpi=110)
        plt.close(fig)
        names.append(fn)
    cov = coverage(cal.R_stator_from_rotor, nominal.max_inclination_deg)
    fig = plt.figure(figsize=(5.2, 5.0), constrained_layout=True)
    ax = fig.add_subplot(projection="polar")
    ax.scatter(np.deg2rad(cov["azimuth_deg"]), cov["inclination_deg"], s=4)
    ax.set_rmax(nominal.max_inclination_deg)
    ax.set_title(
        f"shaft directions of {len(cal.R_stator_from_rotor)} frames: inclination from +X (radius, deg), "
        f"azimuth about X\n{cov['cells_visited']} of {cov['cells']} cone cells visited; spin range "
        f"{cov['spin_range_deg']:.0f} deg",
        fontsize=8,
    )
    fig.savefig(tmp / "coverage.png", dpi=110)
    plt.close(fig)
    names.append("coverage.png")
    return names


def _defocus_line(cal: Calibration, nominal: Rig) -> str:
    """The report's line on the rig's defocus blur (what ``recover --line-fit profile`` models)."""
    d, nom = cal.defocus, nominal.blur.defocus_sigma_px
    if d is None:
        return f"- Defocus blur: not estimated; the nominal rig's sigma {nom:g} px is kept."
    return (
        f"- Defocus blur: sigma {cal.rig.blur.defocus_sigma_px:.3f} px (nominal {nom:g} px), from the line "
        f"profiles of {d.sites} sites in {d.frames} frames (median profile-fit residual {100 * d.residual:.2f} % "
        "of full scale)."
    )


def write_report(cal: Calibration, nominal: Rig, out_dir: str | Path, force: bool = False, command: str = "") -> Path:
    """Write the calibration report into ``out_dir`` (nothing replaced without ``force``)."""
    cov = coverage(cal.R_stator_from_rotor, nominal.max_inclination_deg)
    out = Path(out_dir)
    data = {
        "gauge": cal.gauge,
        "residual_px": cal.residual_px,
        "warnings": cal.warnings,
        "defocus_sigma_px": {
            "nominal": float(nominal.blur.defocus_sigma_px),
            "calibrated": float(cal.rig.blur.defocus_sigma_px),
            "estimated": cal.defocus is not None,
        },
        "frames": int(len(cal.R_stator_from_rotor)),
        "points": int(len(cal.association)),
        "skipped_frames": [list(x) for x in cal.association.skipped],
        "coverage": {k: v for k, v in cov.items() if not isinstance(v, np.ndarray)},
        "sensors": {
            n: {
                p: {
                    "nominal": cal.nominal[n][p],
                    "calibrated": cal.params[n][p],
                    "sigma": cal.sigma[n][p],
                    "prior_share": cal.prior_share[n][p],
                    "unit": UNITS[p],
                }
                for p in PARAMETERS
            }
            for n in cal.params
        },
    }
    lines = ["# Calibration report", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += [
        f"- Frames measured: {data['frames']} ({len(cal.association.skipped)} skipped); line points: {data['points']}.",
        f"- Residual RMS: {cal.residual_px['before']:.4f} px with the nominal rig, "
        f"{cal.residual_px['after']:.4f} px with the calibrated one (every frame's pose fitted).",
        f"- Stator frame ({cal.gauge.split(':')[0]}): {cal.gauge.split(': ', 1)[1]}.",
        f"- Pose cone coverage: {cov['cells_visited']} of {cov['cells']} cells (6 inclination rings x 12 "
        f"sectors out to {nominal.max_inclination_deg:g} deg), largest inclination "
        f"{cov['max_inclination_deg']:.1f} deg, spin range {cov['spin_range_deg']:.0f} deg.",
        _defocus_line(cal, nominal),
        "",
    ]
    lines += [
        "## Parameters",
        "",
        "1-sigma from the adjustment's information, scaled by the residuals' own scatter. `prior` is the "
        "posterior sigma over the prior's: near 1, the recording does not see the parameter.",
        "",
        "| sensor | parameter | unit | nominal | calibrated | 1-sigma | prior |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in cal.params:
        for p in PARAMETERS:
            share = cal.prior_share[n][p]
            if not np.isfinite(share):
                lines.append(f"| {n} | {p} | {UNITS[p]} | {cal.nominal[n][p]:.5g} | fixed | n/a | n/a |")
                continue
            lines.append(
                f"| {n} | {p} | {UNITS[p]} | {cal.nominal[n][p]:.5g} | {cal.params[n][p]:.5g} | "
                f"{cal.sigma[n][p]:.2g} | {share:.2f} |"
            )
    lines += ["", "## Warnings", ""]
    lines += [f"- {w}" for w in cal.warnings] or ["- none"]
    lines += ["", "## Figures", ""]
    with gio.staged_directory(out, force=force) as tmp:
        figs = _figures(cal, nominal, tmp)
        lines += [f"![{f}]({f})" for f in figs]
        gio.atomic_write_text(tmp / "report.md", "\n".join(lines) + "\n")
        gio.atomic_write_text(tmp / "calibration.json", json.dumps(data, indent=1, default=float) + "\n")
    return out
