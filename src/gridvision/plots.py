"""Report figures (matplotlib, Agg backend, PNG): a motion over time in the style of the
paper's Fig. 7 panels, error histograms (gross errors included), error against noise, lock loss
against speed, availability and wrong-ok of the integrity suite."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import conventions as cv


def pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path) -> Path:
    """Lay out, write as PNG and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path


def motion_panels(series: dict, path: Path) -> Path:
    """(a) recovered and specified phi_X, phi_Y, phi_z against time; (b) the error."""
    plt = pyplot()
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


def histogram_range(cases) -> tuple[float, float]:
    """x-axis range (deg) of the error histograms: from below the smallest error to above the
    largest (up to 360 deg), and at least 1e-5 .. 1 deg, so that gross errors are drawn."""
    from .evaluate import ERROR_BIN_EDGES_DEG

    lo, hi = 1e-5, 1.0
    for c in cases:
        nz = np.flatnonzero(c.errors.hist[0])
        if len(nz) == 0:
            continue
        lo = min(lo, max(ERROR_BIN_EDGES_DEG[nz[0]], 1e-7))
        hi = max(hi, min(360.0, float(c.errors.max[0]) * 1.5))
    return lo, hi


def error_histograms(cases, path: Path, title: str = "error histograms") -> Path:
    """Counts of frames per (log) error bin, total rotation error of the frames a user may use;
    the axis reaches the largest error (up to 180 deg and beyond), counts are on a log scale so
    that a single gross error shows, and each legend entry gives its number of frames N."""
    from .evaluate import ERROR_BIN_EDGES_DEG

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    centres = np.sqrt(ERROR_BIN_EDGES_DEG[1:] * np.maximum(ERROR_BIN_EDGES_DEG[:-1], 1e-8))
    drawn = 0
    for c in cases:
        h = c.errors.hist[0]
        if h.sum() == 0:
            continue
        # merge bins by 8 for a readable curve
        hm = h[: len(h) // 8 * 8].reshape(-1, 8).sum(axis=1).astype(float)
        cm = centres[: len(h) // 8 * 8].reshape(-1, 8).mean(axis=1)
        hm[hm == 0] = np.nan
        ax.plot(cm, hm, drawstyle="steps-mid", marker=".", ms=4,
                label=f"{c.suite}: {c.case} (N = {int(h.sum())}, max {c.errors.max[0]:.3g} deg)")
        drawn += 1
    ax.set_xscale("log")
    ax.set_yscale("log")
    from matplotlib.ticker import ScalarFormatter

    ax.yaxis.set_major_formatter(ScalarFormatter())
    lo, hi = histogram_range(cases)
    ax.set_xlim(lo, hi)
    ax.axvline(0.5, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("orientation error (deg)")
    ax.set_ylabel("frames per bin")
    if drawn:
        ax.legend(fontsize=6)
    ax.set_title(title)
    return save(fig, path)


def integrity_bars(cases, path: Path) -> Path:
    """Per hostile class: availability (share of frames ok) and wrong-ok count."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    names = [c.case for c in cases]
    x = np.arange(len(cases))
    avail = [c.counts["ok"] / max(c.frames, 1) for c in cases]
    ax.bar(x, avail, color="C0", label="availability (share ok)")
    for i, c in enumerate(cases):
        w = c.wrong_ok or 0
        ax.text(i, avail[i] + 0.02, f"{w} wrong-ok", ha="center", fontsize=7, color="C3" if w else "k")
    ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    ax.set_ylim(0, 1.12)
    ax.set_ylabel("share of frames ok")
    ax.set_title("integrity suite: availability and wrong-ok per class")
    return save(fig, path)


def error_vs_noise(cases, path: Path) -> Path:
    """Plot of the noise suite: RMS and max error (deg) against read noise (DN) per blur; returns the file."""
    plt = pyplot()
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
    """Plot of the spacing suite: share of frames not ok against speed (deg/s) per grid spacing; returns the file."""
    plt = pyplot()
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
    """Every plot of a bench result into ``out_dir``; returns the files written."""
    out_dir = Path(out_dir)
    cases = result["cases"]
    paths = []
    if result.get("table2_series") is not None:
        paths.append(motion_panels(result["table2_series"], out_dir / "motion_fig7.png"))
    others = [c for c in cases if c.suite != "integrity"]
    if others:
        # the accuracy suites, and every case with a gross error (an ok frame above 0.5 deg)
        main = [c for c in others if c.suite in ("table2", "random", "window") or c.ok_above_half_deg]
        paths.append(error_histograms(main or others, out_dir / "error_histograms.png"))
    integrity = [c for c in cases if c.suite == "integrity"]
    if integrity:
        paths.append(error_histograms(integrity, out_dir / "error_histograms_integrity.png",
                                      "error histograms, hostile-input corpus (per class)"))
        paths.append(integrity_bars(integrity, out_dir / "integrity.png"))
    noise = [c for c in cases if c.suite == "noise"]
    if noise:
        paths.append(error_vs_noise(noise, out_dir / "error_vs_noise.png"))
    spacing = [c for c in cases if c.suite == "spacing"]
    if spacing:
        paths.append(lock_loss_vs_speed(spacing, out_dir / "lock_loss_vs_speed.png"))
    return paths
