"""Workbench silhouettes of the capsule body agree with core's rasteriser."""

import argparse
import json

import numpy as np
import pytest

from sportsreg.core.errors import InputError

from .conftest import REPO

SAMPLE = REPO / "data" / "sample" / "golf_cmu64_01.bvh"


def test_workbench_masks_match_core_masks(clean_scene):
    from sportsreg.sportsreg_addon import silhouette_check
    out = silhouette_check.compare(SAMPLE, frames=(1, 200, 300), azimuths=(0, 90),
                                   size=(160, 120))
    assert [v["azimuth"] for v in out["views"]] == [0.0, 90.0]
    assert all(sorted(v["iou"]) == [1, 200, 300] for v in out["views"])
    every = [i for v in out["views"] for i in v["iou"].values()]
    assert out["mean"] == pytest.approx(np.mean(every))
    assert out["min"] == min(every)
    # the body fills a good part of the image in every view (not a speck)
    assert all(a > 1000 for v in out["views"] for a in v["area_core"].values())
    assert out["mean"] >= 0.95, out
    assert out["min"] >= 0.9, out


def test_capsule_body_ends_follow_core(clean_scene):
    """Each half-capsule's bone keeps its end where core's forward kinematics puts it."""
    from sportsreg.core.body import Body
    from sportsreg.sportsreg_addon import blender_io, body_model
    arm = blender_io.import_bvh(SAMPLE, scale=0.05644)
    sk = body_model.read_skeleton(arm)
    body = Body.from_skeleton(sk)
    bones = body_model._end_bones(sk, body.cap_points)
    names = sk.names
    pairs = {(names[body.cap_points[c, 0, 0]], names[body.cap_points[c, 1, 0]]):
             (names[bones[c, 0]], names[bones[c, 1]]) for c in range(len(bones))}
    # within one bone: rigid with it
    assert pairs[("LeftArm", "LeftForeArm")] == ("LeftArm", "LeftArm")
    assert pairs[("Spine1", "Neck")] == ("Spine1", "Spine1")
    assert pairs[("Head", "Head")] == ("Head", "Head")  # Head to Head.tip
    # across joints: each end with the bone towards the other end
    assert pairs[("LeftArm", "RightArm")] == ("LeftShoulder", "RightShoulder")
    assert pairs[("Hips", "Spine")] == ("Hips", "LowerBack")
    assert pairs[("LeftUpLeg", "RightUpLeg")] == ("LHipJoint", "RHipJoint")
    # every end's point is rigid in its bone's frame over the motion
    motion = body_model.read_motion(arm, frames=range(1, 449, 40))
    g, x = motion.forward_kinematics()
    pts = body.points(g, x, body.cap_points)                 # (T, C, 2, 3)
    rel = np.einsum("tceab,tcea->tceb", g[:, bones], pts - x[:, bones])
    assert np.abs(rel - rel[:1]).max() < 1e-6


def test_run_prints_a_table_and_writes_json(clean_scene, tmp_path, capsys):
    from sportsreg.sportsreg_addon import silhouette_check
    parser = argparse.ArgumentParser()
    silhouette_check.add_arguments(parser)
    path = tmp_path / "workbench.json"
    args = parser.parse_args(["--bvh", str(SAMPLE), "--frames", "100", "--azimuths", "30",
                              "--size", "80", "60", "--json", str(path)])
    assert silhouette_check.run(args) == 0
    text = capsys.readouterr().out
    assert "Workbench vs core rasteriser, IoU per view: mean, min" in text
    data = json.loads(path.read_text())
    assert data["size"] == [80, 60] and data["views"][0]["azimuth"] == 30.0
    assert 0.0 < data["min"] <= data["mean"] <= 1.0


def test_compare_bad_input(clean_scene):
    from sportsreg.sportsreg_addon import silhouette_check
    with pytest.raises(InputError, match="outside"):
        silhouette_check.compare(SAMPLE, frames=(0, 5000))
    with pytest.raises(ValueError, match="at least one"):
        silhouette_check.compare(SAMPLE, frames=())
