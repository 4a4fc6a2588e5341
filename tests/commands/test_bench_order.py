"""`sportsreg bench order`: the clips it cuts from a case, and the order their true C performs."""

import numpy as np
import pytest

from sportsreg import cli
from sportsreg.commands import bench_order

BOUNDS = np.array([0, 40, 80, 120])
C_TRUE = np.arange(31) * 4.0              # 31 video frames over 121 reference frames


def test_segments_start_where_the_true_C_crosses_the_boundaries():
    assert bench_order.segment_frames(C_TRUE, BOUNDS).tolist() == [0, 10, 20, 31]


def test_each_segment_is_played_twice_and_left_out():
    clips = bench_order.edits(C_TRUE, BOUNDS)
    assert sorted(clips) == ["as is", "repeat 1", "repeat 2", "repeat 3",
                             "skip 1", "skip 2", "skip 3"]
    keep, moved = clips["repeat 2"]
    assert keep.tolist() == list(range(20)) + list(range(10, 31))
    assert np.flatnonzero(moved).tolist() == list(range(20, 30))
    keep, moved = clips["skip 2"]
    assert keep.tolist() == list(range(10)) + list(range(20, 31))
    assert np.flatnonzero(moved).tolist() == list(range(10, 21))
    assert not clips["as is"][1].any()


@pytest.mark.parametrize("label, segments, skipped, repeated", [
    ("as is", (0, 1, 2), (), ()), ("repeat 2", (0, 1, 1, 2), (), (1,)),
    ("skip 2", (0, 2), (1,), ()), ("skip 1", (1, 2), (0,), ())])
def test_the_true_order_of_each_clip(label, segments, skipped, repeated):
    keep, _ = bench_order.edits(C_TRUE, BOUNDS)[label]
    order = bench_order.true_order(C_TRUE[keep], BOUNDS, 121)
    assert (order.segments, order.skipped, order.repeated) == (segments, skipped, repeated)


def test_a_bad_jump_weight_is_named_before_any_measuring(capsys, monkeypatch):
    monkeypatch.setattr(bench_order, "run_order", lambda args: pytest.fail("measured"))
    assert cli.main(["bench", "order", "--jump-weight", "-1"]) == 1
    assert "--jump-weight must be a number >= 0, got -1" in capsys.readouterr().err
