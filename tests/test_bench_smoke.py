"""bench/fbm.py: shape, range, seam closure and determinism of the fBm generator (no timing)."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

_PATH = Path(__file__).resolve().parent.parent / "bench" / "fbm.py"


@pytest.fixture(scope="module")
def fbm():
    spec = importlib.util.spec_from_file_location("bench_fbm", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("size", [3, 17, 65, 129])
def test_shape_and_range(fbm, size):
    z = fbm.fbm(size, seed=1)
    assert z.shape == (size, size)
    assert z.dtype == np.float64
    assert np.all(np.isfinite(z))
    assert z.min() == pytest.approx(0.0, abs=1e-9)
    assert z.max() == pytest.approx(1000.0, rel=1e-12)


def test_power_of_two_plus_one_is_periodically_closed(fbm):
    z = fbm.fbm(65, seed=3)
    np.testing.assert_array_equal(z[0], z[-1])
    np.testing.assert_array_equal(z[:, 0], z[:, -1])


def test_other_sizes_and_custom_range(fbm):
    z = fbm.fbm(50, seed=2, lo=-5.0, hi=5.0)
    assert z.shape == (50, 50)
    assert z.min() == pytest.approx(-5.0) and z.max() == pytest.approx(5.0)


def test_deterministic_and_seed_dependent(fbm):
    a = fbm.fbm(33, seed=7)
    b = fbm.fbm(33, seed=7)
    c = fbm.fbm(33, seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_rough_but_not_white_noise(fbm):
    # an fBm surface is correlated: neighbouring samples differ far less than the range
    z = fbm.fbm(129, seed=4)
    step = np.abs(np.diff(z, axis=1)).mean()
    assert 0 < step < 0.05 * (z.max() - z.min())


def test_cached_tif_round_trips(fbm, tmp_path):
    rasterio = pytest.importorskip("rasterio")
    p = fbm.cached(17, tmp_path, seed=5)
    assert p.exists()
    with rasterio.open(p) as src:
        got = src.read(1)
    np.testing.assert_allclose(got, fbm.fbm(17, seed=5).astype(np.float32))
    assert fbm.cached(17, tmp_path, seed=5) == p  # second call reuses the file
