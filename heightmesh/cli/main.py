"""The ``heightmesh`` group: its commands, and the library's errors mapped to the
contract's exit codes (0 success; 1 a requested check failed; 2 usage error; 3 an
input cannot be read or is not a valid height field; 4 an output cannot be written;
5 internal error; 130 interrupted)."""
from __future__ import annotations

import os
import signal
import sys
import threading

import click

from .. import __version__
from ..errors import CheckFailed, HeightmeshError, InputError, OutputError, interrupted, shown
from .eval import eval_cmd
from .info import info
from .mesh import mesh_cmd
from .options import EXIT_HELP
from .regress import regress_cmd
from .tiles import tiles_cmd


RESEND_SECONDS = 0.05
_resends: list[threading.Timer] = []  # signals to send again, cancelled when main returns


def _in_llvm_callback(frame) -> bool:
    """Whether the signal came while Python code that LLVM called back was running:
    numba's compiler gets llvmlite's object-cache notice as a ctypes callback, and an
    exception raised there is printed and dropped (the run then went on to the end, or
    failed later with 'no compiled object')."""
    while frame is not None:
        if str(frame.f_globals.get("__name__", "")).startswith("llvmlite."):
            return True
        frame = frame.f_back
    return False


def _on_signal(signum, frame):  # pragma: no cover - exercised through a subprocess
    """SIGTERM and SIGINT: the interrupt, raised where it cannot be dropped (inside an
    LLVM callback it is sent again a moment later, when the compiler is back in
    ordinary code)."""
    if _in_llvm_callback(frame):
        again = threading.Timer(RESEND_SECONDS, os.kill, (os.getpid(), signum))
        again.daemon = True
        _resends[:] = [t for t in _resends if not t.finished.is_set()] + [again]
        again.start()
        return
    raise KeyboardInterrupt


def _exit_interrupted() -> None:
    click.echo("heightmesh: interrupted", err=True)
    sys.exit(130)


def _fail(err: BaseException, debug: bool, code: int) -> None:
    if debug:
        import traceback

        traceback.print_exception(type(err), err, err.__traceback__, file=sys.stderr)
    msg = shown(str(err)) if str(err) else type(err).__name__  # one line, whatever it holds
    click.echo(f"heightmesh: error: {msg}", err=True)
    sys.exit(code)


class HeightmeshGroup(click.Group):
    """Maps the library's exceptions to the contract's exit codes."""

    def invoke(self, ctx):
        debug = "--debug" in sys.argv
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except KeyboardInterrupt:
            _exit_interrupted()
        except BrokenPipeError:
            # the reader went away (`heightmesh info x --json | head`): not an error
            try:
                sys.stdout = open(os.devnull, "w")
            except OSError:
                pass
            sys.exit(0)
        except CheckFailed as err:
            _fail(err, debug, 1)
        except InputError as err:
            _fail(err, debug, 3)
        except OutputError as err:
            _fail(err, debug, 4)
        except HeightmeshError as err:
            _fail(err, debug, err.exit_code)
        except MemoryError as err:
            from ..readers import out_of_memory

            _fail(out_of_memory(None, err), debug, 3)
        except Exception as err:  # a bug: one line, the traceback with --debug
            if interrupted(err):
                _exit_interrupted()
            _fail(RuntimeError(f"internal error: {type(err).__name__}: {err}"), debug, 5)

    def main(self, *args, **kwargs):
        before = {}
        for s in (signal.SIGTERM, signal.SIGINT):
            try:
                before[s] = signal.signal(s, _on_signal)
            except ValueError:  # not the main thread (e.g. inside a test runner thread)
                pass
        try:
            return super().main(*args, **kwargs)
        except KeyboardInterrupt:
            _exit_interrupted()
        finally:
            # a signal still to be sent again came as the run ended: the outputs are
            # complete, and under the restored handler it would kill the process
            while _resends:
                _resends.pop().cancel()
            for s, handler in before.items():
                signal.signal(s, handler if handler is not None else signal.SIG_DFL)


@click.group(cls=HeightmeshGroup, epilog=EXIT_HELP,
             context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="heightmesh")
def main():
    """Turn terrain height fields (GeoTIFF, PGM, PNG) into compact triangle
    meshes (GLB, OBJ, PLY) with an honest error report.

    \b
    Examples:
      heightmesh info dem.tif --json
      heightmesh mesh dem.tif --max-error 1 -o dem.glb --report dem.json
      heightmesh mesh a.tif b.tif --out-dir out --format glb,obj --max-error 2
      heightmesh eval dem.tif dem.glb --max-error 1
      heightmesh tiles big.tif --max-error 1 --out-dir big_tiles --workers 2
    """


main.add_command(info, "info")
main.add_command(mesh_cmd, "mesh")
main.add_command(eval_cmd, "eval")
main.add_command(regress_cmd, "regress")
main.add_command(tiles_cmd, "tiles")
