"""The validator helpers share one signature, (name, value, ...), and name the bad argument."""

from __future__ import annotations

import math

import numpy as np
import pytest

from iclap_torch.features.base import _as_tensor, _check_counts, positive_number
from iclap_torch.features.learned import _positive_int


def test_positive_number_takes_name_then_value():
    assert positive_number("x", 2) == 2.0
    assert positive_number("x", "2.5") == 2.5
    for bad in (0, -1, math.nan, math.inf, "a", None):
        with pytest.raises(ValueError, match=r"^radius: expected a positive number of mm"):
            positive_number("radius", bad, "a positive number of mm")


def test_positive_number_old_order_still_works_with_a_deprecation_warning():
    with pytest.warns(DeprecationWarning, match=r"\(name, value\)"):
        assert positive_number(3, "x") == 3.0
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="^x:"):
        positive_number(-3, "x")


def test_private_helpers_share_the_order():
    with pytest.raises(ValueError, match="^frames:"):
        _as_tensor("frames", np.array(["a"]))
    with pytest.raises(ValueError, match="^baseline: counts must be >= 0"):
        _check_counts("baseline", _as_tensor("baseline", np.array([[-1.0]])))
    with pytest.raises(ValueError, match="^channels:"):
        _positive_int("channels", 0)


def test_recognizer_helpers_share_the_order():
    from iclap_torch.recognizers.base import check_integer, check_positive

    assert check_integer("k", 3, 1) == 3
    assert check_positive("temperature", 2, "a finite number > 0") == 2.0
    assert check_positive("temperature", "auto", auto=True) == "auto"
    with pytest.raises(ValueError, match=r"^k: expected an integer >= 1, got 0"):
        check_integer("k", 0, 1)
    with pytest.raises(ValueError, match=r"^temperature: expected a finite number > 0, got -1"):
        check_positive("temperature", -1, "a finite number > 0")
