"""Fractal (fBm) test terrains by spectral synthesis, cached as float32 GeoTIFFs.

``fbm(size, seed, hurst=0.8, lo=0.0, hi=1000.0)`` returns a (size, size) float64 array
with heights spanning exactly [lo, hi]. The surface is synthesised periodically on a
``2^k`` grid (random phases, amplitude ∝ |f|^-(H+1), i.e. power ∝ |f|^-(2H+2)) and, when
``size`` is ``2^k + 1``, closed by repeating the first row and column, so a periodic
surface gets the extra row and column Martini needs without a seam.

``cached(size, seed, out_dir)`` writes (once) and returns the path of a float32 GeoTIFF
with no georeferencing, which ``heightmesh mesh`` and ``bench/peer_cli.py`` both read.
Same size and seed give the same array on every machine (numpy's PCG64 generator).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

DEFAULT_HURST = 0.8
SEEDS = {1025: 1025, 2049: 2049, 4097: 4097}


def fbm(size: int, seed: int = 0, hurst: float = DEFAULT_HURST,
        lo: float = 0.0, hi: float = 1000.0) -> np.ndarray:
    """A (size, size) fBm height field, heights scaled to exactly [lo, hi]."""
    size = int(size)
    if size < 2:
        raise ValueError(f"size must be >= 2, got {size}")
    n = size - 1 if (size - 1) & (size - 2) == 0 and size > 2 else size
    rng = np.random.default_rng(seed)
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.rfftfreq(n)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f[0, 0] = 1.0
    amp = f ** (-(hurst + 1.0))
    amp[0, 0] = 0.0
    del f
    phase = rng.uniform(0.0, 2.0 * np.pi, size=amp.shape)
    mag = amp * rng.standard_normal(amp.shape)  # Gaussian amplitudes, not a fixed spectrum
    del amp
    spec = mag * np.exp(1j * phase)
    del mag, phase
    z = np.fft.irfft2(spec, s=(n, n))
    del spec
    if n != size:  # periodic closure to 2^k + 1
        z = np.concatenate([z, z[:1, :]], axis=0)
        z = np.concatenate([z, z[:, :1]], axis=1)
    zmin, zmax = float(z.min()), float(z.max())
    z = (z - zmin) * ((hi - lo) / (zmax - zmin)) + lo
    return np.ascontiguousarray(z, dtype=np.float64)


def write_tif(path, z: np.ndarray) -> None:
    """Float32 single-band GeoTIFF, uncompressed, no CRS or transform (atomic)."""
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}.tif")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(tmp, "w", driver="GTiff", width=z.shape[1], height=z.shape[0],
                           count=1, dtype="float32") as dst:
            dst.write(z.astype(np.float32), 1)
    os.replace(tmp, path)


def cached(size: int, out_dir, seed: int | None = None) -> Path:
    """Path of the cached fBm GeoTIFF for this size (made on first use)."""
    seed = SEEDS.get(int(size), int(size)) if seed is None else int(seed)
    path = Path(out_dir) / f"fbm{int(size)}_s{seed}.tif"
    if not path.exists():
        write_tif(path, fbm(size, seed))
    return path


if __name__ == "__main__":  # pragma: no cover - manual use
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[1025, 2049, 4097])
    ap.add_argument("--out", default=str(Path(__file__).parent / "out"))
    a = ap.parse_args()
    for s in a.sizes:
        print(cached(s, a.out))
