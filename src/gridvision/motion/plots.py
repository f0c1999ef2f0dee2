"""Report figures (matplotlib, Agg backend, PNG): a motion over time in the style of the
paper's Fig. 7 panels, error histograms (gross errors included), error against noise, lock loss
against speed, availability and wrong-ok of the integrity suite."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core import conventions as cv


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
    """(a) recovered phi_X, phi_Y, phi_z (wide coloured lines) against time with the specified
    motion drawn on top of them (thin black dashes, visible where the two agree), the Table 2
    groups' starts marked and named; (b) the error (deg, log axis) with the same marks."""
    plt = pyplot()
    t = np.asarray(series["t_s"])
    R = np.asarray(series["R"])
    have = np.isfinite(R).all(axis=(1, 2))
    ang = np.full((len(t), 3), np.nan)
    if have.any():
        ang[have] = np.rad2deg(cv.paper_angles_from_matrix(R[have])[:, :3])
    truth = np.rad2deg(cv.paper_angles_from_matrix(np.asarray(series["R_true"]))[:, :3])
    err = np.asarray(series["err"])[:, 0]
    fig, ax = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    for k, (name, c) in enumerate((("phi_X", "C0"), ("phi_Y", "C1"), ("phi_z", "C2"))):
        ax[0].plot(t, ang[:, k], color=c, lw=2.5, alpha=0.55, label=f"{name} recovered")
    for k in range(3):
        ax[0].plot(t, truth[:, k], color="k", lw=0.9, ls=(0, (4, 3)), label="specified" if k == 0 else None)
    # where each group starts: the first frame labelled "GROUP,STEP" of another group than the one
    # before ("moving" frames belong to the group they leave)
    starts, current = [], None
    for ts, lab in zip(t, series.get("label") or []):
        g = str(lab).split(",")[0] if "," in str(lab) else None
        if g is not None and g != current:
            starts.append((float(ts), g))
            current = g
    for a in ax:
        for ts, _ in starts[1:]:
            a.axvline(ts, color="0.5", lw=0.8, ls=":")
    top = ax[0].get_ylim()[1]
    for ts, g in starts:
        ax[0].text(ts, top, f" {g}", va="top", ha="left", fontsize=8, color="0.3")
    ax[0].set_ylabel("angle (deg)")
    ax[0].legend(fontsize=8, loc="lower left", ncol=4)
    ax[0].set_title("(a) rotations about X, Y and z, Table 2 motions (dotted lines: a group starts)")
    ax[1].semilogy(t, np.where(err > 0, err, np.nan), lw=0.8)
    ax[1].set_ylabel("error (deg)")
    ax[1].set_xlabel("time (s)")
    ax[1].set_title("(b) orientation error")
    return save(fig, path)


def histogram_range(cases) -> tuple[float, float]:
    """x-axis range (deg) of the error histograms, adapted to the errors: from just below the
    smallest (the lower edge of its bin, at least 1e-7) to 1.5 x the largest (up to 360 deg), so
    that every gross error is drawn and no decade is empty for nothing; at least one decade wide
    (1e-5 .. 1 deg when no case has an error)."""
    from .evaluate import ERROR_BIN_EDGES_DEG

    lo, hi = np.inf, 0.0
    for c in cases:
        nz = np.flatnonzero(c.errors.hist[0])
        if len(nz) == 0:
            continue
        lo = min(lo, max(ERROR_BIN_EDGES_DEG[nz[0]], 1e-7) / 1.2)
        hi = max(hi, min(360.0, float(c.errors.max[0]) * 1.5))
    if not np.isfinite(lo):
        return 1e-5, 1.0
    return min(lo, hi / 10.0), hi


def error_histograms(cases, path: Path, title: str = "error histograms") -> Path:
    """Counts of frames per (log) error bin, total rotation error of the frames a user may use;
    the axis adapts to the errors (:func:`histogram_range`: it reaches the largest, up to 360 deg,
    so gross errors are drawn), counts are on a log scale so that a single gross error shows,
    each case has its own marker and is offset by 2 % along the axis from the one before (so
    that identical cases do not hide each other), and each legend entry gives its number of
    frames N and its largest error."""
    from .evaluate import ERROR_BIN_EDGES_DEG

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    centres = np.sqrt(ERROR_BIN_EDGES_DEG[1:] * np.maximum(ERROR_BIN_EDGES_DEG[:-1], 1e-8))
    markers = "os^vD<>pXh"
    drawn = 0
    for c in cases:
        h = c.errors.hist[0]
        if h.sum() == 0:
            continue
        # merge bins by 8 for a readable curve
        hm = h[: len(h) // 8 * 8].reshape(-1, 8).sum(axis=1).astype(float)
        cm = centres[: len(h) // 8 * 8].reshape(-1, 8).mean(axis=1) * 1.02**drawn
        hm[hm == 0] = np.nan
        ax.plot(
            cm,
            hm,
            drawstyle="steps-mid",
            marker=markers[drawn % len(markers)],
            ms=4,
            mfc="none",
            lw=1.0,
            label=f"{c.suite}: {c.case} (N = {int(h.sum())}, max {c.errors.max[0]:.3g} deg)",
        )
        drawn += 1
    ax.set_xscale("log")
    ax.set_yscale("log")
    from matplotlib.ticker import ScalarFormatter

    ax.yaxis.set_major_formatter(ScalarFormatter())
    lo, hi = histogram_range(cases)
    ax.set_xlim(lo, hi)
    if lo < 0.5 < hi:
        ax.axvline(0.5, color="grey", lw=0.8, ls=":", label="0.5 deg (ok frames beyond it are counted)")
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
    """Plot of the spacing suite against speed (deg/s, the speeds tested ticked) per grid
    spacing: the share of frames ``lost`` or ``bad-image`` (lock lost: solid) and, apart, the
    share ``ambiguous`` (dashed: the pose fits the image but the rated motion could have carried
    the grid's identity a cell away, so it is not promised -- not a lost lock); returns the file."""
    plt = pyplot()
    from matplotlib.ticker import NullLocator

    fig, ax = plt.subplots(figsize=(7, 4.2))
    speeds = sorted({c.extra["speed_deg_s"] for c in cases})
    for k, d in enumerate(sorted({c.extra["spacing_deg"] for c in cases})):
        sel = sorted((c for c in cases if c.extra["spacing_deg"] == d), key=lambda c: c.extra["speed_deg_s"])
        x = [c.extra["speed_deg_s"] for c in sel]
        lost = [(c.counts["lost"] + c.counts.get("bad-image", 0)) / max(c.frames, 1) for c in sel]
        amb = [c.counts["ambiguous"] / max(c.frames, 1) for c in sel]
        ax.plot(x, lost, "o-", color=f"C{k}", label=f"d = {d:g} deg: lost")
        ax.plot(x, amb, "s--", color=f"C{k}", mfc="none", lw=0.9, label=f"d = {d:g} deg: ambiguous")
    ax.set_xscale("log")
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xticks(speeds, [f"{v:g}" for v in speeds], fontsize=8)
    ax.set_xlabel("rotation speed (deg/s; the speeds tested)")
    ax.set_ylabel("share of frames")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("lock loss against speed (full frames at their readout rate)", fontsize=10)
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
        paths.append(
            error_histograms(
                integrity,
                out_dir / "error_histograms_integrity.png",
                "error histograms, hostile-input corpus (per class)",
            )
        )
        paths.append(integrity_bars(integrity, out_dir / "integrity.png"))
    noise = [c for c in cases if c.suite == "noise"]
    if noise:
        paths.append(error_vs_noise(noise, out_dir / "error_vs_noise.png"))
    spacing = [c for c in cases if c.suite == "spacing"]
    if spacing:
        paths.append(lock_loss_vs_speed(spacing, out_dir / "lock_loss_vs_speed.png"))
    return paths


# --------------------------------------------------------------------------- the motor's closed loop
# (gridvision.motor.sim: results are {feedback name: SimResult})


def motor_tracking_error(results: dict, path: Path) -> Path:
    """Closed loop: tracking error (deg, angle of R_true R_des^T, log scale) against time, one
    curve per feedback, with the encoder's frames that were not ok marked."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, (name, r) in enumerate(results.items()):
        e = r.error_deg[:, 0]
        s = r.summary()
        label = f"{name}: RMS {s['tracking_error_rms_deg']:.2g}, max {s['tracking_error_max_deg']:.2g} deg"
        if np.isfinite(r.frame_rate_hz):
            label += f" ({r.frame_rate_hz:.0f} fps, latency {1e3 * r.latency_s:.2f} ms)"
        ax.semilogy(r.t_s, np.where(e > 0, e, np.nan), lw=0.9, color=f"C{k}", label=label)
        bad = r.frame_status != "ok"
        if bad.any():
            ax.plot(
                r.frame_t_s[bad],
                np.full(int(bad.sum()), max(np.nanmax(e), 1e-9)),
                "x",
                color=f"C{k}",
                ms=4,
                label=f"{name}: {int(bad.sum())} frames not ok",
            )
    rms = [r.summary()["tracking_error_rms_deg"] for r in results.values()]
    if rms and min(rms) > 0:
        ax.set_ylim(bottom=min(rms) / 100)  # not the first ticks' rounding-level errors
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tracking error (deg)")
    ax.legend(fontsize=7, loc="best")
    ref = next(iter(results.values())).reference if results else ""
    ax.set_title(f"closed loop, {ref}: tracking error by feedback")
    return save(fig, path)


def motor_currents(results: dict, path: Path) -> Path:
    """Closed loop: stator pole currents (A-turns) against time, one line per pole, of the run
    fed by the encoder (or the first run); a note when the actuator has no currents."""
    plt = pyplot()
    name = "encoder" if "encoder" in results else next(iter(results))
    r = results[name]
    fig, ax = plt.subplots(figsize=(8, 4))
    n = r.currents.shape[1]
    for j in range(n):
        ax.plot(r.t_s, r.currents[:, j], lw=0.7, label=f"U{j + 1}")
    if n == 0:
        ax.text(0.5, 0.5, "ideal actuator: no currents", ha="center", transform=ax.transAxes)
    elif n <= 12:
        ax.legend(fontsize=6, ncol=min(n, 6), loc="best")
    clamped = r.clamped
    if clamped.any():
        ax.plot(r.t_s[clamped], np.zeros(int(clamped.sum())), "|", color="k", ms=6, label="U_max clamp")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("current (A-turns)")
    ax.set_title(
        f"{r.reference}: currents per stator pole ({name} feedback, {100 * clamped.mean():.1f} % of ticks clamped)",
        fontsize=10,
    )
    return save(fig, path)


def motor_energy(results: dict, path: Path) -> Path:
    """Closed loop: the allocation's cost 1/2 U^T U (A-turns^2) against time and its running
    integral, one colour per feedback."""
    plt = pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for k, (name, r) in enumerate(results.items()):
        e = np.where(np.isfinite(r.energy), r.energy, 0.0)
        dt = np.diff(r.t_s, prepend=r.t_s[0])
        ax[0].plot(r.t_s, e, lw=0.7, color=f"C{k}", label=name)
        ax[1].plot(r.t_s, np.cumsum(e * dt), lw=1.0, color=f"C{k}", label=f"{name}: {np.sum(e * dt):.4g} A^2 s")
    ax[0].set_ylabel("1/2 U^T U (A-turns^2)")
    ax[0].legend(fontsize=7)
    ax[1].set_ylabel("integral (A-turns^2 s)")
    ax[1].set_xlabel("time (s)")
    ax[1].legend(fontsize=7)
    ref = next(iter(results.values())).reference if results else ""
    ax[0].set_title(f"closed loop, {ref}: allocation energy")
    return save(fig, path)


def motor_bench(cases, path: Path) -> Path:
    """The bench's ``motor`` suite: (a) tracking error RMS (deg) against the encoder's frame
    rate on the quarter window, for the encoder and for a perfect sensor with its timing, with
    the controller's model exact (solid) and 20 % off in inertia (dashed), true-state feedback
    as horizontal lines; (b) the encoder's tracking error (RMS, max) against the readout window
    (each at its readout rate), with the share of frames not ok."""
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    pred = [c for c in cases if c.extra.get("prediction") == "model" and c.extra.get("allocation") == "patent"]
    base = [c for c in pred if c.extra.get("model_inertia_error", 0) == 0]
    k = 0
    for err, tag, ls in ((0.0, "", "-"), (0.2, ", model +20 %", "--")):
        sub = [c for c in pred if c.extra.get("model_inertia_error", 0) == err]
        for fb, label in (("encoder", "encoder in the loop"), ("delayed", "perfect sensor, same timing")):
            sel = sorted(
                (c for c in sub if c.extra["feedback"] == fb and c.extra["window_label"] == "quarter"),
                key=lambda c: c.extra["frame_rate_hz"],
            )
            if sel:
                ax[0].loglog(
                    [c.extra["frame_rate_hz"] for c in sel],
                    [c.extra["tracking_rms_deg"] for c in sel],
                    "o" + ls,
                    color=f"C{k % 10}",
                    label=f"{label}{tag}",
                )
                k += 1
        for c in sub:
            if c.extra["feedback"] == "truth":
                ax[0].axhline(
                    c.extra["tracking_rms_deg"],
                    color="k",
                    lw=0.8,
                    ls=":" if err == 0 else "-.",
                    label=f"true-state feedback{tag}",
                )
    xs = sorted({c.extra["frame_rate_hz"] for c in pred if c.extra["window_label"] == "quarter"})
    if xs:
        ax[0].set_xticks(xs, [f"{x:.0f}" for x in xs])
        ax[0].minorticks_off()
    ax[0].set_xlabel("frame rate (fps; latency one frame)")
    ax[0].set_ylabel("tracking error RMS (deg)")
    ax[0].legend(fontsize=6, loc="center right")
    ax[0].set_title("(a) against frame rate, quarter window")
    enc = [c for c in base if c.extra["feedback"] == "encoder"]
    win = [c for c in enc if c.extra["window_label"] != "quarter"]
    quarter = [c for c in enc if c.extra["window_label"] == "quarter"]
    if quarter:
        win.append(max(quarter, key=lambda c: c.extra["frame_rate_hz"]))
    win.sort(key=lambda c: c.extra["frame_rate_hz"])
    if win:
        x = np.arange(len(win))
        ax[1].semilogy(x, [c.extra["tracking_rms_deg"] for c in win], "o-", label="RMS")
        ax[1].semilogy(x, [c.extra["tracking_max_deg"] for c in win], "x--", label="max")
        lost = [1.0 - c.counts["ok"] / max(c.frames, 1) for c in win]
        ax[1].set_xticks(
            x,
            [
                f"{c.extra['window_label']} ({c.extra['window'].split(' (')[-1].rstrip(')')})\n"
                f"{c.extra['frame_rate_hz']:.0f} fps, {100 * lf:.0f} % not ok"
                for c, lf in zip(win, lost)
            ],
            fontsize=6,
        )
        ax[1].legend(fontsize=7)
    ax[1].set_ylabel("tracking error (deg)")
    ax[1].set_title("(b) encoder against window size (readout rate)")
    return save(fig, path)
