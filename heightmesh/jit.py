"""How the kernels are compiled, and where their machine code is kept.

``kernel`` marks an entry point called from Python (compiled once and cached on
disk); ``helper`` marks a function the kernels call in their inner loops. A
helper allocates nothing, so it is compiled without reference counting: numba
would otherwise count a reference to every array argument on every call
(docs/method.md, "Kernels").

The cache lives in a per-user folder named for the package version and a hash
of every kernel module's source, so an install never serves a kernel compiled
from other sources (numba's own check looks at one file, while a kernel
carries the helpers of other modules compiled into it). Without a writable
folder the kernels compile in memory, and one line on stderr says so.
"""
from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from pathlib import Path

import numba
from numba import njit
from numba.core import caching, event, types

from . import __version__

PACKAGE_DIR = Path(__file__).resolve().parent
# every module that defines kernels or helpers, or whose njit functions they call
KERNEL_MODULES = ("jit", "evaluation", "geometry", "halfedge", "split", "swap", "removal",
                  "completion", "cleanup", "tiling", "lod", "dwt")


def _source_hash() -> str:
    h = hashlib.sha256()
    h.update(f"{__version__} numba {numba.__version__} {sys.version}".encode())
    for name in KERNEL_MODULES:
        p = PACKAGE_DIR / f"{name}.py"
        h.update(name.encode())
        h.update(p.read_bytes() if p.exists() else b"")
    return h.hexdigest()[:16]


SOURCE_HASH = _source_hash()


def _candidates():
    """Per-user cache folders, in order of preference."""
    from numba.core import config

    if config.CACHE_DIR:
        yield Path(config.CACHE_DIR)
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg and os.path.isabs(xdg):
        yield Path(xdg) / "heightmesh"
    home = os.path.expanduser("~")
    if home and home != "~":
        yield Path(home) / ".cache" / "heightmesh"


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
        return True
    except OSError:
        return False


def find_cache_dir() -> Path | None:
    """The folder this install's kernels are cached in, or None when none is writable."""
    for base in _candidates():
        path = base / f"heightmesh-{__version__}-{SOURCE_HASH}"
        if _writable(path):
            return path
    return None


CACHE_DIR = find_cache_dir()


class _Locator(caching._CacheLocator):
    """Puts heightmesh's kernels in :data:`CACHE_DIR`; other code is numba's business."""

    def __init__(self, py_func, py_file):
        self._lineno = py_func.__code__.co_firstlineno
        # numba names this file when it warns that a kernel cannot be cached (built
        # with NUMBA_OPT=0, some kernels hold dynamic globals): without it, a crash
        self._py_file = py_file

    def ensure_cache_path(self):
        pass  # made and checked once, in find_cache_dir

    def get_cache_path(self):
        return str(CACHE_DIR)

    def get_source_stamp(self):
        return SOURCE_HASH

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        if CACHE_DIR is None:
            return None
        try:
            Path(py_file).resolve().relative_to(PACKAGE_DIR)
        except (ValueError, OSError):
            return None
        return cls(py_func, py_file)


if _Locator not in caching.CacheImpl._locator_classes:
    caching.CacheImpl._locator_classes.insert(0, _Locator)


class _Announce(event.Listener):
    """One line on stderr the first time this process compiles a heightmesh kernel."""

    said = False

    def on_start(self, ev):
        if _Announce.said:
            return
        d = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
        mod = getattr(getattr(d, "py_func", None), "__module__", "") or ""
        if not mod.startswith("heightmesh"):
            return
        _Announce.said = True
        if CACHE_DIR is None:
            msg = ("heightmesh: no writable cache folder (set XDG_CACHE_HOME or "
                   "NUMBA_CACHE_DIR): compiling kernels in memory, for this run only")
        else:
            msg = "heightmesh: compiling kernels, once"
        try:
            print(msg, file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass

    def on_end(self, ev):
        pass


event.register("numba:compile", _Announce())


def use_cores() -> int:
    """Run parallel kernels on the cores this process may use (os.sched_getaffinity:
    a Dask worker pinned to one core gets one thread); NUMBA_NUM_THREADS overrides."""
    if "NUMBA_NUM_THREADS" not in os.environ:
        try:
            n = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            n = os.cpu_count() or 1
        numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    return numba.get_num_threads()


# numba's own pool: its threads sleep between parallel loops (OpenMP's spin and
# took CPU from the serial parts and from other processes)
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"
use_cores()


class _Cache(caching.FunctionCache):
    """numba's function cache, loading without refreshing the compiler's registries.

    numba refreshes its target context before every cache load, which imports and
    registers every implementation it has (0.4 s, the biggest part of a small run's
    start); running machine code that is already compiled needs only its runtime.
    A compile (a miss) refreshes the context itself.
    """

    def load_overload(self, sig, target_context):
        from numba.core.runtime import rtsys

        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)


def kernel(fn=None, **kw):
    """An entry point: cached on disk (in memory when no folder is writable)."""
    if fn is None:
        return lambda f: kernel(f, **kw)
    disp = njit(cache=CACHE_DIR is not None, **kw)(fn)
    if CACHE_DIR is not None:
        disp._cache = _Cache(disp.py_func)
    return disp


def _canonical(t):
    """The type a helper is compiled for when called with an argument of type ``t``:
    integer scalars as int64, literals as their plain type."""
    t = types.unliteral(t)
    if isinstance(t, types.Integer) and t.bitwidth < 64:
        return types.int64
    return t


def helper(fn=None, **kw):
    """A function called from kernels that allocates nothing (no NRT).

    A helper is compiled once per signature of the arrays it is given: its integer
    scalars are taken as int64 (the caller widens an int32 read from the mesh
    arrays) and constants lose their literal type. numba would otherwise compile a
    helper again for each mix of int32 and int64 arguments and each literal mode,
    and every kernel above it again with it: 14 s of a cold compile were such
    copies (bench/speed-log.md, section 13).
    """
    if fn is None:
        return lambda f: helper(f, **kw)
    disp = njit(_nrt=False, **kw)(fn)
    typed = disp.get_call_template

    def get_call_template(args, kws):
        return typed(tuple(_canonical(a) for a in args),
                     {k: _canonical(v) for k, v in kws.items()})

    disp.get_call_template = get_call_template
    return disp
