"""Where the tasks of a tiled run or a batch execute: this process, a local Dask cluster,
or a running one (``--scheduler``). Dask does the work of a pool: processes, retries of a
dead worker's task, memory limits, cancellation; nothing here schedules by hand.

An engine maps a function over items and hands the results back as they finish
(:meth:`Engine.stream`), or in item order (:meth:`Engine.map`). A task that raises comes
back as a :class:`Failed` record naming the item, so a failing tile says which window
broke and why; a worker that died is Dask's business (it reruns the task elsewhere, up to
``distributed.scheduler.allowed-failures`` times, then reports :class:`Failed`).
"""
from __future__ import annotations

import math
import os
import sys
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator

from .errors import HeightmeshError


@dataclass
class Failed:
    """A task that raised (or killed its workers): what, why, and the exit code."""

    label: str
    error: str
    code: int
    trace: str = ""
    upstream: bool = False  # not run: a task it depends on failed (that one says why)


@dataclass(frozen=True)
class Ref:
    """In a :class:`Task`'s item: the result of the task of this key."""

    key: str


@dataclass
class Task:
    """One node of a task graph (:meth:`Engine.graph`): ``fn(item)``, with every
    :class:`Ref` in ``item`` (at its top or inside tuples and lists) replaced by that
    task's result. ``report`` tasks are handed back; the others only feed tasks."""

    key: str
    fn: Callable
    item: Any
    label: str
    report: bool = True
    priority: int = 0


def _resolve(item, get):
    if isinstance(item, Ref):
        return get(item.key)
    if isinstance(item, tuple):
        return tuple(_resolve(x, get) for x in item)
    if isinstance(item, list):
        return [_resolve(x, get) for x in item]
    return item


def _refs(item):
    if isinstance(item, Ref):
        yield item.key
    elif isinstance(item, (tuple, list)):
        for x in item:
            yield from _refs(x)


def _upstream_failure(item):
    stack = [item]
    while stack:
        x = stack.pop()
        if isinstance(x, Failed):
            return x
        if isinstance(x, (tuple, list)):
            stack.extend(x)
    return None


def _call_graph(fn, item, label):
    """:func:`_call`, unless a task this one depends on failed: then that failure
    (marked ``upstream``: this task did not run; the caller tells each failure once)."""
    dep = _upstream_failure(item)
    if dep is not None:
        return Failed(dep.label, dep.error, dep.code, dep.trace, upstream=True)
    return _call(fn, item, label)


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _pin_numba() -> None:
    """numba's threads limited to this worker's share of the cores (its own threads
    count too: a worker of k threads on c cores gives each task c // k)."""
    try:
        import numba
        from distributed import get_worker

        nthreads = get_worker().state.nthreads
    except Exception:
        return
    share = max(1, usable_cores() // max(1, int(nthreads)))
    try:
        numba.set_num_threads(max(1, min(share, numba.config.NUMBA_NUM_THREADS)))
    except Exception:
        pass


def _call(fn, item, label):
    """Run one task; an exception becomes a :class:`Failed` (picklable, one line)."""
    _pin_numba()
    try:
        return fn(item)
    except HeightmeshError as err:
        return Failed(label, _one_line(err), err.exit_code, traceback.format_exc())
    except MemoryError as err:
        return Failed(label, f"out of memory ({err})", 3, traceback.format_exc())
    except Exception as err:
        return Failed(label, f"internal error: {type(err).__name__}: {_one_line(err)}", 5,
                      traceback.format_exc())


def _one_line(err) -> str:
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    return text


class Progress:
    """``tiles 12/64, 0.41/s, about 2 min left`` on stderr: rewritten in place on a
    terminal, a line every 10 s (and the last) otherwise; nothing when quiet."""

    def __init__(self, what: str, total: int, quiet: bool, stream=None):
        self.what, self.total, self.quiet = what, int(total), quiet
        self.stream = stream or sys.stderr
        self.done = 0
        self.t0 = time.perf_counter()
        self.last = -math.inf
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def step(self, n: int = 1) -> None:
        self.done += n
        if self.quiet:
            return
        now = time.perf_counter()
        if self.done < self.total and now - self.last < (0.2 if self.tty else 10.0):
            return
        self.last = now
        el = now - self.t0
        rate = self.done / el if el > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        text = (f"{self.what} {self.done}/{self.total}, {rate:.3g}/s, "
                + (f"about {_duration(left)} left" if self.done < self.total
                   else f"done in {_duration(el)}"))
        end = "\n" if (not self.tty or self.done >= self.total) else ""
        self.stream.write(("\r" if self.tty else "") + text + end)
        self.stream.flush()


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


class Engine:
    """In this process, one task after another (the library's default; tests)."""

    workers = 1

    def stream(self, fn: Callable, items: list, labels: list[str]) -> Iterator[tuple[int, Any]]:
        for i, item in enumerate(items):
            yield i, _call(fn, item, labels[i])

    def map(self, fn: Callable, items: list, labels: list[str]) -> list:
        out = [None] * len(items)
        for i, r in self.stream(fn, items, labels):
            out[i] = r
        return out

    def graph(self, tasks: list[Task]) -> Iterator[tuple[str, Any]]:
        """Every task in list order (the list must name a task before any that needs
        it); yields (key, result) of the ``report`` tasks."""
        needed = {k for t in tasks for k in _refs(t.item)}
        done: dict = {}
        for t in tasks:
            res = _call_graph(t.fn, _resolve(t.item, done.__getitem__), t.label)
            if t.key in needed:
                done[t.key] = res
            if t.report:
                yield t.key, res

    def cancel(self) -> None:
        pass


class DaskEngine(Engine):
    """Tasks on a Dask cluster through a :class:`distributed.Client`."""

    def __init__(self, client, workers: int):
        self.client = client
        self.workers = workers
        self._live: list = []

    def stream(self, fn, items, labels):
        futs = [self.client.submit(_call, fn, it, lab, pure=False, key=_key(lab, i),
                                   priority=-i)
                for i, (it, lab) in enumerate(zip(items, labels))]
        self._live = futs
        yield from self._finished({f.key: (i, labels[i]) for i, f in enumerate(futs)})

    def graph(self, tasks: list[Task]) -> Iterator[tuple[str, Any]]:
        """The tasks on the cluster, futures passed to the tasks that need them (Dask
        keeps a result as long as a task waiting for it does, and no longer: only the
        ``report`` futures are held here); yields (key, result) as they finish."""
        futs: dict = {}
        report = []
        for i, t in enumerate(tasks):
            f = self.client.submit(_call_graph, t.fn, _resolve(t.item, futs.__getitem__),
                                   t.label, pure=False, key=_key(t.label, i),
                                   priority=t.priority)
            futs[t.key] = f
            if t.report:
                report.append((t.key, t.label, f))
        futs.clear()  # the intermediate results go once their last dependent is done
        self._live = [f for _, _, f in report]
        yield from self._finished({f.key: (k, lab) for k, lab, f in report})

    def _finished(self, index: dict):
        """(id, result) for each live future as it finishes (``index``: future key ->
        (id, label)); a task that took its workers down, or needed one that did
        (KilledWorker), is a Failed naming its label. Cancels what is left on exit."""
        from distributed import as_completed
        from distributed.client import FutureCancelledError

        try:
            for fut in as_completed(list(self._live), loop=self.client.loop):
                ident, label = index[fut.key]
                try:
                    res = fut.result()
                except FutureCancelledError:
                    continue
                except KeyboardInterrupt:
                    raise
                except Exception as err:  # KilledWorker
                    res = Failed(label, _killed_message(err), 3,
                                 "".join(traceback.format_exception(err)))
                fut.release()
                yield ident, res
        finally:
            self.cancel()

    def cancel(self) -> None:
        if self._live:
            try:
                self.client.cancel(self._live)
            except Exception:
                pass
            self._live = []


def _key(label: str, i: int) -> str:
    import uuid

    safe = "".join(ch if ch.isalnum() else "-" for ch in label)[:60]
    return f"heightmesh-{safe}-{i}-{uuid.uuid4().hex[:8]}"


def _killed_message(err) -> str:
    name = type(err).__name__
    if name == "KilledWorker":
        return ("it took down its worker each time it ran (out of memory? give each worker "
                "more with --memory-limit, or use a smaller --tile-size)")
    return f"{name}: {_one_line(err)}"


def memory_per_worker(workers: int) -> int:
    """The default --memory-limit: the memory available now, shared by the workers."""
    from .readers import available_memory

    avail = available_memory() or (4 << 30)
    return max(256 << 20, int(avail // max(1, workers)))


@contextmanager
def engine(workers: int | None = None, scheduler: str | None = None,
           memory_limit: int | None = None, quiet: bool = False):
    """A :class:`DaskEngine` on a new local cluster (``workers`` processes of one thread,
    each limited to ``memory_limit`` bytes, numba pinned to the worker's share of the
    cores) or on the running cluster at ``scheduler``; closed on the way out, Ctrl-C
    included."""
    import logging

    from distributed import Client, LocalCluster

    cluster = None
    client = None
    try:
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout="10s", set_as_default=False)
            except (OSError, TimeoutError) as err:
                from .errors import InputError

                raise InputError(f"--scheduler {scheduler}: cannot reach the scheduler "
                                 f"({_one_line(err)})") from None
            n = max(1, sum(w.get("nthreads", 1) for w in
                           client.scheduler_info().get("workers", {}).values()))
        else:
            n = int(workers or usable_cores())
            share = max(1, usable_cores() // n)
            if os.environ.get("NUMBA_NUM_THREADS", "").isdigit():  # the user's cap holds
                share = max(1, min(share, int(os.environ["NUMBA_NUM_THREADS"])))
            cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                # no dashboard; the scheduler's HTTP server (health, metrics) on a free
                # port, so another cluster on :8787 (a notebook's) draws no warning
                dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                memory_limit=memory_limit or memory_per_worker(n),
                silence_logs=logging.ERROR if quiet else logging.WARNING,
                env={"NUMBA_NUM_THREADS": str(share), "OMP_NUM_THREADS": "1",
                     "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                     # GDAL's block cache (5 % of the machine by default) is the
                     # raster's, not the tile's: a worker keeps a small one
                     "GDAL_CACHEMAX": os.environ.get("GDAL_CACHEMAX", "128")})
            client = Client(cluster, set_as_default=False)
        yield DaskEngine(client, n)
    finally:
        if client is not None:
            try:
                client.close()
            except Exception:
                pass
        if cluster is not None:
            try:
                cluster.close()
            except Exception:
                pass


def run_graph(eng: Engine, tasks: list[Task], *, what: str, quiet: bool) -> dict:
    """Every task of a graph on ``eng`` with progress over its ``report`` tasks;
    {key: result} of those (:class:`Failed` records included)."""
    prog = Progress(what, sum(1 for t in tasks if t.report), quiet)
    out: dict = {}
    for key, res in eng.graph(tasks):
        out[key] = res
        prog.step()
    return out


def run_all(eng: Engine, fn: Callable, items: list, labels: list[str], *, what: str,
            quiet: bool, on_result: Callable[[int, Any], None] | None = None) -> list:
    """Every item through ``fn`` on ``eng`` with progress; results in item order
    (:class:`Failed` records included). ``on_result(i, result)`` sees each as it comes
    and may raise to stop the run (the rest is cancelled)."""
    prog = Progress(what, len(items), quiet)
    out: list = [None] * len(items)
    for i, res in eng.stream(fn, items, labels):
        out[i] = res
        prog.step()
        if on_result is not None:
            on_result(i, res)
    return out
