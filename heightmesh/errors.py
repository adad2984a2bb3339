"""Exception types; the CLI maps each to one exit code of the contract."""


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
    ``--crs`` on a raster without georeferencing."""

    exit_code = 2


class OutputError(HeightmeshError, OSError):
    """An output cannot be written (exit 4)."""

    exit_code = 4


class CheckFailed(HeightmeshError):
    """A requested check failed (exit 1): a bound, a regression, a mesh fault."""

    exit_code = 1
