"""phongfit.validate.number: the one "finite number or InputError" check."""

import math

import numpy as np
import pytest

from phongfit.errors import InputError
from phongfit.validate import number


def test_accepts_numbers_and_returns_floats_or_ints():
    assert number(2, "a") == 2.0 and isinstance(number(2, "a"), float)
    assert number(np.float32(0.5), "a") == 0.5
    assert number(3, "a", integer=True) == 3 and isinstance(number(3.0, "a", integer=True), int)
    assert number(" 0.25 ", "a", parse=True) == 0.25
    assert number(0.0, "a", lo=0.0) == 0.0


@pytest.mark.parametrize(("value", "kw", "message"), [
    (True, {}, "a: expected a number, got True"),
    ("1", {}, "a: expected a number, got '1'"),
    ("x", {"parse": True}, "a: expected a number, got 'x'"),
    ([1], {}, "a: expected a number"),
    (math.nan, {}, "a: expected a finite number, got nan"),
    (10 ** 400, {}, "a: expected a finite number"),
    ("inf", {"parse": True}, "a: expected a finite number"),
    (2.5, {"integer": True}, "a: expected a whole number, got 2.5"),
    (2e13, {"max_magnitude": 1e12}, "a: magnitude must be at most 1e+12"),
    (-1, {"lo": 0.0}, "a: must be >= 0, got -1"),
    (0.0, {"lo": 0.0, "open_lo": True}, "a: must be > 0, got 0.0"),
    (1.0, {"lo": 0.0, "hi": 1.0, "open_hi": True}, "a: must be in [0, 1), got 1.0"),
    (5, {"hi": 4}, "a: must be <= 4, got 5"),
])
def test_refuses_with_one_line_naming_the_value(value, kw, message):
    with pytest.raises(InputError) as e:
        number(value, "a", **kw)
    assert str(e.value).startswith(message) and "\n" not in str(e.value)
