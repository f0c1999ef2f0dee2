"""The bench's report: the printed tables and ``report.md`` / ``results.json`` / ``plots/``
of a :func:`gridvision.tools.bench.run_bench` result (every case's statuses, errors, wrong-ok count,
error / protection ratio and throughput), with the command, versions, machine and peak memory."""

from __future__ import annotations

import json
import platform
import resource
import sys
from pathlib import Path

import numpy as np

from ..core.version import __version__
from ..rig.spec import Rig, rig_to_toml

__all__ = ["case_table", "integrity_table", "motor_table", "write_report", "peak_memory_mb"]


def _fmt3(v) -> str:
    return " / ".join(f"{x:.4f}" if np.isfinite(x) else "-" for x in v[1:])


def _na(x, fmt: str = ".0f") -> str:
    """A figure, or ``n/a`` where it does not apply (NaN, None)."""
    return "n/a" if x is None or not np.isfinite(x) else format(x, fmt)


def _ratio(x: float) -> str:
    if np.isnan(x):
        return "-"
    return "inf" if np.isinf(x) else f"{x:.2f}"


def case_table(cases: list) -> list[str]:
    """Markdown rows per case (``cases``: :class:`gridvision.tools.bench.CaseResult`): statuses,
    errors, integrity (wrong-ok: ok frames farther from the truth than their protection level,
    or without one; the largest error / protection ratio; ok frames above 0.5 deg) and speed."""
    head = (
        "| suite | case | frames | ok % | ambiguous % | lost % | wrong-ok | max err / prot | ok > 0.5 deg | "
        "max X / Y / Z (deg) | RMS X / Y / Z (deg) | p99 X / Y / Z (deg) | render fps | recover fps | "
        "readout fps |"
    )
    lines = [head, "|" + "---|" * 15]
    for c in cases:
        d = c.as_dict()
        n = max(c.frames, 1)
        wrong = "-" if c.wrong_ok is None else str(c.wrong_ok)
        ratio = "-" if c.wrong_ok is None or d["ok"] == 0 else _ratio(c.max_error_over_protection)
        if not getattr(c, "has_status", True) or c.frames == 0:
            # no status to count: a path that gives poses only (fusion's incremental and fused
            # rows), or no frames (a motor case without the encoder in the loop)
            status = ["n/a"] * 6
        else:
            status = [
                f"{100 * d['ok'] / n:.1f}",
                f"{100 * d['ambiguous'] / n:.1f}",
                f"{100 * d['lost'] / n:.1f}",
                wrong,
                ratio,
                str(c.ok_above_half_deg),
            ]
        lines.append(
            f"| {c.suite} | {c.case} | {c.frames} | {' | '.join(status)} | {_fmt3(d['max_deg'])} | "
            f"{_fmt3(d['rms_deg'])} | {_fmt3(d['p99_deg'])} | "
            f"{_na(d['render_fps'])} | {_na(d['recover_fps'])} | {_na(d['readout_fps'])} |"
        )
    return lines


def integrity_table(cases: list) -> list[str]:
    """Per hostile case of the integrity suite: statuses frame by frame (o ok, a ambiguous,
    L lost, B bad-image), wrong-ok, the largest error / protection ratio and what it broke."""
    lines = [
        "| class | case | frames | statuses | ok | wrong-ok | wrong-ambiguous | max err / prot | "
        "max ok error (deg) | expectations broken |",
        "|" + "---|" * 10,
    ]
    for c in cases:
        for p in c.extra.get("per_case", []):
            viol = "; ".join(p["violations"]).replace("|", "/") or "none"
            lines.append(
                f"| {c.case} | {p['case']} | {p['frames']} | `{p['statuses']}` | {p['ok']} | "
                f"{p['wrong_ok']}{'' if p.get('promise', True) else ' (no promise)'} | "
                f"{p.get('wrong_ambiguous', 0)} | "
                f"{_ratio(p['max_error_over_protection']) if p['ok'] else '-'} | "
                f"{p['max_ok_error_deg']:.4g} | {viol} |"
            )
    return lines


def motor_table(cases: list) -> list[str]:
    """Markdown rows per case of the ``motor`` suite: feedback, window, frame rate, latency,
    tracking error (RMS and max, deg), the encoder's frames ok, allocation energy, how much the
    currents jump from tick to tick, the clamp, the allocation's fallbacks, coasting ticks."""
    lines = [
        "| case | feedback | window | frame rate (fps) | latency (ms) | tracking RMS (deg) | tracking max (deg) | "
        "frames ok | energy (A-turns^2 s) | current step RMS (A-turns) | clamped % | fallbacks | coast ticks |",
        "|" + "---|" * 13,
    ]
    for c in cases:
        e = c.extra
        fps = "-" if not np.isfinite(e["frame_rate_hz"]) else f"{e['frame_rate_hz']:.0f}"
        lat = "-" if not np.isfinite(e["latency_ms"]) else f"{e['latency_ms']:.2f}"
        ok = f"{c.counts['ok']} / {c.frames}" if c.frames else "n/a"
        lines.append(
            f"| {c.case} | {e['feedback']} | {e['window']} | {fps} | {lat} | {e['tracking_rms_deg']:.2g} | "
            f"{e['tracking_max_deg']:.2g} | {ok} | {e['energy_A2_s']:.4g} | {e['current_step_rms_A']:.3g} | "
            f"{100 * e['clamped_fraction']:.1f} | {e['allocation_fallbacks']} | {e['coast_ticks']} |"
        )
    return lines


def _versions() -> dict:
    import cv2
    import numba
    import scipy

    return {
        "gridvision": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "opencv": cv2.__version__,
        "numba": numba.__version__,
    }


def _machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    return {"platform": platform.platform(), "cpu": cpu, "cores": os.cpu_count()}


def peak_memory_mb() -> float:
    """Peak resident memory of this process (MB), from getrusage."""
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024.0 if sys.platform != "darwin" else kb / 1024.0 / 1024.0


def write_report(result: dict, rig: Rig, out_dir: Path, command: str, seconds: float) -> dict:
    """Write report.md, results.json and plots/*.png into ``out_dir``; returns the JSON."""
    from ..io import files as gio
    from ..motion import plots

    out_dir = Path(out_dir)
    (out_dir / "plots").mkdir(parents=True, exist_ok=True)
    cases = result["cases"]
    figures = plots.make_all(result, out_dir / "plots")
    motor = [c for c in cases if c.suite == "motor"]
    if motor:
        figures.append(plots.motor_bench(motor, out_dir / "plots" / "motor_tracking.png"))
    limit_cases = [c for c in cases if c.suite == "limit"]
    if limit_cases:
        from .limitbench import limit_plot

        figures.append(limit_plot(limit_cases, out_dir / "plots" / "limit.png"))
    data = {
        "command": command,
        "seconds": seconds,
        "peak_memory_mb": peak_memory_mb(),
        "versions": _versions(),
        "machine": _machine(),
        "rig": rig.name,
        "cases": [c.as_dict() for c in cases],
        "table2": result.get("table2"),
        "plots": [str(p.relative_to(out_dir)) for p in figures],
    }
    md = _results_section(rig, command, seconds, data, cases)
    integrity = [c for c in cases if c.suite == "integrity"]
    if integrity:
        md += _integrity_section(integrity)
    if motor:
        md += _motor_section(motor)
    if limit_cases:
        md += _limit_section(limit_cases)
    if result.get("table2"):
        md += _table2_section(result["table2"])
    md += ["## Plots", ""] + [f"![{p.stem}](plots/{p.name})" for p in figures] + [""]
    md += ["## Rig", "", "```toml", rig_to_toml(rig), "```", ""]
    gio.atomic_write_text(out_dir / "report.md", "\n".join(md))
    gio.atomic_write_text(out_dir / "results.json", json.dumps(data, indent=2, default=float) + "\n")
    return data


def _results_section(rig: Rig, command: str, seconds: float, data: dict, cases: list) -> list[str]:
    """The report's title, run facts, the note on what the errors mean, and the Results table (markdown lines)."""
    return [
        f"# gridvision benchmark: rig `{rig.name}`",
        "",
        f"Command: `{command}`  ",
        f"Wall time: {seconds:.1f} s; peak memory {data['peak_memory_mb']:.0f} MB  ",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in data["versions"].items()) + "  ",
        f"Machine: {data['machine']['cpu']}, {data['machine']['cores']} cores, {data['machine']['platform']}",
        "",
        "Errors are the rotation R_est R_true^T in degrees, about stator X, Y, Z (`gridvision.motion.evaluate`), "
        "over the frames a user may use: `ok` ones, and `ambiguous` ones whose only ambiguity is the "
        "grid's spin symmetry (their error taken modulo it). p99 is read from a fixed logarithmic "
        "histogram (bins of about 1 %, upper edge). Rendering is the exact backend; recovery sees only "
        "images and the rig. fps are per frame set (all sensors) on one core; readout fps is the CCD "
        "timing model's rate for the window read. Integrity: **wrong-ok** counts `ok` frames whose "
        "error exceeds their own `protection_deg` (an `ok` frame without a finite one counts too: it "
        "makes no promise); max err / prot is the largest error / protection ratio over `ok` frames "
        "(above 1 is a broken promise); ok > 0.5 deg counts `ok` frames above 0.5 deg whatever their "
        "protection level.",
        "",
        "## Results",
        "",
        *case_table(cases),
        "",
    ]


def _integrity_section(integrity: list) -> list[str]:
    """The report's section on the hostile-input corpus (markdown lines)."""
    return [
        "## Integrity: the hostile-input corpus",
        "",
        "Each class of `gridvision.tools.hostile` (file classes excepted: `tests/tools/test_hostile.py` runs "
        "those through the CLI) recovered in memory; availability is the class's ok %. Per case, "
        "the statuses frame by frame and the expectations it broke (every case expects no "
        "wrong-ok; some expect more: frames that must not be ok, re-acquisition).",
        "",
        *integrity_table(integrity),
        "",
    ]


def _motor_section(motor: list) -> list[str]:
    """The report's section on the motor's closed loop (markdown lines)."""
    e0 = motor[0].extra
    return [
        "## The motor's closed loop",
        "",
        f"`gridvision.motor.sim` on `{e0['motion']}` ({e0['duration_s']:g} s), motor `{e0['motor']}`, the "
        "patent's allocation, computed torque at wn = 30 rad/s: the rotor against the reference (tracking "
        "error, the angle of R_true R_des^T) when the controller gets the true state, the encoder's poses "
        "(frames rendered and tracked in the loop, one frame of latency, the rotor model predicting over it), "
        "or a perfect sensor with the encoder's timing (`delayed`). The encoder's own frame errors are in the "
        "Results table above.",
        "",
        *motor_table(motor),
        "",
    ]


def _limit_section(limit_cases: list) -> list[str]:
    """The report's section on the error against the physical limit (markdown lines)."""
    from .limitbench import limit_table

    return [
        "## The physical limit",
        "",
        "RMS total error of ok frames against the Cramér-Rao bound of the windows "
        "read (`gridvision.limit`, docs/limit.md); efficiency = RMS / bound (1 is the limit).",
        "",
        *limit_table(limit_cases),
        "",
    ]


def _table2_section(table2: list) -> list[str]:
    """The report's section setting the paper's Table 2 beside gridvision's values (markdown lines)."""
    md = [
        "## The paper's Table 2 beside gridvision",
        "",
        "Specified (phi_X, phi_Y, phi_z), the paper's measured values (Lee & Zhou 2003, dual "
        "optical-mouse encoder), and gridvision's recovered values (mean over the frames held at "
        "that step) for the same motion; max err is the largest deviation from the specification, "
        "recomputed from the values (the paper's own printed max error beside it; they differ where "
        "the paper's column does, e.g. row Y,2).",
        "",
        "| group | step | specified | paper measured | paper max err (recomputed / printed) | gridvision | "
        "gridvision max err |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in table2:
        f = lambda v: ", ".join(f"{x:.2f}" for x in v)  # noqa: E731
        # n/a: a step this run did not hold (a quick run tracks two of the six groups)
        g = lambda v: "n/a" if not np.all(np.isfinite(v)) else ", ".join(f"{x:.4f}" for x in v)  # noqa: E731
        pr = r.get("paper_printed_max_err")
        printed = "n/a" if pr is None else f"{pr:.2f}"
        md.append(
            f"| {r['group']} | {r['step']} | {f(r['spec'])} | {f(r['paper'])} | {r['paper_max_err']:.2f} / "
            f"{printed} | {g(r['gridvision'])} | {_na(r['gridvision_max_err'], '.4f')} |"
        )
    md.append("")
    return md
