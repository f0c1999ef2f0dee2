"""Report figures (matplotlib, Agg backend, PNG): a motion over time in the style of the
paper's Fig. 7 panels, error histograms, error against noise, lock loss against speed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import conventions as cv


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path) -> Path:
    """Lay out, write as PNG and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def motion_panels(series: dict, path: Path) -> Path:
    """(a) recovered and specified phi_X, phi_Y, phi_z against time; (b) the error."""
    plt = _plt()
    t = np.asarray(series["t_s"])
    R = np.asarray(series["R"])
    have = np.isfinite(R).all(axis=(1, 2))
    ang = np.full((len(t), 3), np.nan)
    if have.any():
        ang[have] = np.rad2deg(cv.paper_angles_from_matrix(R[have])[:, :3])
    truth = np.rad2deg(cv.paper_angles_from_matrix(np.asarray(series["R_true"]))[:, :3])
    err = np.asarray(series["err"])[:, 0]
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for k, (name, c) in enumerate((("phi_X", "C0"), ("phi_Y", "C1"), ("phi_z", "C2"))):
        ax[0].plot(t, truth[:, k], color=c, lw=3, alpha=0.3)
        ax[0].plot(t, ang[:, k], color=c, lw=1, label=f"{name} recovered (thick: specified)")
    ax[0].set_ylabel("angle (deg)")
    ax[0].legend(fontsize=8, loc="best")
    ax[0].set_title("(a) rotations about X, Y and z, Table 2 motions")
    ax[1].semilogy(t, np.where(err > 0, err, np.nan), lw=0.8)
    ax[1].set_ylabel("error (deg)")
    ax[1].set_xlabel("time (s)")
    ax[1].set_title("(b) orientation error")
    return save(fig, path)


def error_histograms(cases, path: Path) -> Path:
    from .bench import _EDGES

    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    centres = np.sqrt(_EDGES[1:] * np.maximum(_EDGES[:-1], 1e-8))
    for c in cases:
        h = c.errors.hist[0]
        if h.sum() == 0:
            continue
        # merge bins by 8 for a readable curve
        hm = h[: len(h) // 8 * 8].reshape(-1, 8).sum(axis=1)
        cm = centres[: len(h) // 8 * 8].reshape(-1, 8).mean(axis=1)
        ax.semilogx(cm, hm / h.sum(), drawstyle="steps-mid", label=f"{c.suite}: {c.case}")
    ax.set_xlabel("orientation error (deg)")
    ax.set_ylabel("fraction of frames")
    ax.set_xlim(1e-5, 1.0)
    ax.legend(fontsize=7)
    ax.set_title("error histograms")
    return save(fig, path)


def error_vs_noise(cases, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    blurs = sorted({c.extra["blur_px"] for c in cases})
    for b in blurs:
        sel = sorted((c for c in cases if c.extra["blur_px"] == b), key=lambda c: c.extra["noise_dn"])
        x = [c.extra["noise_dn"] for c in sel]
        ax.plot(x, [c.errors.summary()["rms"][0] for c in sel], "o-", label=f"RMS, blur {b:g} px")
        ax.plot(x, [c.errors.summary()["max"][0] for c in sel], "x--", label=f"max, blur {b:g} px")
    ax.set_xlabel("read noise sigma (DN at 8 bit)")
    ax.set_ylabel("error (deg)")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    ax.set_title("error against noise")
    return save(fig, path)


def lock_loss_vs_speed(cases, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for d in sorted({c.extra["spacing_deg"] for c in cases}):
        sel = sorted((c for c in cases if c.extra["spacing_deg"] == d), key=lambda c: c.extra["speed_deg_s"])
        x = [c.extra["speed_deg_s"] for c in sel]
        y = [1.0 - c.counts["ok"] / max(c.frames, 1) for c in sel]
        ax.semilogx(x, y, "o-", label=f"d_alpha = d_beta = {d:g} deg")
    ax.set_xlabel("rotation speed (deg/s)")
    ax.set_ylabel("fraction of frames not ok (lock lost)")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(fontsize=8)
    ax.set_title("lock loss against speed (full frames at their readout rate)")
    return save(fig, path)


def make_all(result: dict, out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    cases = result["cases"]
    paths = []
    if result.get("table2_series") is not None:
        paths.append(motion_panels(result["table2_series"], out_dir / "motion_fig7.png"))
    if cases:
        paths.append(error_histograms([c for c in cases if c.suite in ("table2", "random", "window")] or cases,
                                      out_dir / "error_histograms.png"))
    noise = [c for c in cases if c.suite == "noise"]
    if noise:
        paths.append(error_vs_noise(noise, out_dir / "error_vs_noise.png"))
    spacing = [c for c in cases if c.suite == "spacing"]
    if spacing:
        paths.append(lock_loss_vs_speed(spacing, out_dir / "lock_loss_vs_speed.png"))
    return paths
