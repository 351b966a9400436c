"""Tests for numpynerf.nn.rows: rows moved as opaque items give the numbers of NumPy's
fancy indexing, to the bit, and touch no other row."""
import numpy as np
import pytest

from numpynerf.nn.rows import (
    add_to_rows,
    copy_rows,
    put_rows,
    row_items,
    row_parts,
    zero_rows,
)


@pytest.mark.parametrize("channels", [1, 3, 27])
def test_row_helpers_do_what_fancy_indexing_does_to_the_bit(channels):
    """copy_rows, add_to_rows and zero_rows move whole rows as opaque items (fast on short
    rows): the same numbers as dst[rows] = src[rows], dst[rows] += values and a[rows] = 0,
    and every other row untouched."""
    rng = np.random.default_rng(2)
    dst = rng.standard_normal((50, channels)).astype(np.float32)
    src = rng.standard_normal((50, channels)).astype(np.float32)
    rows = np.array([0, 3, 4, 17, 49])
    values = rng.standard_normal((5, 2 * channels)).astype(np.float32)[:, ::2]  # strided
    want = dst.copy()
    want[rows] += values
    got = dst.copy()
    add_to_rows(got, rows, values)
    np.testing.assert_array_equal(got, want)
    want[rows] = src[rows]
    copy_rows(got, src, rows)
    np.testing.assert_array_equal(got, want)
    want[rows] = 0
    zero_rows(got, rows)
    np.testing.assert_array_equal(got, want)
    assert np.count_nonzero(want[rows]) == 0 and np.count_nonzero(want) == 45 * channels


@pytest.mark.parametrize("C", [1, 2, 12])
def test_row_parts_gather_m_and_v_contiguous_and_write_back_only_those_rows(C):
    """SparseAdam's (n, 2 C + 1) block [m | v | t_v]: a gather of rows through row_parts is
    block[rows, :C], block[rows, C:2C], block[rows, 2C]; written back, only those rows
    change."""
    rng = np.random.default_rng(5)
    block = rng.standard_normal((40, 2 * C + 1)).astype(np.float32)
    before = block.copy()
    rows = np.array([1, 7, 8, 39])
    m_rows, v_rows, steps = row_parts(block, C)
    m = m_rows[rows].view(np.float32).reshape(-1, C)
    v = v_rows[rows].view(np.float32).reshape(-1, C)
    assert m.flags.c_contiguous and v.flags.c_contiguous
    np.testing.assert_array_equal(m, before[rows, :C])
    np.testing.assert_array_equal(v, before[rows, C:2 * C])
    np.testing.assert_array_equal(steps[rows], before[rows, 2 * C])
    m_rows[rows], v_rows[rows], steps[rows] = row_items(m + 1), row_items(v * 2), 9
    want = before.copy()
    want[rows, :C] += 1
    want[rows, C:2 * C] *= 2
    want[rows, 2 * C] = 9
    np.testing.assert_array_equal(block, want)


def test_put_rows_takes_strided_values_in_the_arrays_dtype():
    a = np.zeros((6, 3), np.float32)
    values = np.arange(12, dtype=np.float64).reshape(2, 6)[:, ::2]      # (2, 3) strided
    put_rows(a, np.array([4, 1]), values)
    np.testing.assert_array_equal(a[[4, 1]], values.astype(np.float32))
    assert np.count_nonzero(a[[0, 2, 3, 5]]) == 0
