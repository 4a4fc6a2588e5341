"""core.criteria: domain criteria (paper §10) and the parts' tilt from the up."""

import json

import numpy as np
import pytest

from sportsreg.core import criteria as cr
from sportsreg.core import rotations as rot
from sportsreg.core.body import Body, load_part_map, part_maps
from sportsreg.core.bvh import read_bvh
from sportsreg.core.errors import InputError

from mocap import SAMPLE  # tests/core/mocap.py

PARTS = ("pelvis", "torso", "left_shank", "right_shank")


def _criteria(**data):
    return cr.criteria_from_dict({"schema": cr.SCHEMA, **data}, PARTS, source="c.json")


@pytest.fixture(scope="module")
def body_and_rest():
    m = read_bvh(SAMPLE, scale=0.05644)
    body = Body.from_skeleton(m.skeleton)
    g, x = m.forward_kinematics()
    return body, body.part_frames(g, x)[0][0]          # (P, 3, 3) at the take's first frame


def test_tilt_is_the_axis_from_the_up(body_and_rest):
    body, parts = body_and_rest
    names = list(body.names)
    tilt = body.tilt_deg(parts)
    # a golfer at address: the torso leans forward, the shanks point down
    assert 10 < tilt[names.index("torso")] < 60
    assert tilt[names.index("left_shank")] > 150 and tilt[names.index("right_shank")] > 150
    # a turn about the vertical changes no tilt; half a turn about a level axis
    # puts each part's axis at 180 degrees less its tilt
    yaw = rot.axis_angle_to_matrix(np.array([0.0, 0.0, 1.3]))
    np.testing.assert_allclose(body.tilt_deg(yaw @ parts), tilt, atol=1e-9)
    flip = rot.axis_angle_to_matrix(np.array([np.pi, 0.0, 0.0]))
    np.testing.assert_allclose(body.tilt_deg(flip @ parts), 180.0 - tilt, atol=1e-6)


def test_errors_count_beyond_tolerance_weighted():
    c = _criteria(parts={"torso": {"weight": 3}, "left_shank": {"tolerance_deg": 20},
                         "right_shank": {"weight": 0}})
    err = np.array([[5.0, 5.0, 25.0, 90.0],
                    [0.0, 2.0, 15.0, 90.0]])
    found = cr.domain_errors(c, err, np.zeros_like(err))
    np.testing.assert_allclose(found.excess_deg, [[5, 5, 5, 90], [0, 2, 0, 90]])
    # weights 1, 3, 1, 0: the right shank's 90 degrees do not count
    np.testing.assert_allclose(found.total_deg, [(5 + 15 + 5) / 5, 6 / 5])


def test_a_tilt_rule_counts_how_far_outside_its_range():
    c = _criteria(default={"weight": 0},
                  tilt=[{"part": "torso", "range_deg": [0, 10], "weight": 2},
                        {"part": "left_shank", "range_deg": [160, 180]}])
    tilt = np.array([[0.0, 5.0, 170.0, 0.0],
                     [0.0, 25.0, 150.0, 0.0]])
    found = cr.domain_errors(c, np.full_like(tilt, 50.0), tilt)
    np.testing.assert_allclose(found.tilt_deg, [[5, 170], [25, 150]])
    np.testing.assert_allclose(found.violation_deg, [[0, 0], [15, 10]])
    # only the rules weigh: (2 * 15 + 1 * 10) / 3
    np.testing.assert_allclose(found.total_deg, [0.0, 40.0 / 3])


def test_an_unknown_error_counts_only_where_it_weighs():
    err = np.array([[1.0, np.nan, 1.0, 1.0]])
    assert np.isnan(cr.domain_errors(_criteria(), err, np.zeros_like(err)).total_deg[0])
    c = _criteria(parts={"torso": {"weight": 0}})
    assert cr.domain_errors(c, err, np.zeros_like(err)).total_deg[0] == pytest.approx(1.0)
    # so with a tilt rule of weight 0 on a part whose tilt is not known
    tilt = np.array([[0.0, np.nan, 0.0, 0.0]])
    c = _criteria(tilt=[{"part": "torso", "range_deg": [0, 10], "weight": 0}])
    found = cr.domain_errors(c, np.ones_like(tilt), tilt)
    assert found.total_deg[0] == pytest.approx(1.0) and np.isnan(found.violation_deg[0, 0])


@pytest.mark.parametrize("data, words", [
    ({"schema": "other/1"}, "not a sportsreg.criteria/1 file"),
    ({"weights": {}}, "unknown key 'weights'"),
    ({"parts": {"tail": {"weight": 2}}}, "parts.tail: no part 'tail'"),
    ({"parts": {"torso": {"weight": -1}}}, "parts.torso.weight must be a number in [0, 1e+06]"),
    ({"parts": {"torso": {"weight": 1e308}}}, "parts.torso.weight must be a number in"),
    ({"default": {"weight": 10 ** 400}}, "default.weight must be a number in"),
    ({"parts": {"torso": {"weight": "2"}}}, "parts.torso.weight must be a number"),
    ({"parts": {"torso": {"tolerance_deg": "big"}}}, "parts.torso.tolerance_deg"),
    ({"parts": {"torso": {"tolerence_deg": 3}}}, "parts.torso has unknown key"),
    ({"parts": ["torso"]}, "parts must be an object"),
    ({"default": {"weight": float("nan")}}, "default.weight must be a number"),
    ({"tilt": [{"part": "torso"}]}, "tilt[0] has no 'range_deg'"),
    ({"tilt": [{"part": "torso", "range_deg": [20, 10]}]}, "low <= high"),
    ({"tilt": [{"part": "torso", "range_deg": [0, 200]}]}, "in [0, 180]"),
    ({"tilt": [{"part": "neck", "range_deg": [0, 10]}]}, "tilt[0]: no part 'neck'"),
    ({"tilt": [{"part": ["torso"], "range_deg": [0, 10]}]}, "tilt[0]: no part ['torso']"),
    ({"tilt": [{"part": "torso", "range_deg": [0, "ten"]}]}, "tilt[0].range_deg must be a"),
    ({"tilt": [{"part": "torso", "range_deg": [0, 10]}, {"part": "torso", "range_deg": [0, 5]}]},
     "tilt[1]: a second tilt rule for part 'torso'"),
    ({"name": ""}, "name must be a non-empty string"),
    ({"name": 3}, "name must be a non-empty string"),
    ({"description": ["x"]}, "description must be a string"),
    ({"default": {"weight": 0}}, "every weight is 0"),
])
def test_bad_criteria_are_named(tmp_path, data, words):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"schema": cr.SCHEMA, **data}))
    with pytest.raises(InputError, match="mine.json") as e:
        cr.load_criteria(path, PARTS)
    assert words in str(e.value)


def test_unreadable_criteria_are_named(tmp_path):
    (tmp_path / "twice.json").write_text('{"schema": "sportsreg.criteria/1", "parts": '
                                         '{"torso": {"weight": 2}, "torso": {"weight": 0}}}')
    with pytest.raises(InputError, match="twice.json.*'torso' is there twice"):
        cr.load_criteria(tmp_path / "twice.json", PARTS)
    (tmp_path / "latin.json").write_bytes('{"schema": "sportsreg.criteria/1", "name": "Übung"}'
                                          .encode("latin-1"))
    with pytest.raises(InputError, match="latin.json.*not UTF-8"):
        cr.load_criteria(tmp_path / "latin.json", PARTS)
    (tmp_path / "bom.json").write_bytes(b"\xef\xbb\xbf" + b'{"schema": "sportsreg.criteria/1"}')
    assert cr.load_criteria(tmp_path / "bom.json", PARTS).name == "bom"
    with pytest.raises(InputError, match="cannot read criteria"):
        cr.load_criteria(tmp_path, PARTS)                    # a folder
    with pytest.raises(InputError, match="no such criteria file.*taichi"):
        cr.load_criteria(tmp_path / "missing.json", PARTS)
    (tmp_path / "bad.json").write_text("{\"schema\": ")
    with pytest.raises(InputError, match="bad.json.*not valid JSON"):
        cr.load_criteria(tmp_path / "bad.json", PARTS)


def test_the_bundled_criteria_fit_every_bundled_part_map():
    assert "taichi" in cr.criteria_files()
    for path in part_maps():
        names = [p["name"] for p in load_part_map(path)["parts"]]
        c = cr.load_criteria("taichi", names)
        assert c.parts == tuple(names)
        assert c.weight[names.index("torso")] == 3
        assert c.tolerance_deg[names.index("left_shank")] == 20
        assert [c.parts[p] for p in c.tilt_part] == ["torso"]
