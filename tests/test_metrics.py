"""The one relative-error definition, against values computed by hand."""

import numpy as np

from phongfit.metrics import relative_error, relative_size


def test_relative_error_by_hand():
    # |1.1 - 1| / 1 = 0.1; |-3 - (-2)| / 2 = 0.5; |0.25 - 0| with no floor: absolute 0.25
    np.testing.assert_allclose(relative_error([1.1, -3.0, 0.25], [1.0, -2.0, 0.0]),
                               [0.1, 0.5, 0.25], rtol=1e-12)


def test_floor_replaces_small_truths_only():
    # truth 0.001 < floor 0.01: |0.003 - 0.001| / 0.01 = 0.2; truth 4 > floor: |5 - 4| / 4
    np.testing.assert_allclose(relative_error([0.003, 5.0], [0.001, 4.0], floor=0.01),
                               [0.2, 0.25], rtol=1e-12)
    assert float(relative_error(0.5, 0.0, floor=0.1)) == 5.0


def test_broadcasts_and_relative_size():
    xs = np.array([[2.0, 1.0], [0.0, 3.0]])
    np.testing.assert_allclose(relative_error(xs, [1.0, 2.0]), [[1.0, 0.5], [1.0, 0.5]])
    assert float(relative_size(-0.3, 0.6)) == 0.5
    assert float(relative_size(0.3, 0.0)) == 0.3  # no floor, zero truth: the amount itself
