"""``Estimate``: the controller's input is checked for its shape where it is made."""

import numpy as np
import pytest

from magnus_mpc.estimation.base import Estimate


@pytest.mark.parametrize("x,wind,needles", [
    # the review's case: MPCController.step failed in its guard ("not enough values")
    (np.array([1.0, 2.0]), np.array([10.0, 0.0]),
     ("Estimate.x must be 4 values [x, z, vx, vz] (m, m, m/s, m/s)", "shape (2,)")),
    (np.zeros((4, 1)), np.array([10.0, 0.0]), ("Estimate.x must be 4 values", "shape (4, 1)")),
    (np.zeros(4), np.array([10.0]), ("Estimate.wind must be 2 values [v_wx, v_wz] (m/s)",
                                     "shape (1,)")),
    (np.zeros(4), 10.0, ("Estimate.wind must be 2 values", "shape ()")),
    (None, np.zeros(2), ("Estimate.x must be 4 values", "got None")),
])
def test_an_estimate_of_the_wrong_shape_is_an_error_naming_the_field(x, wind, needles):
    with pytest.raises(ValueError) as exc:
        Estimate(0.0, x, wind)
    for needle in needles:
        assert needle in str(exc.value)


def test_sequences_of_the_right_length_are_kept_as_given():
    e = Estimate(0.0, [40.0, 40.0, 0.0, 0.0], (10.0, 0.0))
    assert e.x == [40.0, 40.0, 0.0, 0.0] and e.wind == (10.0, 0.0)

