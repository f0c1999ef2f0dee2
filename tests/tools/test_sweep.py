"""Design sweeps (gridvision.tools.sweep): the sweep file, parameter paths into the rig, the Pareto
front, resuming after an interruption, and a 50-point sweep on a LocalCluster of 2 workers."""

import itertools
import time

import numpy as np
import pytest

from gridvision.cli import main
from gridvision.core.config import ConfigError
from gridvision.rig.spec import preset
from gridvision.tools.cluster import InProcess
from gridvision.tools.sweep import apply_parameter, load_sweep, make_point, pareto_front, read_results, run_sweep

pytest.importorskip("pyarrow")


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


#: cheap points: one sensor, a 34-frame accuracy motion, spins of 4 frames
CHEAP = """
[sweep]
name = "cheap"
rig = "patent-single"
suites = ["accuracy", "lock"]
accuracy_dwell_s = 0.05
accuracy_transition_s = 0.3
lock_frames = 4
lock_speeds_deg_s = [360.0, 1440.0, 5760.0]
"""


# --------------------------------------------------------------------------- the sweep file


def test_a_sweep_file_is_read_with_its_grid(tmp_path):
    spec = load_sweep(
        write(
            tmp_path,
            CHEAP
            + """
[parameters]
"grid.d_alpha_deg,grid.d_beta_deg" = [5, 7.5]
sensor.focal_length_mm = { min = 6.0, max = 12.0, steps = 4 }
"recover.window" = ["quarter", "full"]
[parameters.rig]
rated_speed_deg_s = { min = 100.0, max = 10000.0, steps = 3, log = true }
""",
        )
    )
    keys = [p.key for p in spec.parameters]
    assert keys == [
        "grid.d_alpha_deg,grid.d_beta_deg",
        "sensor.focal_length_mm",
        "recover.window",
        "rig.rated_speed_deg_s",
    ]
    assert spec.parameters[0].values == (5.0, 7.5) and isinstance(spec.parameters[0].values[0], float)
    assert spec.parameters[1].grid_values() == (6.0, 8.0, 10.0, 12.0)
    assert np.allclose(spec.parameters[3].grid_values(), (100.0, 1000.0, 10000.0))
    assert spec.point_count() == 2 * 4 * 2 * 3
    combos = list(spec.combinations())
    # every combination once, in the order of the file (the last key varies fastest)
    assert [tuple(v for _, v in c) for c in combos] == list(
        itertools.product(*(p.grid_values() for p in spec.parameters))
    )


def test_random_points_are_drawn_from_the_ranges_reproducibly(tmp_path):
    text = (
        CHEAP
        + """mode = "random"
samples = 200
seed = 7
[parameters]
"sensor.focal_length_mm" = { min = 6.0, max = 12.0 }
"noise.read_noise_dn" = { min = 0.5, max = 8.0, log = true }
"grid.coding.kind" = ["none", "grey"]
"sensor.width_px" = { min = 160, max = 192 }
"""
    )
    a = list(load_sweep(write(tmp_path, text)).combinations())
    b = list(load_sweep(write(tmp_path, text, "t.toml")).combinations())
    assert a == b and len(a) == 200
    f = np.array([dict(c)["sensor.focal_length_mm"] for c in a])
    n = np.array([dict(c)["noise.read_noise_dn"] for c in a])
    w = [dict(c)["sensor.width_px"] for c in a]
    assert f.min() >= 6.0 and f.max() <= 12.0 and f.std() > 1.0
    assert n.min() >= 0.5 and n.max() <= 8.0 and np.median(n) < 3.0  # log-uniform: median 2.0
    assert {dict(c)["grid.coding.kind"] for c in a} == {"none", "grey"}
    assert all(isinstance(x, int) and 160 <= x <= 192 for x in w)


@pytest.mark.parametrize(
    "params, message",
    [
        ('"grid.spacing" = [1.0]', "'grid.spacing': unknown key 'spacing' (keys of grid: "),
        ('"grid.d_alpha_deg" = [100.0]', "parameters.grid.d_alpha_deg[0]: 100.0 is out of range [0.5, 45] deg"),
        ('"grid.d_alpha_deg" = { min = 1.0, max = 5.0 }', "a range in mode = 'grid' needs steps"),
        ('"grid.d_alpha_deg" = { min = 5.0, max = 1.0, steps = 3 }', "min must be below max"),
        ('"grid.d_alpha_deg" = []', "give at least one value"),
        ('"grid.d_alpha_deg" = "5"', "expected a list of values or a range"),
        ('"sensor[Q9].focal_length_mm" = [8.0]', "no sensor 'Q9' (sensors: Q1)"),
        ('"sensor[3].focal_length_mm" = [8.0]', "the base rig has 1 sensor(s)"),
        ('"motor.poles" = [3]', "expected SECTION.KEY with SECTION one of rig, grid"),
        ('"recover.window" = ["half"]', "'half' is not one of 'quarter', 'full'"),
        ('"sensor.width_px" = [100.5]', "expected a whole number, got 100.5"),
        ('"grid.d_alpha_deg,grid.coding.kind" = [5.0]', "must be of one type"),
    ],
)
def test_bad_parameters_name_the_file_and_the_key(tmp_path, params, message):
    p = write(tmp_path, CHEAP + "[parameters]\n" + params + "\n")
    with pytest.raises(ConfigError) as exc:
        load_sweep(p)
    assert str(p) in str(exc.value) and message in str(exc.value)


@pytest.mark.parametrize(
    "sweep, message",
    [
        ('suites = ["accuracy", "speed"]', "unknown suite 'speed'"),
        ('mode = "random"', "mode = 'random' needs samples >= 1"),
        ("samples = 5", "samples is for mode = 'random'"),
        ('mode = "lattice"', "'lattice' is not one of 'grid', 'random'"),
        ("colour = 1", "unknown key 'colour'"),
    ],
)
def test_bad_sweep_settings_are_refused(tmp_path, sweep, message):
    p = write(tmp_path, f"[sweep]\n{sweep}\n")
    with pytest.raises(ConfigError, match=message):
        load_sweep(p)


def test_too_many_points_are_refused_before_any_work(tmp_path):
    vals = ", ".join(f"{6 + i / 100:.2f}" for i in range(400))
    p = write(
        tmp_path, CHEAP + f'[parameters]\n"sensor.focal_length_mm" = [{vals}]\n"noise.read_noise_dn" = [{vals}]\n'
    )
    with pytest.raises(ConfigError, match="160,000 points: more than 100,000"):
        load_sweep(p)


# --------------------------------------------------------------------------- points


def test_a_parameter_path_changes_that_field_only():
    base = preset("patent-dual")
    r = apply_parameter(base, "sensor[Q2].focal_length_mm", 10.0)
    assert [s.focal_length_mm for s in r.sensors] == [base.sensors[0].focal_length_mm, 10.0]
    r = apply_parameter(base, "sensor.focal_length_mm", 9.0)
    assert [s.focal_length_mm for s in r.sensors] == [9.0, 9.0]
    r = apply_parameter(base, "grid.coding.kind", "grey")
    assert r.grid.coding.kind == "grey" and r.grid.d_alpha_deg == base.grid.d_alpha_deg
    r = apply_parameter(base, "rig.rated_speed_deg_s", 720)
    assert r.rated_speed_deg_s == 720.0 and isinstance(r.rated_speed_deg_s, float)
    rec = {}
    assert apply_parameter(base, "recover.window", "full", rec) is base and rec == {"window": "full"}
    # the rig's own validation runs: 360 / 7 is not a whole number of meridians
    with pytest.raises(ValueError, match="360 / d_beta_deg must be a whole number"):
        apply_parameter(base, "grid.d_beta_deg", 7.0)


def test_the_hash_follows_the_rig_not_the_way_to_it(tmp_path):
    a = load_sweep(write(tmp_path, CHEAP + '[parameters]\n"grid.d_alpha_deg,grid.d_beta_deg" = [4.0]\n', "a.toml"))
    b = load_sweep(
        write(tmp_path, CHEAP + '[parameters]\n"grid.d_alpha_deg" = [4.0]\n"grid.d_beta_deg" = [4.0]\n', "b.toml")
    )
    c = load_sweep(
        write(
            tmp_path,
            CHEAP.replace("lock_frames = 4", "lock_frames = 5")
            + '[parameters]\n"grid.d_alpha_deg,grid.d_beta_deg" = [4.0]\n',
            "c.toml",
        )
    )
    base = a.base_rig()
    pa, pb, pc = (make_point(s, base, 0, next(s.combinations())) for s in (a, b, c))
    assert pa.invalid == pb.invalid == "" and pa.hash == pb.hash  # the same rig, the same cases
    assert pc.hash != pa.hash  # other cases: another result
    bad = load_sweep(write(tmp_path, CHEAP + '[parameters]\n"grid.d_beta_deg" = [7.0]\n', "d.toml"))
    p = make_point(bad, base, 0, next(bad.combinations()))
    assert "360 / d_beta_deg must be a whole number" in p.invalid


def _dominated_brute_force(v, senses):
    """Reference: the front by the definition, one pair at a time (plain Python)."""
    sign = [1 if s == "min" else -1 for s in senses]
    out = []
    for i, a in enumerate(v):
        if any(not np.isfinite(x) for x in a):
            out.append(False)
            continue
        dominated = False
        for j, b in enumerate(v):
            if j == i or any(not np.isfinite(x) for x in b):
                continue
            no_worse = all(sb * b[k] <= sb * a[k] for k, sb in enumerate(sign))
            better = any(sb * b[k] < sb * a[k] for k, sb in enumerate(sign))
            dominated |= no_worse and better
        out.append(not dominated)
    return np.array(out)


def test_the_pareto_front_is_the_non_dominated_points():
    # by hand: (error, lock, fps); b is worse than a everywhere, d ties a and is better in fps
    v = np.array([[0.1, 1000, 300], [0.2, 900, 200], [0.05, 500, 300], [0.1, 1000, 400], [np.nan, 5000, 500]])
    assert pareto_front(v, ["min", "max", "max"]).tolist() == [False, False, True, True, False]
    rng = np.random.default_rng(4)
    for n in (1, 7, 60, 300):
        v = rng.integers(0, 6, (n, 3)).astype(float)  # many ties
        v[rng.random(n) < 0.05, 1] = np.nan
        assert np.array_equal(pareto_front(v, ["min", "max", "max"]), _dominated_brute_force(v, ["min", "max", "max"]))


# --------------------------------------------------------------------------- running, resuming


RESUME = (
    CHEAP.replace('suites = ["accuracy", "lock"]', 'suites = ["lock"]').replace(
        "lock_speeds_deg_s = [360.0, 1440.0, 5760.0]", "lock_speeds_deg_s = [360.0]"
    )
    + """
[parameters]
"sensor.focal_length_mm" = [7.0, 8.0, 9.0]
"recover.window" = ["quarter", "full"]
"""
)


class Interrupt(KeyboardInterrupt):
    pass


def test_an_interrupted_sweep_resumes_where_it_stopped(tmp_path):
    spec = load_sweep(write(tmp_path, RESUME))
    out = tmp_path / "out"

    def stop_after_two(n):
        if n == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        run_sweep(spec, out, InProcess(), on_point=stop_after_two)
    parts = sorted((out / "points").glob("*.parquet"))
    assert len(parts) == 2 and not (out / "report.md").exists()
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in parts}
    ran = []
    s = run_sweep(spec, out, InProcess(), on_point=ran.append)
    assert (s.points, s.ran, s.skipped, s.failed) == (6, 4, 2, 0) and ran == [1, 2, 3, 4]
    for p in parts:  # the finished points were not run again
        assert (p.stat().st_mtime_ns, p.read_bytes()) == before[p.name]
    t = read_results(out)
    assert t.num_rows == 6 and sorted(t.column("point").to_pylist()) == list(range(6))
    assert set(t.column("status").to_pylist()) == {"done"}
    # a third run has nothing left to do
    s = run_sweep(spec, out, InProcess())
    assert (s.ran, s.skipped) == (0, 6)
    assert (out / "report.md").is_file() and (out / "results.parquet").is_file()


def test_the_output_folder_is_not_replaced_without_force(tmp_path, capsys):
    p = write(tmp_path, RESUME.replace('"recover.window" = ["quarter", "full"]', ""))
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert main(["sweep", str(p), "--out", str(other), "--scheduler", "none", "--no-progress"]) == 2
    assert "exists, is not empty and is not a sweep folder (use --force" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "mine"
    assert main(["sweep", str(p), "--out", str(other), "--scheduler", "none", "--no-progress", "--force"]) == 0
    assert not (other / "notes.txt").exists() and (other / "report.md").is_file()
    assert "3 run now, 0 finished before" in capsys.readouterr().out
    # an invalid point is recorded with the reason and not run; it counts as finished
    q = write(tmp_path, CHEAP + '[parameters]\n"grid.d_beta_deg" = [5.0, 7.0]\n', "inv.toml")
    assert main(["sweep", str(q), "--out", str(tmp_path / "inv"), "--scheduler", "none", "--no-progress"]) == 0
    assert "1 invalid" in capsys.readouterr().out
    t = read_results(tmp_path / "inv")
    rows = {r["grid.d_beta_deg"]: r for r in t.to_pylist()}
    assert rows[7.0]["status"] == "invalid" and "360 / d_beta_deg" in rows[7.0]["reason"]
    assert "## Invalid points (1)" in (tmp_path / "inv" / "report.md").read_text()


@pytest.mark.slow
def test_fifty_design_points_on_a_local_cluster(tmp_path, capsys):
    """The issue's done-when: at least 50 points on a LocalCluster (2 worker processes) in CI's
    time, and a report with the Pareto front of accuracy, lock speed and readout rate."""
    import pyarrow.parquet as pq

    p = write(
        tmp_path,
        CHEAP
        + """mode = "random"
samples = 50
seed = 3
[parameters]
"grid.d_alpha_deg,grid.d_beta_deg" = [5.0, 7.5]
"sensor.focal_length_mm" = { min = 6.0, max = 8.0 }
"noise.read_noise_dn" = { min = 0.5, max = 6.0 }
"recover.window" = ["quarter", "full"]
""",
    )
    out = tmp_path / "out"
    t0 = time.perf_counter()
    assert main(["sweep", str(p), "--out", str(out), "--scheduler", "local", "--workers", "2", "--no-progress"]) == 0
    seconds = time.perf_counter() - t0
    cap = capsys.readouterr()
    assert "sweep on Dask (local, 2 workers)" in cap.err
    assert "50 points: 50 run now" in cap.out
    t = pq.read_table(out / "results.parquet").to_pylist()
    assert len(t) == 50 and [r["point"] for r in t] == list(range(50))
    assert {r["status"] for r in t} == {"done"}
    # the front in the table is the non-dominated set of the eligible points, by the definition
    v = np.array(
        [
            [r["rms_deg"], r["lock_speed_deg_s"], r["readout_fps"]] if r["ok_fraction"] >= 0.9 else [np.nan] * 3
            for r in t
        ],
        float,
    )
    front = _dominated_brute_force(v, ["min", "max", "max"])
    assert [r["pareto"] for r in t] == front.tolist() and front.sum() >= 1
    # both windows' readout rates are there (482 fps quarter, 173 full), and lock speeds differ
    assert {round(r["readout_fps"]) for r in t} == {482, 173}
    assert len({r["lock_speed_deg_s"] for r in t}) >= 2
    report = (out / "report.md").read_text()
    assert f"## Pareto front ({int(front.sum())} points)" in report and "![Pareto front](pareto.png)" in report
    assert (out / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    print(f"50-point sweep on 2 workers: {seconds:.1f} s")


# --------------------------------------------------------------------------- issue 21: what the hash and the parts mean


def test_the_hash_changes_with_the_solver_and_the_window(tmp_path):
    """A rerun with another solver (or window) must not reuse the other's finished parts."""
    params = '[parameters]\n"grid.d_alpha_deg,grid.d_beta_deg" = [4.0]\n'
    lsq = load_sweep(write(tmp_path, CHEAP + params, "lsq.toml"))
    pat = load_sweep(write(tmp_path, CHEAP + 'solver = "patent"\n' + params, "patent.toml"))
    full = load_sweep(write(tmp_path, CHEAP + 'window = "full"\n' + params, "full.toml"))
    assert (lsq.solver, pat.solver, full.window) == ("lsq", "patent", "full")
    base = lsq.base_rig()
    h = [make_point(s, base, 0, next(s.combinations())).hash for s in (lsq, pat, full)]
    assert len(set(h)) == 3, h
    # the same holds for a swept recover.solver
    sw = load_sweep(write(tmp_path, CHEAP + '[parameters]\n"recover.solver" = ["lsq", "patent"]\n', "sw.toml"))
    a, b = (make_point(sw, base, i, v).hash for i, v in enumerate(sw.combinations()))
    assert a != b


def test_failed_points_are_not_written_as_finished_and_a_rerun_retries_them(tmp_path, monkeypatch):
    import gridvision.tools.sweep as sweep_mod

    spec = load_sweep(write(tmp_path, RESUME))
    out = tmp_path / "out"
    real_lock = sweep_mod._lock

    def lock_fails_at_8mm(rig, *a, **kw):
        if abs(rig.sensors[0].focal_length_mm - 8.0) < 1e-9:
            raise RuntimeError("broken at 8 mm")
        return real_lock(rig, *a, **kw)

    monkeypatch.setattr(sweep_mod, "_lock", lock_fails_at_8mm)
    s = run_sweep(spec, out, InProcess())
    assert (s.points, s.ran, s.skipped, s.failed) == (6, 4, 0, 2)
    assert "RuntimeError: broken at 8 mm" in s.first_failure
    assert len(list((out / "points").glob("*.parquet"))) == 4
    t = read_results(out)
    assert set(t.column("status").to_pylist()) == {"done"}
    assert 8.0 not in [float(x) for x in t.column("sensor.focal_length_mm").to_pylist()]
    # mended, a rerun runs exactly the two failed points
    monkeypatch.setattr(sweep_mod, "_lock", real_lock)
    s = run_sweep(spec, out, InProcess())
    assert (s.ran, s.skipped, s.failed) == (2, 4, 0)
    assert read_results(out).num_rows == 6
