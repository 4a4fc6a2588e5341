"""The scalar checks every front end's parameters pass through."""

import numpy as np
import pytest

from sportsreg.core.checks import MAX_FPS, frame_rate, number
from sportsreg.core.errors import InputError


def test_frame_rate_takes_numbers_within_limits_only():
    assert frame_rate("fps", 30) == 30.0
    assert frame_rate("fps", np.float32(119.88)) == pytest.approx(119.88)
    assert frame_rate("fps", MAX_FPS) == MAX_FPS
    for bad, words in ((0, "must be > 0"), (-30, "must be > 0"), (float("nan"), "must be finite"),
                       (1e300, f"must be <= {MAX_FPS}"), (True, "must be a number")):
        with pytest.raises(InputError, match=f"fps {words}"):
            frame_rate("fps", bad)


def test_a_string_is_not_a_number_though_float_would_read_it():
    for bad in ("30", b"30"):
        with pytest.raises(InputError, match="x must be a number"):
            number("x", bad)
