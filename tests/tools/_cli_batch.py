"""Run many ``gridvision`` command lines in one process, each as its own CLI run: a test driver
(``python tests/tools/_cli_batch.py JOBS.json RESULTS.jsonl``) that pays Python's and the
kernels' start-up once instead of once per command.

JOBS.json: a list of ``{"name": ..., "argv": [...], "timeout_s": ...}``.  Each job calls
:func:`gridvision.cli.main` with its argv, with stdout and stderr captured, under an alarm of
``timeout_s``; one JSON line per job goes to RESULTS.jsonl as soon as it ends: ``name``, ``rc``
(main's return value or SystemExit code; 1 when an exception escaped main, as Python's own exit
status would be), ``stdout``, ``stderr`` (an escaped exception's traceback appended, as Python
prints it) and ``timed_out``.  A job that started but left no line (the process died in it) is
the caller's to report.
"""

import contextlib
import io
import json
import signal
import sys
import traceback


class _Hung(BaseException):
    pass


def _alarm(signum, frame):
    raise _Hung()


def run_job(job: dict) -> dict:
    from gridvision.cli import main

    out, err = io.StringIO(), io.StringIO()
    rc, timed_out = None, False
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(int(job.get("timeout_s", 120)))
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(list(job["argv"]))
            except SystemExit as exc:
                rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except _Hung:
                timed_out = True
            except BaseException:  # what Python would print and exit 1 with
                err.write(traceback.format_exc())
                rc = 1
    finally:
        signal.alarm(0)
    return {"name": job["name"], "rc": rc, "stdout": out.getvalue(), "stderr": err.getvalue(), "timed_out": timed_out}


def main(jobs_path: str, results_path: str) -> int:
    with open(jobs_path) as fh:
        jobs = json.load(fh)
    with open(results_path, "a") as res:
        for job in jobs:
            res.write(json.dumps(run_job(job)) + "\n")
            res.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
