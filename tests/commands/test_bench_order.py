"""`sportsreg bench order`: the clips it cuts from a case, and the order each performs."""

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
    keep, moved, order = clips["repeat 2"]
    assert keep.tolist() == list(range(20)) + list(range(10, 31))
    assert np.flatnonzero(moved).tolist() == list(range(20, 30))
    assert order == (0, 1, 1, 2)
    keep, moved, order = clips["skip 2"]
    assert keep.tolist() == list(range(10)) + list(range(20, 31))
    assert np.flatnonzero(moved).tolist() == list(range(10, 21))
    assert order == (0, 2)
    assert not clips["as is"][1].any() and clips["as is"][2] == (0, 1, 2)
    assert clips["skip 1"][2] == (1, 2) and clips["repeat 3"][2] == (0, 1, 2, 2)


def test_a_clip_cut_by_open_ends_performs_the_segments_its_true_C_covers():
    # the true C starts in segment 1 and ends in segment 2: segment 0 is not the clip's
    clips = bench_order.edits(np.arange(45, 111, 3.0), BOUNDS)
    assert clips["as is"][2] == (1, 2)
    assert "repeat 1" not in clips and clips["repeat 2"][2] == (1, 1, 2)


def test_a_bad_jump_weight_is_named_before_any_measuring(capsys, monkeypatch):
    monkeypatch.setattr(bench_order, "run_order", lambda args: pytest.fail("measured"))
    for bad in ("-1", "0", "inf"):
        assert cli.main(["bench", "order", "--jump-weight", bad]) == 1
        assert f"--jump-weight must be a finite number > 0, got {float(bad)}" in \
            capsys.readouterr().err
    assert cli.main(["bench", "order", "--max-jump", "0"]) == 1
    assert "--max-jump must be a whole number >= 1, got 0" in capsys.readouterr().err
    # the camera is estimated for the registrations only
    assert cli.main(["bench", "order", "--estimate-camera"]) == 1
    assert "bench order --estimate-camera fits the camera for the registrations of --register" \
        in capsys.readouterr().err
