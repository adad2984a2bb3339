"""Exception types; the CLI maps each to one exit code of the contract. And
:func:`shown`, the one way a file name (or any text from outside) goes into a message."""
from __future__ import annotations

import os
import unicodedata

__all__ = ["HeightmeshError", "InputError", "OptionError", "OutputError", "CheckFailed",
           "shown", "interrupted"]

_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}
# control, format (bidi overrides), line/paragraph separators, lone surrogates, private use
_ESCAPED_CATEGORIES = frozenset(("Cc", "Cf", "Zl", "Zp", "Cs", "Co", "Cn"))


def shown(path) -> str:
    """``path`` as it may be printed: one line, no terminal escapes, any bytes.

    A name with a newline would cut a one-line message in two and an ANSI escape
    would drive the user's terminal; bytes that are not UTF-8 (Python keeps them as
    lone surrogates) would stop the print itself. Those become ``\\n``, ``\\x1b``,
    ``\\xff``-style escapes; every other character is kept as it is.
    """
    if isinstance(path, (bytes, bytearray)):
        text = bytes(path).decode("utf-8", "surrogateescape")
    else:
        try:
            text = os.fspath(path)
        except TypeError:
            text = str(path)
        if isinstance(text, bytes):
            text = text.decode("utf-8", "surrogateescape")
    if text.isprintable():
        return text
    out = []
    for ch in text:
        if ch.isprintable() or (ch == " "):
            out.append(ch)
            continue
        o = ord(ch)
        if ch in _NAMED:
            out.append(_NAMED[ch])
        elif 0xDC80 <= o <= 0xDCFF:  # a byte that was not UTF-8 (surrogateescape)
            out.append(f"\\x{o - 0xDC00:02x}")
        elif unicodedata.category(ch) in _ESCAPED_CATEGORIES or o < 0x20:
            out.append(f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}" if o < 0x10000
                       else f"\\U{o:08x}")
        else:  # other spaces (no-break space, ...): harmless, kept
            out.append(ch)
    return "".join(out)


class HeightmeshError(Exception):
    """Root of every error heightmesh raises on purpose."""

    exit_code = 5


class InputError(HeightmeshError, ValueError):
    """An input cannot be read or is not a valid height field (exit 3).

    The message names the file and says what was expected and what was found.
    """

    exit_code = 3


class OptionError(HeightmeshError, ValueError):
    """An option value that this input cannot take (exit 2, as click's usage errors):
    ``--band 3`` on a one-band raster, ``--levels`` beyond the raster's size,
    ``--crs`` on a raster without georeferencing, an output that names an input."""

    exit_code = 2


class OutputError(HeightmeshError, OSError):
    """An output cannot be written (exit 4)."""

    exit_code = 4


class CheckFailed(HeightmeshError):
    """A requested check failed (exit 1): a bound, a regression, a mesh fault."""

    exit_code = 1


def interrupted(err: BaseException) -> bool:
    """Whether ``err`` is an interrupt (Ctrl-C, or SIGTERM in the CLI) in another
    exception's clothes. A signal whose handler runs while a compiled kernel's
    result is handed back to Python (numba boxing an array) leaves CPython's
    ``SystemError: ... returned a result with an exception set``, with the
    KeyboardInterrupt as its cause: that is an interrupt, not a bug."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return True
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return False
