"""How helpers are compiled: once per signature of their arrays."""
import numpy as np
from numba import njit, types

from heightmesh.jit import helper


@helper
def _weighted(values, i, scale):
    return values[i] * scale


@njit
def _caller(values, i32, i64):
    # an int32 index read from a mesh array, an int64 one, and literal constants
    return (_weighted(values, i32, 2) + _weighted(values, i64, 3)
            + _weighted(values, np.int32(0), 1) + _weighted(values, 1, np.int32(4)))


def test_a_helper_compiles_once_for_int32_int64_and_literal_arguments():
    values = np.array([1.5, 2.0, 4.0])
    got = _caller(values, np.int32(2), 1)
    assert got == 4.0 * 2 + 2.0 * 3 + 1.5 * 1 + 2.0 * 4
    assert _weighted.signatures == [(types.Array(types.float64, 1, "C"), types.int64,
                                     types.int64)]


def test_a_helper_keeps_float_and_array_types():
    @helper
    def scaled(a, s):
        return a[0] * s

    @njit
    def call(a, b):
        return scaled(a, 0.5) + scaled(b, np.float32(2.0))

    a = np.array([3.0])
    b = np.array([1.0], np.float32)
    assert call(a, b) == 3.5
    assert set(scaled.signatures) == {(types.Array(types.float64, 1, "C"), types.float64),
                                      (types.Array(types.float32, 1, "C"), types.float32)}
