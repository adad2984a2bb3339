"""All-or-nothing outputs: the files of one unit of work appear together, or none changes.

A unit is one input of ``heightmesh mesh`` (its meshes, level meshes, picture and
report), one ``eval`` picture, one tile file of a tiled run. Its life:

    outs = Outputs()
    outs.declare(path, "-o")                    # every output, before any work
    outs.declare_pattern("out_L{level}.glb", "--emit-levels")
    outs.check(inputs=[("input", dem)])         # exit 2 / exit 4 now, not after meshing
    with outs:                                  # any exception or signal: temporaries go
        outs.stage(path, data)                  # bytes to a temporary in the target folder
        outs.stage_stdout(report_bytes)         # held back until the files are in place
        outs.commit()                           # renames, with SIGINT/SIGTERM held

- :meth:`Outputs.check` refuses an output that names an input (the same path, or the
  same file through a hard or symbolic link; OptionError, exit 2) and a folder that
  is missing or cannot take a new file (OutputError, exit 4).
- :meth:`Outputs.stage` writes, flushes and fsyncs a temporary ``.NAME.XXXX.tmp`` beside
  the target; a full disk shows up here (OutputError), with nothing replaced yet.
- :meth:`Outputs.commit` renames every temporary over its target with SIGINT and
  SIGTERM blocked (``signal.pthread_sigmask``), so a signal lands before the first
  rename or after the last, never between two. Should a rename fail, the targets
  already replaced get their old files back (kept as hard links meanwhile). Output
  held for stdout is written only after every file is in place.
- Leaving the ``with`` block without a commit (any exception, KeyboardInterrupt from
  SIGINT/SIGTERM included) removes every temporary: old files stay as they were.

:func:`write_file` is a unit of one file; :func:`write_stdout` writes to stdout and
turns a failure (``/dev/full``) into OutputError (exit 4); :func:`refuse_inputs` is the
input check on its own, for planners that judge a whole batch before running it.
Signals are held for the calling thread: a tiled run committing from worker threads
gets atomic renames per unit, and its main thread sees the interrupt.
"""
from __future__ import annotations

import os
import re
import secrets
import signal
import sys
import tempfile
import threading
from contextlib import contextmanager

from .errors import OptionError, OutputError, shown

__all__ = ["Outputs", "write_file", "write_stdout", "refuse_inputs", "held_signals"]

_HELD = tuple(s for s in (getattr(signal, "SIGINT", None), getattr(signal, "SIGTERM", None))
              if s is not None)
_CHUNK = 1 << 20


@contextmanager
def held_signals():
    """SIGINT and SIGTERM stay pending inside the block and are delivered as it ends.

    Blocking them for this thread (``pthread_sigmask``) is not enough on its own: a
    signal sent to the process goes to any thread that does not block it (numpy's
    BLAS threads, say), and Python then runs the handler in the main thread at once.
    So in the main thread the handlers are also swapped for one that only notes the
    signal, and what was noted is raised again, to the old handlers, after the block.
    """
    noted: list[int] = []
    swapped = {}
    if threading.current_thread() is threading.main_thread():
        for s in _HELD:
            try:
                swapped[s] = signal.signal(s, lambda signum, frame: noted.append(signum))
            except (ValueError, OSError, TypeError):  # an embedding that forbids it
                pass
    mask = None
    if hasattr(signal, "pthread_sigmask"):
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        for s, handler in swapped.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        for s in dict.fromkeys(noted):  # once each, in the order they came
            signal.raise_signal(s)


def _write_chunk(fd: int, view: memoryview) -> int:
    """One os.write call (a seam for tests that inject failures)."""
    return os.write(fd, view)


def _current_umask() -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def _problem(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def _names_input(out: str, inp: str) -> bool:
    """Would writing ``out`` replace (or write through to) the file ``inp``?"""
    if os.path.abspath(out) == os.path.abspath(inp):
        return True
    if os.path.realpath(out) == os.path.realpath(inp):
        return True
    return _same_file(out, inp)


def _pattern_regex(pattern: str, token: str) -> re.Pattern:
    head, _, tail = pattern.partition(token)
    return re.compile(re.escape(head) + r"\d+" + re.escape(tail.replace(token, "")))


def refuse_inputs(outputs, inputs, patterns=()) -> None:
    """OptionError (exit 2) when an output names an input.

    ``outputs``: (option, path) pairs; ``inputs``: (what, path) pairs; ``patterns``:
    (option, pattern) pairs whose ``{level}`` stands for any number. "-" (stdout) and
    None are skipped. Paths are compared as given, resolved (symbolic links) and as
    files (hard links).
    """
    inputs = [(what, os.fspath(p)) for what, p in inputs if p and os.fspath(p) != "-"]
    for opt, out in outputs:
        if not out or os.fspath(out) == "-":
            continue
        out = os.fspath(out)
        for what, inp in inputs:
            if _names_input(out, inp):
                raise OptionError(f"{opt} {shown(out)} names the {what} {shown(inp)}: an "
                                  "output may not overwrite an input")
    for opt, pattern in patterns:
        if not pattern:
            continue
        pattern = os.fspath(pattern)
        if "{level}" not in pattern:
            refuse_inputs([(opt, pattern)], inputs)
            continue
        forms = [_pattern_regex(os.path.abspath(pattern), "{level}")]
        folder, base = os.path.split(os.path.abspath(pattern))
        if "{level}" not in folder:
            forms.append(_pattern_regex(os.path.join(os.path.realpath(folder), base), "{level}"))
        existing = []  # files the pattern names now: links to an input count too
        if "{level}" not in folder and os.path.isdir(folder):
            rx = _pattern_regex(base, "{level}")
            existing = [os.path.join(folder, n) for n in os.listdir(folder) if rx.fullmatch(n)]
        for what, inp in inputs:
            names = {os.path.abspath(inp), os.path.realpath(inp)}
            if any(rx.fullmatch(n) for rx in forms for n in names) or \
                    any(_same_file(e, inp) for e in existing):
                raise OptionError(f"{opt} {shown(pattern)} can write the {what} {shown(inp)}: "
                                  "an output may not overwrite an input")


def _check_folder(path: str, opt: str | None) -> None:
    """OutputError unless a new file can be made beside ``path`` (and ``path`` is no folder)."""
    target = os.path.abspath(path)
    folder = os.path.dirname(target)
    label = f"{opt} {shown(path)}" if opt else shown(path)
    if not os.path.isdir(folder):
        raise OutputError(f"{label}: folder {shown(os.path.dirname(path) or '.')} does not exist")
    if os.path.isdir(target):
        raise OutputError(f"{label}: is a directory")
    if os.path.exists(target) and not os.path.isfile(target):
        # /dev/stdout, a pipe, a socket: a rename would replace the device node itself
        raise OutputError(f"{label}: exists and is not a regular file (a device or a pipe); "
                          "outputs are files")
    try:  # a real probe: permissions, a read-only mount, root squashing all answer here
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".heightmesh-probe.", suffix=".tmp")
    except OSError as exc:
        raise OutputError(f"{label}: cannot create a file in {shown(folder)}: "
                          f"{_problem(exc)}") from exc
    os.close(fd)
    try:
        os.unlink(probe)
    except OSError:
        pass


def write_stdout(data) -> None:
    """Write ``data`` (str or bytes) to stdout and flush. A write that fails
    (``/dev/full``, a closed descriptor) is OutputError, exit 4; stdout is then
    pointed at /dev/null so the interpreter's own last flush cannot fail again.
    BrokenPipeError (the reader went away) passes through as it is."""
    if isinstance(data, str):
        data = data.encode("utf-8", "surrogateescape")
    stream = sys.stdout
    try:
        buf = getattr(stream, "buffer", None)
        if buf is not None:
            stream.flush()
            buf.write(data)
            buf.flush()
        else:
            stream.write(data.decode("utf-8", "replace"))
            stream.flush()
    except BrokenPipeError:
        raise
    except OSError as exc:
        _silence_stdout()
        raise OutputError(f"stdout: cannot write ({_problem(exc)})") from exc


def _silence_stdout() -> None:
    try:
        fd = sys.stdout.fileno()
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, fd)
        os.close(null)
    except (OSError, ValueError, AttributeError):
        pass


class Outputs:
    """The outputs of one unit of work (see the module docstring)."""

    def __init__(self):
        self._declared: list[tuple[str | None, str]] = []
        self._patterns: list[tuple[str | None, str]] = []
        self._staged: list[tuple[str, str]] = []  # (temporary, target)
        self._stdout: list[bytes] = []
        self.committed = False

    # -- before any work ------------------------------------------------------------
    def declare(self, path, option: str | None = None) -> None:
        """An output file this unit will write ("-" and None are ignored)."""
        if path and os.fspath(path) != "-":
            self._declared.append((option, os.fspath(path)))

    def declare_pattern(self, pattern, option: str | None = None, token: str = "{level}") -> None:
        """Outputs named by ``pattern``, ``token`` standing for a number not known yet."""
        if pattern:
            self._patterns.append((option, os.fspath(pattern).replace(token, "{level}")))

    def check(self, inputs=()) -> None:
        """Refuse outputs naming an input (exit 2), then check every target folder (exit 4)."""
        refuse_inputs(self._declared, inputs, self._patterns)
        for opt, path in self._declared:
            _check_folder(path, opt)
        for opt, pattern in self._patterns:
            folder = os.path.dirname(pattern)
            if "{level}" not in folder:
                _check_folder(pattern.replace("{level}", "0"), opt)

    # -- the work -------------------------------------------------------------------
    def stage(self, path, data: bytes) -> None:
        """Write ``data`` to a temporary file beside ``path`` (flushed and fsync'd)."""
        shown_path = os.fspath(path)
        target = os.path.abspath(shown_path)
        folder = os.path.dirname(target)
        if any(t == target for _, t in self._staged):
            raise ValueError(f"{shown(shown_path)} is staged twice in one unit")
        if not os.path.isdir(folder):
            raise OutputError(f"{shown(shown_path)}: folder "
                              f"{shown(os.path.dirname(shown_path) or '.')} does not exist")
        if os.path.isdir(target):
            raise OutputError(f"{shown(shown_path)}: is a directory")
        with held_signals():  # the temporary is known before a signal can strike
            try:
                fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp",
                                           prefix="." + os.path.basename(target) + ".")
            except OSError as exc:
                raise OutputError(f"{shown(shown_path)}: cannot create a file in "
                                  f"{shown(folder)}: {_problem(exc)}") from exc
            self._staged.append((tmp, target))
        try:
            view = memoryview(data)
            pos = 0
            while pos < len(view):
                written = _write_chunk(fd, view[pos:pos + _CHUNK])
                if written <= 0:
                    raise OSError("short write")
                pos += written
            os.fsync(fd)
            os.fchmod(fd, 0o666 & ~_current_umask())
        except OSError as exc:
            raise OutputError(f"{shown(shown_path)}: {_problem(exc)}") from exc
        finally:
            os.close(fd)

    def stage_stdout(self, data) -> None:
        """Bytes (or text) for stdout, written by :meth:`commit` after the files."""
        self._stdout.append(data.encode("utf-8") if isinstance(data, str) else bytes(data))

    def commit(self) -> None:
        """Put every staged file in place at once, then write what is held for stdout."""
        with held_signals():
            done: list[tuple[str, str | None]] = []
            try:
                for tmp, target in self._staged:
                    backup = _keep_old(target)
                    done.append((target, backup))
                    os.replace(tmp, target)
            except OSError as exc:
                failed = done.pop()
                _drop(failed[1])
                for target, backup in reversed(done):  # put the old files back
                    try:
                        if backup is not None:
                            os.replace(backup, target)
                        else:
                            os.unlink(target)
                    except OSError:
                        pass
                raise OutputError(f"{shown(failed[0])}: cannot rename into place: "
                                  f"{_problem(exc)}") from exc
            finally:
                for _, backup in done:
                    _drop(backup)
            self._staged = []
            self.committed = True
            for folder in sorted({os.path.dirname(t) for t, _ in done}):
                _fsync_dir(folder)
        for data in self._stdout:
            write_stdout(data)
        self._stdout = []

    def discard(self) -> None:
        """Remove every temporary not yet in place (the old files stay)."""
        with held_signals():
            for tmp, _ in self._staged:
                _drop(tmp)
            self._staged = []
            self._stdout = []

    def __enter__(self) -> "Outputs":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.discard()


def _keep_old(target: str) -> str | None:
    """A hard link to the file at ``target`` (to restore it), or None."""
    if not os.path.lexists(target):
        return None
    folder, base = os.path.split(target)
    for _ in range(8):
        backup = os.path.join(folder, f".{base}.{secrets.token_hex(4)}.old")
        try:
            os.link(target, backup, follow_symlinks=False)
            return backup
        except FileExistsError:
            continue
        except OSError:  # no hard links here (some file systems): no way back
            return None
    return None


def _drop(path: str | None) -> None:
    if path is None:
        return
    try:
        os.unlink(path)
    except OSError:
        pass


def _fsync_dir(folder: str) -> None:
    """Make the renames durable too (best effort: not every file system allows it)."""
    try:
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def write_file(path, data: bytes) -> None:
    """One file, atomically: a unit of one output. OutputError (exit 4) on failure."""
    with Outputs() as outs:
        outs.stage(path, data)
        outs.commit()


def remove_stale(path, what: str) -> None:
    """Remove the file that marks a finished run (a manifest, a tileset) before its run's
    files are replaced; OutputError (exit 4) naming ``what`` when it cannot go."""
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    except OSError as err:
        raise OutputError(f"{shown(path)}: cannot remove the old {what} ({err.strerror})") from err
