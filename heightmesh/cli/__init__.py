"""The command line: one module per command over the shared :mod:`.options`; imports
run one way, from here to the library. ``main`` is the click group (what CliRunner
calls); ``console_main`` is the console entry point."""
from .main import main

__all__ = ["main", "console_main"]


def console_main() -> None:
    """``heightmesh`` as a command: :func:`main`, then a fast exit.

    By the time ``main`` returns, every output file is written, closed and renamed
    into place; only the interpreter's teardown is left, and tearing down numba's
    runtime took 0.4-0.6 s a command. So the standard streams are flushed and the
    process ends there (os._exit). Tests call ``main`` through CliRunner instead.
    """
    import os
    import sys

    try:
        main(prog_name="heightmesh")
        code = 0
    except SystemExit as exc:
        code = exc.code
        if code is None:
            code = 0
        elif not isinstance(code, int):
            try:
                print(code, file=sys.stderr)
            except (OSError, ValueError):
                pass
            code = 1
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except BrokenPipeError:
            pass  # the reader went away: as main treats it, not an error
        except (OSError, ValueError):
            if stream is sys.stdout and code == 0:
                code = 4  # an output that could not be written
    os._exit(code)
