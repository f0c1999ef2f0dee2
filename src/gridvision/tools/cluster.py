"""Distributed runs on Dask (``dask.distributed``): the engine behind ``--scheduler`` of
``gridvision render``, ``recover``, ``bench`` and ``sweep``.

The work of a command is cut into tasks -- contiguous chunks of frames (recover, render), one
bench suite, one design point -- that are submitted to a Dask cluster with ``retries=`` and
collected with ``as_completed``; :meth:`Engine.map_ordered` hands the results back in task
order, so a caller stitches and writes them as they come and holds only the chunks in flight.

Where the cluster comes from (``--scheduler``):

* ``local``: a :class:`distributed.LocalCluster` on this machine, one single-threaded worker
  process per usable CPU (or ``--workers``);
* ``tcp://HOST:PORT`` (or ``tls://``): an existing cluster's scheduler; its workers need
  gridvision (and the same version) installed, and, for ``render`` and ``recover``, nothing
  else: frames travel through the scheduler (rendered PNGs come back to this process to be
  written; recordings are read by the workers from the paths given, so those must be visible
  to them);
* ``none``: no Dask: one process, or the ``--workers`` process pool of ``multiprocessing``;
* ``auto`` (the default): ``none`` for a job too small to repay a cluster's start (about
  1.5 s here: the import, the scheduler and the worker processes, before any task), otherwise
  ``local`` (:func:`resolve`; the sizes are :data:`AUTO_MIN_ITEMS`).

A worker that dies mid-task (killed, out of memory) is noticed by the scheduler, which runs
its tasks again on another worker; each task's result is taken once, by its key, so no chunk
is lost or written twice (``tests/tools/test_cluster.py`` kills one).  Progress is Dask's own
(:class:`distributed.diagnostics.progressbar.TextProgressBar`, the scheduler's progress
plugin), drawn on stderr when it is a terminal.
"""

from __future__ import annotations

import logging
import re
import sys
from collections.abc import Callable, Iterable, Iterator

__all__ = [
    "AUTO_MIN_ITEMS",
    "TASK_RETRIES",
    "TASK_BATCH",
    "ClusterError",
    "parse_scheduler",
    "resolve",
    "Engine",
    "InProcess",
    "open_engine",
    "bench_on",
]

#: ``auto`` starts a LocalCluster from this many work items on (frames for render and recover,
#: suites for bench, points for sweep): a LocalCluster costs about 1.5 s to start and each worker
#: about 1 s to import gridvision, which a smaller job does not win back on two cores
#: (recover tracks about 1,000 frames/s per core, render about 600; README "Scaling out")
AUTO_MIN_ITEMS = {"render": 2000, "recover": 5000, "bench": 2, "sweep": 2}

#: tasks :meth:`Engine.map_ordered` submits at a time (what the client and the scheduler keep
#: per task, a few kB, stays bounded by it)
TASK_BATCH = 500

#: times a task that raised is run again before the run fails (a worker that died is another
#: matter: the scheduler reruns its tasks, up to ``distributed.scheduler.allowed-failures``)
TASK_RETRIES = 2

_ADDRESS = re.compile(r"^(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(\d{1,5})$")


class ClusterError(OSError):
    """The cluster could not be reached or could not finish the work (the message says which)."""


def parse_scheduler(text: str) -> str:
    """``--scheduler`` text -> ``auto``, ``none``, ``local`` or a scheduler address; anything else
    is a ValueError that says what is accepted."""
    t = text.strip()
    if t in ("auto", "none", "local"):
        return t
    m = _ADDRESS.match(t)
    if m and 1 <= int(m.group(3)) <= 65535:
        return t
    raise ValueError(f"--scheduler {text!r}: expected auto, none, local or tcp://HOST:PORT (a Dask scheduler)")


def _have_dask() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def resolve(scheduler: str, workers: int | None, items: int, kind: str) -> str:
    """What ``--scheduler`` means for a job of ``items`` work items of ``kind`` (a key of
    :data:`AUTO_MIN_ITEMS`): ``none``, ``local`` or the address.

    ``auto`` is ``none`` for ``--workers 1``, on a single usable CPU, below the job size of
    :data:`AUTO_MIN_ITEMS` or without dask installed; else ``local``.
    """
    scheduler = parse_scheduler(scheduler)
    if scheduler != "auto":
        return scheduler
    from ..core.resources import usable_cpus

    if workers == 1 or (workers is None and usable_cpus() < 2) or items < AUTO_MIN_ITEMS[kind] or not _have_dask():
        return "none"
    return "local"


def _need_dask():
    try:
        import distributed
    except ImportError:
        raise ClusterError(
            "--scheduler local or tcp:// needs dask.distributed: pip install 'gridvision[cluster]'"
        ) from None
    return distributed


class _StderrBar:
    """Dask's text progress bar (the scheduler's progress plugin, fed over its comm) drawn on
    ``file`` instead of stdout, run on the client's event loop so that this thread keeps taking
    results."""

    def __init__(self, client, futures, label: str, file):
        from distributed.diagnostics.progressbar import TextProgressBar

        out = file

        class Bar(TextProgressBar):
            def _draw_bar(self, remaining, all, **kw):
                frac = (1 - remaining / all) if all else 1.0
                out.write(
                    f"\r{label} [{'#' * int(30 * frac):<30}] {int(100 * frac):3d}% "
                    f"({all - remaining}/{all} tasks, {self.elapsed:.1f} s)"
                )
                out.flush()

            def _draw_stop(self, **kw):
                out.write("\n")
                out.flush()

        self.bar = Bar(futures, scheduler=client.scheduler.address, loop=client.loop, start=False, interval="200ms")
        client.loop.add_callback(self.bar.listen)

    def wait(self, timeout_s: float = 2.0) -> None:
        """Give the bar up to ``timeout_s`` to draw its last state (so lines do not interleave)."""
        import time

        t_end = time.monotonic() + timeout_s
        while getattr(self.bar, "status", None) not in ("finished", "error") and time.monotonic() < t_end:
            time.sleep(0.02)


def _identity(x):
    return x


class Engine:
    """A Dask client (and the :class:`distributed.LocalCluster` it started, if any) that runs
    gridvision's tasks; a context manager that closes what it started.

    Use :meth:`open` (``"local"`` or a scheduler address).  ``progress``: draw Dask's progress
    bar on stderr (only when stderr is a terminal, as the tqdm bars).
    """

    def __init__(self, client, cluster=None, progress: bool = False, address: str = "local"):
        self.client, self.cluster, self.progress, self.address = client, cluster, progress, address

    @classmethod
    def open(
        cls, scheduler: str = "local", workers: int | None = None, progress: bool = False, timeout_s: float = 10.0
    ) -> Engine:
        """Start a LocalCluster of ``workers`` single-threaded worker processes (default: the
        usable CPUs) for ``"local"``, or connect to the scheduler at ``scheduler``
        (``tcp://HOST:PORT``; :class:`ClusterError` when it cannot be reached in ``timeout_s``
        or has no worker)."""
        distributed = _need_dask()
        if scheduler == "local":
            from ..core.resources import usable_cpus

            n = workers or usable_cpus()
            from ..core.interrupt import sigint_ignored

            # the worker processes start with Ctrl-C ignored (a terminal sends SIGINT to the whole
            # process group): this process stops them, and none prints a traceback
            with sigint_ignored():
                cluster = distributed.LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",
                    silence_logs=logging.CRITICAL,
                )
            try:
                client = distributed.Client(cluster, set_as_default=False)
            except BaseException:
                cluster.close()
                raise
            return cls(client, cluster, progress, "local")
        try:
            client = distributed.Client(parse_scheduler(scheduler), timeout=f"{timeout_s}s", set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"{scheduler}: no Dask scheduler answered ({exc})") from None
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except (OSError, TimeoutError):
            client.close()
            raise ClusterError(f"{scheduler}: the cluster has no worker") from None
        return cls(client, None, progress, scheduler)

    @property
    def workers(self) -> int:
        """Workers the scheduler knows now."""
        return max(1, len(self.client.scheduler_info(n_workers=-1)["workers"]))

    def map_ordered(
        self,
        fn: Callable,
        jobs: Iterable[tuple],
        *,
        name: str = "task",
        shared: tuple = (),
        retries: int = TASK_RETRIES,
        ordered: bool = True,
        batch: int = TASK_BATCH,
    ) -> Iterator:
        """``fn(*shared, *job)`` for every job on the cluster; yields the results in job order
        (``ordered=False``: as they finish, through ``as_completed``).

        Every job is one task, keyed ``NAME-INDEX-TOKEN``, with ``retries``, submitted in
        batches of ``batch`` (the next batch goes in while the last tasks of the current one
        run, so no worker waits; Dask runs them in submission order; one progress bar per
        batch), so that what the client and the scheduler keep per task stays bounded however
        many jobs there are.  ``shared`` objects are sent once, as one task each that the
        others depend on (so a worker that dies holding one is recomputed, not lost).  In
        order, each result is fetched when its turn comes (those finished earlier wait on their
        workers), so this process holds one at a time; each is released as soon as it is
        yielded.  An error of a task (after its retries) cancels the rest and is raised here; a
        task that keeps killing its workers is a :class:`ClusterError`.
        """
        import collections
        import itertools
        import uuid

        distributed = _need_dask()
        c = self.client
        token = uuid.uuid4().hex[:8]
        deps = [c.submit(_identity, obj, key=f"{name}-shared{i}-{token}", pure=False) for i, obj in enumerate(shared)]
        todo = enumerate(jobs)
        live: collections.OrderedDict = collections.OrderedDict()  # key -> future, submitted, not yielded
        bars: list = []
        low = 2 * self.workers  # tasks left in flight when the next batch goes in

        def submit_batch() -> list:
            new = [
                c.submit(fn, *deps, *job, key=f"{name}-{i}-{token}", retries=retries, pure=False)
                for i, job in itertools.islice(todo, max(1, batch))
            ]
            for f in new:
                live[f.key] = f
            if new and self.progress and sys.stderr.isatty():
                bars.append(_StderrBar(c, new, name, sys.stderr))
            return new

        try:
            first = submit_batch()
            if ordered:
                # taken in job order, one at a time: a result finished early waits on its
                # worker, not here, so this process holds one result at a time
                while live:
                    key, fut = next(iter(live.items()))
                    if len(live) <= low:
                        submit_batch()
                    result = fut.result()
                    del live[key]
                    fut.release()
                    yield result
            else:
                ac = distributed.as_completed(first, with_results=True, loop=c.loop)
                for fut, result in ac:
                    del live[fut.key]
                    fut.release()
                    if len(live) <= low:
                        ac.update(submit_batch())
                    yield result
        except distributed.KilledWorker as exc:
            raise ClusterError(
                f"a {name} task killed every worker that ran it ({exc}); see the workers' logs"
            ) from None
        finally:
            if live:  # not needed any more (an error, an interrupt)
                c.cancel(list(live.values()))
            for d in deps:  # let go, not cancelled: that would reach tasks already let go
                d.release()
            for bar in bars:
                bar.wait()

    # single tasks, for pipelines whose next step depends on what came back (recover's stitch)

    def share(self, obj, name: str = "shared"):
        """A future holding ``obj`` (sent once; tasks that take it get it from the cluster, and a
        lost copy is recomputed from the task)."""
        import uuid

        return self.client.submit(_identity, obj, key=f"{name}-{uuid.uuid4().hex[:12]}", pure=False)

    def submit(self, fn: Callable, *args, name: str = "task", retries: int = TASK_RETRIES):
        """A future of ``fn(*args)`` (futures among ``args`` are passed as their results; the
        task runs where they are)."""
        import uuid

        return self.client.submit(fn, *args, key=f"{name}-{uuid.uuid4().hex[:12]}", retries=retries, pure=False)

    def get(self, handle):
        """The result of a future from :meth:`submit` (waits; raises the task's error; a task that
        keeps killing its workers is a :class:`ClusterError`)."""
        distributed = _need_dask()
        try:
            return handle.result()
        except distributed.KilledWorker as exc:
            raise ClusterError(f"a task killed every worker that ran it ({exc}); see the workers' logs") from None

    def drop(self, *handles, cancel: bool = False) -> None:
        """Let go of futures (their results stay on the cluster while a pending task needs them);
        ``cancel``: also stop the ones still running."""
        if cancel and handles:
            self.client.cancel(list(handles))
            return  # cancelling let them go
        for h in handles:
            h.release()

    def progress_bar(self, handles, label: str):
        """Dask's progress bar over ``handles`` on stderr (None unless ``progress`` and stderr
        is a terminal); ``.wait()`` it before printing after the run."""
        if not (self.progress and handles and sys.stderr.isatty()):
            return None
        return _StderrBar(self.client, list(handles), label, sys.stderr)

    def worker_pids(self) -> dict:
        """Worker address -> process id (``client.run(os.getpid)``)."""
        import os

        return self.client.run(os.getpid)

    def close(self) -> None:
        """Close the client and the LocalCluster this engine started (quietly)."""
        logging.getLogger("distributed").setLevel(logging.CRITICAL)
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _Lazy:
    """A task of :class:`InProcess`: computed on first use, its arguments let go then."""

    def __init__(self, fn, args):
        self.fn, self.args, self.done, self.result = fn, args, False, None

    def value(self):
        if not self.done:
            args = [a.value() if isinstance(a, _Lazy) else a for a in self.args]
            self.result, self.done, self.args = self.fn(*args), True, None
        return self.result


class InProcess:
    """The engine interface in this process (``--scheduler none`` where a command has no pool
    of its own, and the one-process reference of the tests): runs the tasks one after another."""

    workers = 1
    address = "none"

    def __init__(self, progress: bool = False):
        self.progress = progress

    def map_ordered(
        self,
        fn: Callable,
        jobs: Iterable[tuple],
        *,
        name: str = "task",
        shared: tuple = (),
        retries: int = 0,
        ordered: bool = True,
        batch: int = TASK_BATCH,
    ) -> Iterator:
        """``fn(*shared, *job)`` for every job, in order, in this process."""
        jobs = list(jobs)
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=len(jobs), unit="task", desc=name, file=sys.stderr, disable=None)
        try:
            for job in jobs:
                yield fn(*shared, *job)
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()

    def share(self, obj, name: str = "shared"):
        """``obj`` itself."""
        return obj

    def submit(self, fn: Callable, *args, name: str = "task", retries: int = 0):
        """``fn(*args)``, computed when :meth:`get` first asks for it (or for a task that takes it)."""
        return _Lazy(fn, args)

    def get(self, handle):
        """The value of a :meth:`submit` (computed now, once)."""
        return handle.value() if isinstance(handle, _Lazy) else handle

    def drop(self, *handles, cancel: bool = False) -> None:
        """Nothing to do: a value goes when nothing refers to it."""

    def progress_bar(self, handles, label: str):
        """No bar for single tasks in this process."""
        return None

    def close(self) -> None:
        """Nothing to close."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_engine(scheduler: str, workers: int | None, items: int, kind: str, progress: bool = False):
    """The engine for ``--scheduler`` (:func:`resolve`): None for ``none`` (the command's own
    one-process or multiprocessing path), else an open :class:`Engine` (close it, or use it as
    a context manager)."""
    where = resolve(scheduler, workers, items, kind)
    if where == "none":
        return None
    return Engine.open(where, workers if where == "local" else None, progress)


def _bench_suite(rig, suite: str, quick: bool) -> dict:
    from .bench import run_bench

    return run_bench(rig, (suite,), quick=quick)


def bench_on(engine, rig, suites, quick: bool = False, progress: Callable | None = None) -> dict:
    """:func:`gridvision.tools.bench.run_bench` with one task per suite on ``engine``: the same
    cases in the same order (timings aside), the suites run side by side."""
    from .bench import SUITES

    chosen = [s for s in SUITES if s in suites]
    if progress is not None:
        progress(", ".join(chosen) + f" on {engine.workers} worker(s)")
    out: dict = {"cases": []}
    for res in engine.map_ordered(_bench_suite, [(rig, s, quick) for s in chosen], name="bench-suite"):
        out["cases"].extend(res.pop("cases"))
        out.update(res)
    return out
