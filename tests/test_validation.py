"""The package's shared type predicates: counts and numbers, never a ``bool``."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from torchrl_shac._validation import is_int, is_integral, is_real


@pytest.mark.parametrize(
    ("value", "int_", "integral", "real"),
    [
        (3, True, True, True),
        (True, False, False, False),  # bool is a subclass of int: excluded everywhere
        (np.int64(3), False, True, True),
        (3.0, False, False, True),
        (np.float32(0.5), False, False, True),
        (Fraction(1, 2), False, False, True),
        ("3", False, False, False),
        (None, False, False, False),
        (1 + 0j, False, False, False),
    ],
)
def test_predicates(value, int_, integral, real):
    assert (is_int(value), is_integral(value), is_real(value)) == (int_, integral, real)


def test_a_bool_count_is_refused_with_the_argument_named():
    from torchrl_shac.envs import make_env

    with pytest.raises(ValueError, match="num_envs must be a positive int, got True"):
        make_env("cartpole_swingup", num_envs=True)
