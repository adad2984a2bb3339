"""Read height fields (PGM with our own parser; GeoTIFF, PNG, WebP, SRTM HGT and Arc/Info
ASCII grids through rasterio, only those: :mod:`heightmesh.drivers`).

Public functions
----------------
``read(path, *, band=None, encoding=None, z_scale=1.0, cell_size=None, tile=None, max_bytes=None) -> HeightField``
``parse_pgm(data, path="<bytes>", *, max_bytes=None) -> (samples, info)``
``decode_terrain_rgb(rgb, path="<array>") -> ndarray``
``decode_terrarium(rgb, path="<array>") -> ndarray``
``raster_summary(field) -> dict``
``available_memory() -> int | None``; ``memory_limits() -> list[(what, bytes)]``
``out_of_memory(path, err) -> InputError``

Every problem with an input raises :class:`~heightmesh.errors.InputError` with ONE line
``"<path as given>: <what is wrong: what was expected, what was found>"``.  Bad *parameters*
(``band < 1``, an unknown ``encoding`` name, a non-finite ``z_scale``) are programming or usage
errors and raise a plain :class:`ValueError`; the CLI validates them before calling.

Memory: ``read`` compares ``rows × cols ×`` :data:`BYTES_PER_SAMPLE` (the least meshing needs
per sample, measured by the bench) with ``max_bytes`` (when given) and with the memory this
process may still take (:func:`memory_limits`: ``/proc/meminfo`` MemAvailable, the address-space
and data limits ``RLIMIT_AS``/``RLIMIT_DATA`` (``ulimit -v``/``-d``) less what the process
already holds, and every cgroup limit (v2 ``memory.max``, v1 ``memory.limit_in_bytes``) on the
way from the process's cgroup to the root, less its use), from the header, before any pixel is
read.

Heights must lie within ±:data:`HEIGHT_LIMIT` (after ``--z-scale``), so that errors, their
squares and sums, and glTF's float32 positions stay finite: the report never holds a NaN.

PGM (netpbm) rules implemented by the own parser: P2 and P5; maxval 1..65535 (two bytes,
most significant first, when maxval > 255); whitespace is any of space, TAB, LF, VT, FF, CR;
``#`` comments run to the next CR or LF and may sit anywhere in the header, even inside a
token (a comment separates tokens: ``24# c\\n7`` is 24 then 7).  After maxval exactly one
whitespace byte delimits the raster; a comment's newline is not that delimiter (a comment right
before the raster needs one more whitespace byte) — except, leniently, when the byte after the
comment is not whitespace, in which case the raster starts right there.  In P2 rasters, ``#``
comments are also skipped (lenient; ``#`` can never be a sample).  Data after the first image
is ignored with a warning in ``field.warnings``.
"""
from __future__ import annotations

import math
import os
import re
import warnings as _warnings
from pathlib import Path
from dataclasses import dataclass, field as dc_field
from typing import Any, Callable

import numpy as np

from .errors import InputError, OptionError, shown
from .heightfield import HeightField

__all__ = [
    "BYTES_PER_SAMPLE",
    "read",
    "parse_pgm",
    "decode_terrain_rgb",
    "decode_terrarium",
    "raster_summary",
    "available_memory",
    "memory_limits",
    "out_of_memory",
    "HEIGHT_LIMIT",
]

#: Bytes meshing needs per raster sample at the least (measured; the memory check's floor).
BYTES_PER_SAMPLE = 112

ENCODINGS = ("terrain-rgb", "terrarium")

_WS = b" \t\n\x0b\x0c\r"
_PGM_HEADER_MAX = 1 << 20  # a header (with its comments) longer than 1 MiB is refused
_DIGITS = frozenset(b"0123456789")
_WS_SET = frozenset(_WS)
#: Largest |height| read (see the module docstring); the coordinates' limit too.
HEIGHT_LIMIT = 1e30


# --------------------------------------------------------------------------- helpers

def _label(path) -> str:
    """The file's name for messages (escaped: :func:`heightmesh.errors.shown`)."""
    return shown(path)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _err(label: str, msg: str) -> InputError:
    return InputError(f"{label}: {_one_line(msg)}")


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


def _read_int(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except (OSError, ValueError):
        return None
    if not text or text == "max":
        return None
    try:
        return int(text)
    except ValueError:
        return None


def _cgroup_rooms(proc_cgroup: str = "/proc/self/cgroup",
                  root: str = "/sys/fs/cgroup") -> list[tuple[str, int]]:
    """(what, bytes left) for every memory limit of this process's cgroups (v2 and v1),
    from its own cgroup up to the root: a parent's limit binds the children too."""
    rooms = []
    try:
        lines = Path(proc_cgroup).read_text().splitlines()
    except OSError:
        lines = []
    base = Path(root)
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, rel = parts
        if controllers == "":  # cgroup v2: one unified hierarchy
            limit_name, use_name, top = "memory.max", "memory.current", base
        elif "memory" in controllers.split(","):  # cgroup v1 memory controller
            limit_name, use_name = "memory.limit_in_bytes", "memory.usage_in_bytes"
            top = base / "memory"
        else:
            continue
        here = top / rel.lstrip("/")
        while True:
            limit = _read_int(here / limit_name)
            if limit is not None and limit < (1 << 62):  # v1 says "no limit" with ~2^63
                used = _read_int(here / use_name) or 0
                rooms.append((f"cgroup limit {here / limit_name}", max(limit - used, 0)))
            if here == top or top not in here.parents:
                break
            here = here.parent
    return rooms


def _status_bytes(key: str) -> int | None:
    """A "VmSize:"-style figure of /proc/self/status, in bytes."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith(key):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def memory_limits() -> list[tuple[str, int]]:
    """Every bound on the memory this process may still take: (what, bytes left)."""
    rooms: list[tuple[str, int]] = []
    avail = None
    try:
        with open("/proc/meminfo", "rb") as f:
            for line in f:
                if line.startswith(b"MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        avail = None
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    if avail is not None:
        rooms.append(("available memory", avail))
    try:
        import resource
    except ImportError:  # not POSIX
        resource = None
    if resource is not None:
        for name, what, status in (("RLIMIT_AS", "address-space limit (ulimit -v)", "VmSize:"),
                                   ("RLIMIT_DATA", "data limit (ulimit -d)", "VmData:")):
            lim = getattr(resource, name, None)
            if lim is None:
                continue
            try:
                soft = resource.getrlimit(lim)[0]
            except (OSError, ValueError):
                continue
            if soft == resource.RLIM_INFINITY or soft < 0:
                continue
            used = _status_bytes(status) or 0
            rooms.append((f"{what} {soft} bytes", max(soft - used, 0)))
    rooms += _cgroup_rooms()
    return rooms


def available_memory() -> int | None:
    """Bytes of memory available to this process (the tightest of :func:`memory_limits`),
    or None when unknown."""
    rooms = memory_limits()
    return min(r for _, r in rooms) if rooms else None


def out_of_memory(path, err: BaseException | None = None) -> InputError:
    """The InputError for a MemoryError met while reading or meshing ``path``."""
    detail = f" ({err})" if err is not None and str(err) else ""
    where = f"{shown(path)}: " if path else ""
    return InputError(f"{where}out of memory{detail}; a smaller input (or more memory) is "
                      "needed")


def _check_memory(label: str, samples: int, max_bytes: int | None, extra: int = 0) -> None:
    need = int(samples) * BYTES_PER_SAMPLE + int(extra)
    if max_bytes is not None and need > max_bytes:
        raise _err(label, f"too large to mesh: {samples} samples need about {_gib(need)}, "
                          f"the limit is {_gib(max_bytes)} ({max_bytes} bytes)")
    rooms = memory_limits()
    if rooms:
        what, avail = min(rooms, key=lambda r: r[1])
        if need > avail:
            raise _err(label, f"too large to mesh: {samples} samples need about {_gib(need)}, "
                              f"{_gib(avail)} available (the {what})")


def _check_params(band, encoding, z_scale, cell_size, tile=None) -> None:
    if band is not None:
        if isinstance(band, bool) or not isinstance(band, (int, np.integer)) or band < 1:
            raise ValueError(f"band must be an integer >= 1, got {band!r}")
    if encoding is not None and encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {', '.join(ENCODINGS)}, got {encoding!r}")
    if not math.isfinite(float(z_scale)):
        raise ValueError(f"z_scale must be finite, got {z_scale!r}")
    if cell_size is not None and not (math.isfinite(float(cell_size)) and float(cell_size) > 0):
        raise ValueError(f"cell_size must be a finite number > 0, got {cell_size!r}")
    if tile is not None and cell_size is not None:
        raise OptionError("--cell-size and --tile both set the spacing; give one of them")


# --------------------------------------------------------------------------- PGM

def _pgm_header(label: str, b: bytes, complete: bool):
    """Parse magic, width, height, maxval. Returns (magic, w, h, maxval, raster_offset)."""
    n = len(b)
    if n < 2 or b[0:1] != b"P" or b[1:2] not in (b"2", b"5"):
        found = b[:2]
        if n >= 2 and b[0:1] == b"P" and b[1:2] in (b"1", b"3", b"4", b"6", b"7"):
            raise _err(label, f"unsupported netpbm format P{b[1:2].decode()}; expected a "
                              "grayscale PGM (magic P2 or P5)")
        raise _err(label, f"not a PGM file: expected magic P2 or P5, found {found!r}")
    magic = b[:2].decode()

    def truncated(where: str) -> InputError:
        if not complete:
            return _err(label, f"PGM header longer than {_PGM_HEADER_MAX} bytes "
                               f"(still inside the header at {where})")
        return _err(label, f"truncated PGM header: file ends {where}")

    pos = 2
    if pos >= n:
        raise truncated("after the magic number, before the width")
    if b[pos] not in _WS_SET and b[pos] != 0x23:
        raise _err(label, f"bad PGM header: expected whitespace after {magic}, "
                          f"found {b[pos:pos + 8]!r}")

    def skip_comment(p: int, where: str) -> int:
        # p at '#': skip through the next CR or LF
        q = p + 1
        while q < n and b[q] not in (0x0A, 0x0D):
            q += 1
        if q >= n:
            raise truncated(f"inside a comment {where}")
        return q + 1

    values = []
    for name in ("width", "height", "maxval"):
        where = f"before the {name}"
        while pos < n:
            c = b[pos]
            if c in _WS_SET:
                pos += 1
            elif c == 0x23:
                pos = skip_comment(pos, where)
            else:
                break
        if pos >= n:
            raise truncated(where)
        start = pos
        while pos < n and b[pos] in _DIGITS:
            pos += 1
        tok = b[start:pos]
        if pos < n and b[pos] not in _WS_SET and b[pos] != 0x23:
            end = pos
            while end < n and end - start < 16 and b[end] not in _WS_SET and b[end] != 0x23:
                end += 1
            raise _err(label, f"bad PGM header: expected the {name} as a positive decimal "
                              f"integer, found {b[start:end]!r}")
        if not tok:
            raise _err(label, f"bad PGM header: expected the {name}, found nothing")
        digits = tok.lstrip(b"0")
        if len(digits) > 15:
            raise _err(label, f"bad PGM header: {name} {tok[:20].decode()}... is too large")
        if pos >= n and name != "maxval":
            raise truncated(f"after the {name}")
        values.append(int(tok))
    w, h, maxval = values
    if w == 0 or h == 0:
        raise _err(label, f"bad PGM header: expected width and height >= 1, found {w}×{h}")
    if not 1 <= maxval <= 65535:
        raise _err(label, f"bad PGM header: expected maxval 1..65535, found {maxval}")
    # raster delimiter: comments may still come, then exactly one whitespace byte
    after_comment = False
    while pos < n and b[pos] == 0x23:
        pos = skip_comment(pos, "after the maxval")
        after_comment = True
    if pos >= n:
        if not complete:
            raise truncated("after the maxval")
        off = n
    elif b[pos] in _WS_SET:
        off = pos + 1
    else:  # only reachable right after a comment: lenient, the raster starts here
        assert after_comment
        off = pos
    return magic, w, h, maxval, off


def _pgm_core(label: str, size: int, read_at: Callable[[int, int | None], bytes],
              max_bytes: int | None, window=None, memmap_path=None, header_only=False):
    head = read_at(0, _PGM_HEADER_MAX)
    complete = len(head) >= size
    magic, w, h, maxval, off = _pgm_header(label, head, complete)
    nsamp = w * h
    remaining = max(size - off, 0)
    if header_only:
        return None, {"maxval": maxval, "format": magic, "warnings": [], "shape": (h, w)}
    win_samples = nsamp if window is None or magic == "P2" else int(window[2]) * int(window[3])
    _check_memory(label, win_samples, max_bytes, extra=remaining if magic == "P2" else 0)
    warn: list[str] = []
    if magic == "P5":
        bps = 1 if maxval < 256 else 2
        expected = nsamp * bps
        if remaining < expected:
            raise _err(label, f"truncated PGM raster: expected {expected} bytes "
                              f"({w}×{h} samples × {bps} byte{'s' if bps > 1 else ''}), "
                              f"found {remaining}")
        dt = np.uint8 if bps == 1 else ">u2"
        if window is not None and memmap_path is not None:
            # only the window's rows are read from disk
            r0, c0, wr, wc = (int(v) for v in window)
            mm = np.memmap(memmap_path, dtype=dt, mode="r", offset=off, shape=(h, w))
            arr = np.array(mm[r0:r0 + wr, c0:c0 + wc])
            del mm
            window = None
        else:
            raw = read_at(off, expected)
            if len(raw) < expected:  # file shrank meanwhile
                raise _err(label, f"truncated PGM raster: expected {expected} bytes, "
                                  f"found {len(raw)}")
            arr = np.frombuffer(raw, dtype=dt).reshape(h, w)
        extra = remaining - expected
        if extra > 0:
            tail = read_at(off + expected, 64)
            if tail[:1] == b"P" and tail[1:2] in b"123456":
                warn.append(f"{label}: {extra} bytes after the first image (another netpbm "
                            "image?) ignored; only the first image is read")
            elif extra > 64 or tail.strip(_WS):
                warn.append(f"{label}: {extra} bytes of extra data after the first image ignored")
    else:
        text = read_at(off, None)
        if b"#" in text:
            text = re.sub(rb"#[^\r\n]*", b" ", text)
        bad = None
        if _P2_CLASS[np.frombuffer(text, np.uint8)].any():
            bad = re.search(rb"[^0-9 \t\n\x0b\x0c\r]", text)
        if bad is not None:
            s, e = bad.start(), bad.start()
            while s > 0 and text[s - 1] not in _WS_SET:
                s -= 1
            while e < len(text) and text[e] not in _WS_SET and e - s < 16:
                e += 1
            index = len(text[:s].split())
            if index < nsamp:
                raise _err(label, f"bad P2 raster: expected decimal samples 0..{maxval}, found "
                                  f"{text[s:e]!r} as sample {index} (row {index // w}, "
                                  f"col {index % w})")
            text = text[:s]
            warn.append(f"{label}: extra data after the first image ignored")
        starts, ends = _p2_tokens(text)
        if len(starts) < nsamp:
            raise _err(label, f"truncated P2 raster: expected {nsamp} samples ({w}×{h}), "
                              f"found {len(starts)}")
        if len(starts) > nsamp and not warn:
            warn.append(f"{label}: {len(starts) - nsamp} extra values after the first image "
                        "ignored")
        arr = _p2_values(text, starts[:nsamp], ends[:nsamp])
        if arr is None:  # a sample of more than 6 digits: leading zeros, or too large
            tokens = [t.lstrip(b"0") or b"0" for t in text.split()[:nsamp]]
            for i, t in enumerate(tokens):
                if len(t) > 6:
                    raise _err(label, f"bad P2 raster: sample {t[:12].decode()}... at row {i // w}, "
                                      f"col {i % w} exceeds maxval {maxval}")
            arr = np.array(tokens).astype(np.int64)
        arr = arr.reshape(h, w)
    if window is not None:  # a P2 is parsed whole, then cut
        r0, c0, wr, wc = (int(v) for v in window)
        arr = arr[r0:r0 + wr, c0:c0 + wc]
    over = arr > maxval
    if over.any():
        i = int(np.flatnonzero(over)[0])
        r, c = divmod(i, w)
        raise _err(label, f"bad PGM raster: sample {int(arr[r, c])} at row {r}, col {c} exceeds "
                          f"maxval {maxval} ({int(over.sum())} such samples)")
    out = arr.astype(np.uint8 if maxval < 256 else np.uint16)
    info = {"maxval": maxval, "format": magic, "warnings": warn, "shape": (h, w)}
    return out, info


# bytes that may not appear in a P2 raster (after comments are blanked): not a digit, not
# whitespace
_P2_CLASS = np.ones(256, bool)
_P2_CLASS[np.frombuffer(b"0123456789" + _WS, np.uint8)] = False


def _p2_tokens(text: bytes):
    """(starts, ends) of the digit runs of a P2 raster that holds only digits and
    whitespace (checked by the caller)."""
    digit = np.frombuffer(text, np.uint8) > 0x20  # every non-whitespace byte is a digit here
    step = np.diff(digit.view(np.int8), prepend=np.int8(0), append=np.int8(0))
    return np.flatnonzero(step == 1), np.flatnonzero(step == -1)


def _p2_values(text: bytes, starts, ends):
    """The decimal values of the digit runs, as int64, or None when one is longer
    than 6 digits (the caller's slower path says why). Parsing the bytes in numpy
    takes a tenth of the time of splitting them into Python objects."""
    length = ends - starts
    longest = int(length.max()) if len(length) else 0
    if longest > 6:
        return None
    b = np.frombuffer(text, np.uint8)
    vals = np.zeros(len(starts), np.int64)
    last = ends - 1
    scale = 1
    for k in range(longest):
        digit = b[np.maximum(last - k, 0)].astype(np.int64) - 0x30
        vals += np.where(length > k, digit, 0) * scale
        scale *= 10
    return vals


def parse_pgm(data: bytes, path: str = "<bytes>", *, max_bytes: int | None = None):
    """Parse a PGM (P2 or P5) held in memory.

    Returns ``(samples, info)``: ``samples`` is a (rows, cols) uint8 (maxval < 256) or uint16
    array of the raw samples; ``info`` is ``{"maxval", "format", "warnings"}``.  Any problem
    raises :class:`InputError` naming ``path``; sizes are checked before allocating.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise _err(path, f"expected PGM bytes, found {type(data).__name__}")
    data = bytes(data)
    if not data:
        raise _err(path, "empty file (0 bytes); expected a PGM image")

    def read_at(off, n):
        return data[off:] if n is None else data[off:off + n]

    return _pgm_core(path, len(data), read_at, max_bytes)


def _read_pgm_file(path, label: str, max_bytes, window=None, header_only=False):
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        def read_at(off, n):
            f.seek(off)
            return f.read() if n is None else f.read(n)
        return _pgm_core(label, size, read_at, max_bytes, window=window, memmap_path=path,
                         header_only=header_only)


# --------------------------------------------------------------------------- RGB decoders

def _rgb_channels(rgb, path: str):
    try:
        a = np.asarray(rgb)
    except Exception as e:  # ragged lists and the like
        raise _err(path, f"expected an RGB(A) array of shape (rows, cols, 3|4), "
                         f"found an object numpy cannot read as an array ({type(e).__name__})")
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise _err(path, f"expected an RGB(A) array of shape (rows, cols, 3|4), found shape "
                         f"{tuple(a.shape)}")
    if a.dtype.kind in "ui":
        if a.size and (int(a.min()) < 0 or int(a.max()) > 255):
            raise _err(path, f"expected 8-bit channel values 0..255, found "
                             f"{int(a.min())}..{int(a.max())}")
        a = a.astype(np.int64)
    elif a.dtype.kind == "f":
        if a.size:
            if not np.isfinite(a).all():
                raise _err(path, "expected 8-bit channel values 0..255, found NaN or Inf")
            if a.min() < 0 or a.max() > 255 or (a != np.floor(a)).any():
                raise _err(path, "expected integer channel values 0..255, found "
                                 f"{float(a.min())}..{float(a.max())} or fractions")
        a = a.astype(np.int64)
    else:
        raise _err(path, f"expected an 8-bit integer RGB(A) array, found dtype {a.dtype}")
    alpha = a[:, :, 3] if a.shape[2] == 4 else None
    return a[:, :, 0], a[:, :, 1], a[:, :, 2], alpha


def decode_terrain_rgb(rgb, path: str = "<array>") -> np.ndarray:
    """Mapbox Terrain-RGB: h = −10000 + (R·65536 + G·256 + B)·0.1 metres.

    ``rgb`` is channels-last: shape (rows, cols, 3) or (rows, cols, 4), values 0..255 (any
    integer dtype, or floats holding integers).  Returns (rows, cols) float64; with an alpha
    channel, samples of alpha 0 are NaN.  Computed as (v − 100000) / 10 — one correctly rounded
    division, the closest double to the exact decimal height.  Bad shapes, dtypes or values
    raise :class:`InputError` naming ``path``.
    """
    r, g, b, alpha = _rgb_channels(rgb, path)
    v = r * 65536 + g * 256 + b
    h = (v - 100000).astype(np.float64) / 10.0
    if alpha is not None:
        h[alpha == 0] = np.nan
    return h


def decode_terrarium(rgb, path: str = "<array>") -> np.ndarray:
    """Terrarium: h = R·256 + G + B/256 − 32768 metres (exact in float64).

    Same input convention and errors as :func:`decode_terrain_rgb`.
    """
    r, g, b, alpha = _rgb_channels(rgb, path)
    h = (r * 256 + g - 32768).astype(np.float64) + b.astype(np.float64) / 256.0
    if alpha is not None:
        h[alpha == 0] = np.nan
    return h


# --------------------------------------------------------------------------- rasterio

def _gdal_cause(e: BaseException) -> str:
    parts: list[str] = []
    seen = set()
    cur: BaseException | None = e
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        msg = _one_line(str(cur)) or type(cur).__name__
        if msg not in parts and "See previous exception" not in msg:
            parts.append(msg)
        cur = cur.__cause__ or cur.__context__
    return "; ".join(parts) or type(e).__name__


def _is_rgb(ds) -> bool:
    """3 or 4 uint8 bands: can be decoded with --encoding."""
    return ds.count in (3, 4) and all(dt == "uint8" for dt in ds.dtypes)


def _is_rgb_image(ds) -> bool:
    """An RGB(A) picture format (PNG, WebP): needs --encoding (or --band)."""
    return _is_rgb(ds) and ds.driver in ("PNG", "WEBP")


def _is_gray_alpha(ds) -> bool:
    try:
        from rasterio.enums import ColorInterp
        return ds.count == 2 and ds.colorinterp[1] == ColorInterp.alpha
    except Exception:
        return False


def _open_checks(path, label: str) -> None:
    text = os.fsdecode(path) if isinstance(path, (str, bytes, os.PathLike)) else str(path)
    if text.startswith("/vsi") or "://" in text:
        raise _err(label, "only local files are read (no /vsi paths or URLs)")
    if not os.path.exists(path):
        raise _err(label, "no such file")
    if os.path.isdir(path):
        raise _err(label, "is a directory; expected a raster file")
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            f.read(1)
    except OSError as e:
        raise _err(label, f"cannot open: {e.strerror or e}")
    if size == 0:
        raise _err(label, "empty file (0 bytes); expected a raster (GeoTIFF, PNG, PGM, ...)")


def _looks_pgm(path) -> bool:
    if Path(path).suffix.lower() in (".pgm", ".pnm"):
        return True
    with open(path, "rb") as f:
        return f.read(2) in (b"P2", b"P5")


def _gdal_name(path):
    """(the name GDAL is given, rasterio opener or None).

    GDAL takes UTF-8 names; a name that is not UTF-8 (Latin-1 file names, say) is
    given as a stand-in, and GDAL's every file access (the raster and its sidecars,
    ``.aux.xml``, ``.msk``, world files) is mapped back to the real bytes."""
    raw = os.fsencode(path)
    try:
        raw.decode("utf-8")
        return os.fsdecode(raw), None
    except UnicodeDecodeError:
        pass
    folder, base = os.path.split(os.path.abspath(raw))
    stem, ext = os.path.splitext(base)
    stand_dir = "/heightmesh-input"
    stand_stem = "input"
    # the suffix is kept (drivers look at it), the stem stands in for the real one
    stand_ext = ext.decode("ascii") if ext.isascii() else ""
    real_stem = stem if ext.isascii() else base

    def opener(name, mode="rb"):
        if "w" in mode or "a" in mode or "+" in mode:
            raise PermissionError(f"{name}: heightmesh opens inputs read-only")
        text = os.fsdecode(name)
        if os.path.dirname(text) != stand_dir:
            raise FileNotFoundError(name)
        leaf = os.path.basename(text)
        if leaf.startswith(stand_stem):
            real = real_stem + os.fsencode(leaf[len(stand_stem):])
        else:
            real = os.fsencode(leaf)
        return open(os.path.join(folder, real), "rb")

    return f"{stand_dir}/{stand_stem}{stand_ext}", opener


def _block_cache(window) -> dict:
    """GDAL's block cache for a read: small for a whole raster, read block by block once
    (a big cache's blocks stayed as process memory after the read: 67 MB of a 4097²
    float32 GeoTIFF); GDAL's own for windows, which may share blocks, or when the user
    sets GDAL_CACHEMAX."""
    if window is not None or "GDAL_CACHEMAX" in os.environ:
        return {}
    return {"GDAL_CACHEMAX": 16}  # MB


def _raster_read(path, label, *, band, encoding, max_bytes, for_mask=False, window=None,
                 header_only=False):
    """Read one band (or decode RGB) with rasterio. Returns a dict of raw results."""
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    from .drivers import ALLOWED_TEXT, choose_driver, describe_format

    with open(path, "rb") as fh:
        head = fh.read(4096)
    driver = choose_driver(path, head)
    if driver is None:
        raise _err(label, f"not a raster format heightmesh reads: found {describe_format(head)};"
                          f" expected {ALLOWED_TEXT}")
    out: dict[str, Any] = {"warnings": []}
    with _warnings.catch_warnings(record=True) as caught:
        _warnings.simplefilter("always")
        try:
            with rasterio.Env(GTIFF_POINT_GEO_IGNORE=False, **_block_cache(window)):
                name, opener = _gdal_name(path)
                try:
                    # GDAL may use this one driver and no other (not VRT, WMS, ...)
                    ds = rasterio.open(name, driver=driver, sharing=False, opener=opener)
                except MemoryError:
                    raise
                except Exception as e:
                    raise _err(label, f"not a readable {driver} raster: {_gdal_cause(e)}") from e
                with ds:
                    _raster_from_ds(ds, label, out, band=band, encoding=encoding,
                                    max_bytes=max_bytes, for_mask=for_mask, window=window,
                                    header_only=header_only)
        finally:
            not_geo = False
            for w in caught:
                if issubclass(w.category, NotGeoreferencedWarning):
                    not_geo = True
                elif getattr(w.category, "__module__", "").startswith("rasterio"):
                    out["warnings"].append(f"{label}: {_one_line(str(w.message))}")
            out["not_georeferenced"] = not_geo
    return out


def _raster_from_ds(ds, label, out, *, band, encoding, max_bytes, for_mask, window=None,
                    header_only=False):
    from rasterio.enums import MaskFlags
    from rasterio.windows import Window

    from .drivers import ALLOWED

    if ds.driver not in ALLOWED:  # rasterio.open(driver=...) already made sure of it
        raise _err(label, f"{ds.driver} files are not read; expected one of "
                          f"{', '.join(ALLOWED)}")
    rows, cols, count = int(ds.height), int(ds.width), int(ds.count)
    if count < 1 or rows < 1 or cols < 1:
        raise _err(label, f"raster has no pixels ({rows}×{cols}, {count} bands)")
    out["shape"] = (rows, cols)
    try:
        out["transform"] = ds.transform
        out["crs"] = ds.crs.to_wkt() if ds.crs else None
    except MemoryError:
        raise
    except Exception as e:
        raise _err(label, f"cannot read georeferencing: {_gdal_cause(e)}") from e
    out["driver"] = ds.driver
    rgb = (not for_mask) and _is_rgb(ds)
    use_decode = rgb and encoding is not None
    if (not for_mask) and _is_rgb_image(ds) and encoding is None and band is None:
        raise _err(label, f"an RGB(A) image needs --encoding terrain-rgb or --encoding terrarium "
                          f"(found {count} uint8 bands; or pick one band with --band)")
    if band is not None and band > count:
        raise OptionError(f"{label}: --band {band} requested, but the raster has {count} "
                          f"band{'s' if count != 1 else ''}")
    if use_decode:
        if band is not None:
            out["warnings"].append(f"{label}: --band {band} ignored with --encoding {encoding}")
        b = 1
    else:
        b = band if band is not None else 1
        if band is None and count > 1 and not _is_gray_alpha(ds) and not for_mask:
            out["warnings"].append(f"{label}: has {count} bands; using band 1 "
                                   "(choose with --band)")
    dtype = ds.dtypes[b - 1]
    if not use_decode and ("complex" in dtype or np.dtype(dtype).kind not in "uif"):
        raise _err(label, f"unsupported dtype {dtype} (band {b}); expected an integer or real "
                          "height band")
    out["dtype"], out["band"] = dtype, b
    nod = ds.nodatavals[b - 1]
    out["nodata"] = None if nod is None else float(nod)
    if header_only:
        if use_decode:  # what the decoded heights will be (read() reports the same)
            out.update(encoding=encoding, stored_dtype=dtype, dtype="float64")
        return
    win = None
    if window is not None:
        r0, c0, wr, wc = (int(v) for v in window)
        win = Window(c0, r0, wc, wr)
        rows, cols = wr, wc
    _check_memory(label, rows * cols, max_bytes)
    try:
        if use_decode:
            data = ds.read(window=win)
            rgb_arr = np.moveaxis(data, 0, -1)
            dec = decode_terrain_rgb if encoding == "terrain-rgb" else decode_terrarium
            z = dec(rgb_arr, label)
            valid = np.isfinite(z)
            if count == 3 and ds.mask_flag_enums[0] != [MaskFlags.all_valid]:
                valid &= ds.read_masks(1, window=win) != 0
            out["encoding"] = encoding
            out["stored_dtype"] = dtype
            out["dtype"] = str(z.dtype)
            out["raw"] = z
            out["valid"] = valid
            return
        arr = ds.read(b, window=win)
        valid = np.ones(arr.shape, dtype=bool)
        flags = ds.mask_flag_enums[b - 1]
        if MaskFlags.per_dataset in flags or MaskFlags.alpha in flags or \
                (MaskFlags.nodata not in flags and MaskFlags.all_valid not in flags):
            valid &= ds.read_masks(b, window=win) != 0
    except InputError:
        raise
    except MemoryError:
        raise
    except Exception as e:
        raise _err(label, f"cannot read band {b}: {_gdal_cause(e)}") from e
    if nod is not None and not math.isnan(nod):
        with np.errstate(invalid="ignore"):
            valid &= arr != nod
    if arr.dtype.kind == "f":
        valid &= ~np.isnan(arr)
    out["raw"] = arr
    out["valid"] = valid


# --------------------------------------------------------------------------- read

def read(path, *, band: int | None = None, encoding: str | None = None, z_scale: float = 1.0,
         cell_size: float | None = None, tile=None, max_bytes: int | None = None,
         meshable: bool = True, window=None) -> HeightField:
    """Read a height field.

    ``.pgm``/``.pnm`` files or files starting with ``P2``/``P5`` go to the own PGM parser;
    everything else goes to rasterio, opened with the one allowed driver that fits it
    (:mod:`heightmesh.drivers`: GeoTIFF, PNG, WebP, SRTM HGT, Arc/Info ASCII grid); any
    other format is an InputError saying what the file looks like.

    - ``band``: 1-based band (default 1; a multi-band raster without it gets a warning).
    - ``encoding``: ``"terrain-rgb"`` or ``"terrarium"`` to decode an RGB(A) uint8 raster; an
      RGB(A) PNG with neither ``encoding`` nor ``band`` is an InputError naming
      ``--encoding``; an explicit ``band`` reads that channel as plain heights.  Ignored for
      inputs that are not RGB(A).
    - heights = samples × ``z_scale``; invalid samples (nodata, mask, NaN, alpha 0) are NaN
      and False in ``valid``.
    - ``cell_size`` is stored in the field (used for rasters without georeferencing);
      None means not given: 1 is used, and a decoded (Terrain-RGB/Terrarium) raster with
      neither ``cell_size`` nor ``tile`` gets a warning.
    - ``tile``: "Z/X/Y" (or (z, x, y)), the Web Mercator XYZ tile the raster is: its
      transform becomes the tile's EPSG:3857 bounds (pixel corners on the tile's edges)
      and ``meta["tile"]`` says so; for rasters without georeferencing only.
    - memory: meshing needs at least ``BYTES_PER_SAMPLE`` = 112 bytes per sample; from the
      header, before any pixel is read, ``rows × cols × 112`` must fit in ``max_bytes`` (when
      given) and in the available memory, else InputError "needs about X GiB, Y GiB available".
    - ``meshable=False`` (``heightmesh info``): a raster smaller than 2×2 or with no 2×2
      block of valid samples is returned with a warning saying why it cannot be meshed,
      instead of an InputError.
    - ``window=(row0, col0, rows, cols)``: only those samples, read through rasterio's
      windowed reads (a P5 PGM through a memory map; a P2 PGM is parsed whole, then cut).
      Values and validity are the whole read's; the transform is the window's (the whole
      raster's, shifted); the memory check counts the window; a window may hold no valid
      cell (a tile of nodata), so ``meshable`` does not apply. ``meta["raster_shape"]`` is
      the whole raster's shape.
    """
    from . import validate

    if tile is not None and not isinstance(tile, tuple):
        tile = validate.tile("tile", tile)
    _check_params(band, encoding, z_scale, cell_size, tile)
    label = _label(path)
    _open_checks(path, label)
    z_scale = float(z_scale)
    warn: list[str] = []
    meta: dict[str, Any] = {}
    if _looks_pgm(path):
        if band is not None and band != 1:
            raise OptionError(f"{label}: --band {band} requested, but a PGM has 1 band")
        samples, info = _read_pgm_file(path, label, max_bytes, window=window)
        warn += info["warnings"]
        meta["raster_shape"] = info["shape"]
        meta.update(maxval=info["maxval"], format=info["format"])
        raw = samples
        valid = np.ones(samples.shape, dtype=bool)
        transform = crs = nodata = None
        dtype, b = str(samples.dtype), 1
    else:
        res = _raster_read(path, label, band=band, encoding=encoding, max_bytes=max_bytes,
                           window=window)
        warn += res["warnings"]
        meta["raster_shape"] = res["shape"]
        raw, valid = res["raw"], res["valid"]
        crs, nodata, dtype, b = res["crs"], res["nodata"], res["dtype"], res["band"]
        t = res["transform"]
        if res["not_georeferenced"] or (crs is None and t.is_identity):
            transform = None
        elif window is not None:
            from affine import Affine

            transform = t @ Affine.translation(int(window[1]), int(window[0]))
        else:
            transform = t
        meta["driver"] = res["driver"]
        if "encoding" in res:
            meta["encoding"] = res["encoding"]
            meta["stored_dtype"] = res["stored_dtype"]
    rows, cols = raw.shape
    if window is not None:
        meshable = False
        meta["window"] = [int(v) for v in window]
    if tile is not None:
        if transform is not None or crs is not None:
            raise OptionError(f"{label}: --tile is for rasters without georeferencing; this "
                              "one has its own transform or CRS")
        from .coords import tile_georeferencing

        full = meta.get("raster_shape", (rows, cols))  # a window's tile is the whole raster's
        transform, crs = tile_georeferencing(tile, int(full[0]), int(full[1]))
        if window is not None:
            from affine import Affine

            transform = transform @ Affine.translation(int(window[1]), int(window[0]))
        meta["tile"] = "/".join(str(v) for v in tile)
    elif "encoding" in meta and transform is None and cell_size is None:
        warn.append(f"{label}: a {meta['encoding']} raster with neither --tile nor --cell-size "
                    "is meshed on 1-unit cells under heights in metres (a slippy-map tile? "
                    "give --tile Z/X/Y)")
    if transform is not None and cell_size is not None and float(cell_size) != 1.0:
        warn.append(f"--cell-size {float(cell_size):g} ignored: the raster is georeferenced, "
                    "its transform gives the spacing")
    unmeshable = []
    if rows < 2 or cols < 2:
        unmeshable.append(f"too small to mesh: {rows}×{cols}; need at least 2×2")
        if meshable:
            raise _err(label, unmeshable[-1])
    if raw.dtype.kind == "f":
        inf = np.isinf(raw) & valid
        if inf.any():
            r, c = np.argwhere(inf)[0]
            raise _err(label, f"{int(inf.sum())} samples are ±Inf (first at row {r}, col {c}); "
                              "expected finite heights (or declare Inf as nodata)")
    with np.errstate(invalid="ignore", over="ignore"):  # signalling NaNs raise "invalid"
        z = raw.astype(np.float64)
    _check_heights(label, z, valid, "")
    if z_scale != 1.0:
        with np.errstate(over="ignore", invalid="ignore"):
            z *= z_scale
        _check_heights(label, z, valid, f" after --z-scale {z_scale:g}")
    z[~valid] = np.nan
    field = HeightField(z=z, valid=valid, transform=transform, crs=crs, nodata=nodata,
                        dtype=dtype, path=label, band=b,
                        cell_size=1.0 if cell_size is None else float(cell_size),
                        warnings=warn, meta=meta)
    if not unmeshable and not field.valid_cells().any():
        unmeshable.append(f"no valid cell: no 2×2 block of valid samples "
                          f"({field.valid_samples} valid samples of {rows * cols})")
        if meshable:
            raise _err(label, unmeshable[-1])
    if unmeshable and window is None:
        field.warnings.append("cannot be meshed: " + unmeshable[0])
        field.meta["unmeshable"] = unmeshable[0]
    return field


def _check_heights(label: str, z: np.ndarray, valid: np.ndarray, after: str) -> None:
    """Heights beyond ±HEIGHT_LIMIT: InputError, or OptionError when --z-scale made them."""
    with np.errstate(invalid="ignore"):
        bad = valid & ~(np.abs(z) <= HEIGHT_LIMIT)
    if not bad.any():
        return
    r, c = np.argwhere(bad)[0]
    msg = (f"{int(bad.sum())} heights{after} lie beyond ±{HEIGHT_LIMIT:g} (first "
           f"{z[r, c]:.4g} at row {r}, col {c}); heightmesh meshes heights within that")
    if after:
        raise OptionError(f"{label}: {msg}")
    raise _err(label, msg)


@dataclass
class RasterHeader:
    """A raster as its header describes it (no pixel read): what the output frame, the
    report's ``input`` and the tile plan need (:func:`read_header`)."""

    path: str
    shape: tuple
    dtype: str
    crs: str | None
    transform: Any
    nodata: float | None
    band: int
    cell_size: float
    warnings: list = dc_field(default_factory=list)
    meta: dict = dc_field(default_factory=dict)


def read_header(path, *, band: int | None = None, encoding: str | None = None,
                z_scale: float = 1.0, cell_size: float | None = None,
                tile=None) -> RasterHeader:
    """What a raster is, from its header alone: shape, transform, crs, nodata, dtype, band
    and cell size as :func:`read` gives them (``--tile`` georeferencing included), with
    the same checks of ``band`` and ``encoding`` (``z_scale`` is only checked). The tiled
    commands plan their windows from it (``heightmesh.tiling``)."""
    from . import validate

    if tile is not None and not isinstance(tile, tuple):
        tile = validate.tile("tile", tile)
    _check_params(band, encoding, z_scale, cell_size, tile)
    label = _label(path)
    _open_checks(path, label)
    meta: dict[str, Any] = {}
    warn: list[str] = []
    if _looks_pgm(path):
        if band is not None and band != 1:
            raise OptionError(f"{label}: --band {band} requested, but a PGM has 1 band")
        _, info = _read_pgm_file(path, label, None, header_only=True)
        meta.update(maxval=info["maxval"], format=info["format"])
        shape = info["shape"]
        transform = crs = nodata = None
        dtype, b = ("uint8" if info["maxval"] < 256 else "uint16"), 1
    else:
        res = _raster_read(path, label, band=band, encoding=encoding, max_bytes=None,
                           header_only=True)
        warn += res["warnings"]
        crs, nodata, dtype, b = res["crs"], res["nodata"], res["dtype"], res["band"]
        t = res["transform"]
        transform = None if (res["not_georeferenced"] or (crs is None and t.is_identity)) else t
        meta["driver"] = res["driver"]
        if "encoding" in res:
            meta.update(encoding=res["encoding"], stored_dtype=res["stored_dtype"])
        shape = res["shape"]
    if tile is not None:
        if transform is not None or crs is not None:
            raise OptionError(f"{label}: --tile is for rasters without georeferencing; this "
                              "one has its own transform or CRS")
        from .coords import tile_georeferencing

        transform, crs = tile_georeferencing(tile, int(shape[0]), int(shape[1]))
        meta["tile"] = "/".join(str(v) for v in tile)
    if transform is not None and cell_size is not None and float(cell_size) != 1.0:
        warn.append(f"--cell-size {float(cell_size):g} ignored: the raster is georeferenced, "
                    "its transform gives the spacing")
    return RasterHeader(path=label, shape=(int(shape[0]), int(shape[1])), dtype=str(dtype),
                        crs=crs, transform=transform, nodata=nodata, band=int(b),
                        cell_size=1.0 if cell_size is None else float(cell_size),
                        warnings=warn, meta=meta)


# --------------------------------------------------------------------------- summary

def _json_num(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def raster_summary(field: HeightField) -> dict:
    """JSON-safe summary: shape, dtype (of the heights: float64 for a decoded RGB raster),
    encoding (terrain-rgb, terrarium or None), tile ("Z/X/Y" or None), crs, transform
    [a,b,c,d,e,f] or None, nodata, min, max (over valid samples, None when there are
    none), valid_samples.  NaN/Inf → None."""
    t = field.transform
    tl = None if t is None else [float(v) for v in tuple(t)[:6]]
    zv = field.z[field.valid]
    return {
        "shape": [int(field.z.shape[0]), int(field.z.shape[1])],
        "dtype": str(field.dtype),
        "encoding": field.meta.get("encoding"),
        "tile": field.meta.get("tile"),
        "crs": field.crs,
        "transform": tl,
        "nodata": _json_num(field.nodata),
        "min": _json_num(zv.min()) if zv.size else None,
        "max": _json_num(zv.max()) if zv.size else None,
        "valid_samples": int(field.valid_samples),
    }


#: above this many samples ``info`` reads in windows (``heightmesh.tiling.windowed_stats``)
INFO_WHOLE_SAMPLES = 1 << 24


def describe(path, **read_kw) -> tuple[dict, str | None]:
    """``info``'s description of a raster, meshable or not: (the summary with
    ``suggested`` parameters and ``warnings``, the reason it cannot be meshed or None).

    A raster of more than :data:`INFO_WHOLE_SAMPLES` samples is described from its
    header and one pass over windows of 2048² samples: min, max and the valid count are
    exact, the percentiles behind δd and τ come from merged per-window histograms."""
    from .wavelets import suggest

    header = read_header(path, **read_kw)
    if header.shape[0] * header.shape[1] > INFO_WHOLE_SAMPLES:
        return _describe_windowed(path, header, read_kw)
    field = read(path, meshable=False, **read_kw)
    unmeshable = field.meta.get("unmeshable")
    out = raster_summary(field)
    out["suggested"] = None if unmeshable else suggest(field)
    out["warnings"] = list(field.warnings)
    return out, unmeshable


def _describe_windowed(path, header, read_kw) -> tuple[dict, str | None]:
    from .tiling import windowed_stats
    from .wavelets import default_levels

    g = windowed_stats(path, read_kw, header.shape)
    t = header.transform
    rows, cols = header.shape
    out = {"shape": [int(rows), int(cols)], "dtype": header.dtype,
           "encoding": header.meta.get("encoding"), "tile": header.meta.get("tile"),
           "crs": header.crs,
           "transform": None if t is None else [float(v) for v in tuple(t)[:6]],
           "nodata": _json_num(header.nodata), "min": _json_num(g["min"]),
           "max": _json_num(g["max"]), "valid_samples": int(g["valid_samples"])}
    unmeshable = None
    if rows < 2 or cols < 2:
        unmeshable = f"too small to mesh: {rows}×{cols}; need at least 2×2"
    elif not g["cells"]:
        unmeshable = (f"no valid cell: no 2×2 block of valid samples "
                      f"({g['valid_samples']} valid samples of {rows * cols})")
    out["suggested"] = None if unmeshable else {
        "levels": int(default_levels(header.shape)), "delta_d": float(g["delta_d"]),
        "tau": float(g["tau"])}
    out["warnings"] = list(header.warnings) + g["warnings"] + (
        [f"cannot be meshed: {unmeshable}"] if unmeshable else [])
    return out, unmeshable
