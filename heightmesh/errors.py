"""Exception types; the CLI maps each to one exit code of the contract."""


class HeightmeshError(Exception):
    """Root of every error heightmesh raises on purpose."""

    exit_code = 5


class InputError(HeightmeshError, ValueError):
    """An input cannot be read or is not a valid height field (exit 3).

    The message names the file and says what was expected and what was found.
    """

    exit_code = 3


class OutputError(HeightmeshError, OSError):
    """An output cannot be written (exit 4)."""

    exit_code = 4


class CheckFailed(HeightmeshError):
    """A requested check failed (exit 1): a bound, a regression, a mesh fault."""

    exit_code = 1
