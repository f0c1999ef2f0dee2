"""Mutation testing of gridvision's modules with mutmut (``./run mutate [MODULE ...]``).

For each module named (default: every module of ``[tool.gridvision.mutate]`` in pyproject.toml)
mutmut mutates ``src/gridvision/<package>/<module>.py`` only and runs only that module's test files (the
table's value), in its own folder ``mutants/<module>/`` (kept: a rerun retries only the mutants
whose code or tests changed).  Then one line per module: mutants, killed, survived, reached by no test, and the score
(killed / all mutants: one that no test reaches counts as not killed).
Survivors are listed with ``--survivors`` (then ``mutmut show NAME`` in ``mutants/<module>``'s
parent shows each; see docs/contributing-mutation.md).

Options: ``--jobs N`` (parallel mutants, default 1: the test machine's cores are shared),
``--fresh`` (forget earlier results of the modules named), ``--survivors``, ``--report-only``
(print the scores of earlier runs, run nothing), ``--only GLOB`` (rerun the matching mutants).

Exit status: 0 when every module named was run (whatever its score), 1 when mutmut failed
(its clean test run did not pass, for one), 2 on a bad argument.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: mutmut's exit codes of a mutant's test run (stats.status_by_exit_code): killed (a test
#: failed), timed out (counted apart: a mutant that only makes the tests slower, or a numba
#: kernel compiled anew for another dtype, is not a failing test), survived
KILLED = {1, 3, 37, -11, -9}
TIMEOUT = {36, -24, 24, 152, 255}
SURVIVED = {0}


def modules() -> dict[str, list[str]]:
    """``{module: [test files]}`` from pyproject.toml's ``[tool.gridvision.mutate]``."""
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return dict(data["tool"]["gridvision"]["mutate"])


def _path(module: str) -> str:
    """``encoder.judge`` -> ``encoder/judge.py`` (under src/gridvision)."""
    return module.replace(".", "/") + ".py"


def resolve(name: str, table: dict) -> str | None:
    """A module of the table by its dotted name or its last name (``judge``)."""
    if name in table:
        return name
    hits = [m for m in table if m.rpartition(".")[2] == name]
    return hits[0] if len(hits) == 1 else None


def score(module: str) -> dict:
    """Counts of the last run of ``module`` from mutmut's ``.meta`` file (mutant -> exit code)."""
    meta = ROOT / "mutants" / module / "src" / "gridvision" / f"{_path(module)}.meta"
    if not meta.is_file():
        return {"module": module, "run": False}
    try:
        codes = json.loads(meta.read_text())["exit_code_by_key"]
    except json.JSONDecodeError:  # a run is writing it now
        return {"module": module, "run": False}
    killed = sorted(k for k, v in codes.items() if v in KILLED)
    survived = sorted(k for k, v in codes.items() if v in SURVIVED)
    no_tests = sorted(k for k, v in codes.items() if v in (5, 33))
    timeouts = sorted(k for k, v in codes.items() if v in TIMEOUT)
    unchecked = sorted(k for k, v in codes.items() if v is None)
    # the score counts every mutant: one that no test reaches (``no tests``) is not killed
    return {
        "module": module,
        "run": True,
        "mutants": len(codes),
        "killed": len(killed),
        "survived": survived,
        "no_tests": no_tests,
        "not_checked": unchecked,
        "timeouts": timeouts,
        "score": len(killed) / len(codes) if codes else float("nan"),
    }


def run_module(module: str, tests: list[str], jobs: int, fresh: bool, only: list[str] | None = None) -> int:
    """One mutmut run of ``module`` in ``mutants/<module>`` (a child process, so that its
    configuration is this module's alone)."""
    work = ROOT / "mutants" / module
    if fresh and work.exists():
        shutil.rmtree(work)
    code = (
        "import sys\n"
        "import mutmut.configuration as c\n"
        "cfg = c._load_config()\n"
        f"cfg.mutants_dir = c._parse_mutants_dir({str(Path('mutants') / module)!r})\n"
        f"cfg.only_mutate = [{f'src/gridvision/{_path(module)}'!r}]\n"
        f"cfg.pytest_add_cli_args_test_selection = {tests!r}\n"
        "c._config = cfg\n"
        "from mutmut.__main__ import cli\n"
        f"sys.exit(cli(['run', '--max-children', '{jobs}', *{list(only or [])!r}], standalone_mode=False))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    env["NUMBA_NUM_THREADS"] = "1"
    return subprocess.call([sys.executable, "-c", code], cwd=ROOT, env=env)


def main(argv=None) -> int:
    table = modules()
    ap = argparse.ArgumentParser(prog="./run mutate", description=__doc__.split("\n\n")[0])
    ap.add_argument("module", nargs="*", help=f"modules to mutate (default all: {', '.join(table)})")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--survivors", action="store_true")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument(
        "--only",
        action="append",
        metavar="GLOB",
        help="run only the mutants matching GLOB (e.g. 'gridvision.rig.camera.x_check_view*'); repeat",
    )
    a = ap.parse_args(argv)
    unknown = [m for m in a.module if resolve(m, table) is None]
    if unknown:
        ap.error(f"unknown module {unknown[0]!r} (modules: {', '.join(table)})")
    a.module = [resolve(m, table) for m in a.module]
    if a.jobs < 1:
        ap.error("--jobs must be at least 1")
    chosen = a.module or list(table)
    rc = 0
    if not a.report_only:
        for m in chosen:
            if run_module(m, table[m], a.jobs, a.fresh, a.only) != 0:
                print(f"mutate: mutmut failed on {m}", file=sys.stderr)
                rc = 1
    print(
        f"{'module':<17} {'mutants':>7} {'killed':>6} {'survived':>8} {'no tests':>8} {'timeout':>7} "
        f"{'unrun':>5}  score  (tests)"
    )
    for m in chosen:
        s = score(m)
        if not s["run"]:
            print(f"{m:<17} {'not run (or a run is writing its results)'}")
            continue
        print(
            f"{m:<17} {s['mutants']:>7} {s['killed']:>6} {len(s['survived']):>8} {len(s['no_tests']):>8} "
            f"{len(s['timeouts']):>7} {len(s['not_checked']):>5}  {100 * s['score']:5.1f}%  ({' '.join(table[m])})"
        )
        if a.survivors:
            for name in s["survived"]:
                print(f"    survived: {name}")
            for name in s["no_tests"]:
                print(f"    no tests: {name}")
            for name in s["timeouts"]:
                print(f"    timeout: {name}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
