"""Core's BVH reader + forward kinematics agree with Blender's own importer."""

import numpy as np
import pytest

from sportsreg.core.bvh import read_bvh

TOL = 1e-4  # metres


def _scale(name):
    # CMU units -> metres; the retargeted 59-joint file is in centimetres
    return 0.01 if "retarget58" in name else 0.05644


def test_there_is_data_to_compare(mocap_dir):
    assert len(list(mocap_dir.glob("*.bvh"))) >= 1


def test_core_positions_match_blender(bvh_name, mocap_dir, clean_scene):
    from sportsreg.sportsreg_addon import blender_io
    name = bvh_name
    path = mocap_dir / name
    if not path.is_file():
        pytest.skip(f"{path} is missing")
    motion = read_bvh(path, scale=_scale(name))
    sk = motion.skeleton
    arm = blender_io.import_bvh(path, scale=_scale(name))
    assert sorted(blender_io.bone_names(arm)) == sorted(sk.names)
    assert clean_scene.render.fps / clean_scene.render.fps_base == pytest.approx(motion.fps)

    tip_names = [n for n, t in zip(sk.names, sk.tips) if not np.isnan(t[0])]
    frames = np.arange(motion.n_frames) + 1  # the importer's frame_start
    points = blender_io.joint_positions(arm, list(sk.names) + [n + ".tip" for n in tip_names],
                                        frames)
    heads, tails = points[:, :sk.n_joints], points[:, sk.n_joints:]

    g, pos = motion.forward_kinematics()
    err = np.linalg.norm(heads - pos, axis=-1)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() < TOL, (f"{name}: joint {sk.names[worst[1]]} frame {worst[0]} off "
                             f"by {err.max():.2e} m")
    tips = sk.tip_positions(g, pos)[:, [sk.names.index(n) for n in tip_names]]
    assert np.linalg.norm(tails - tips, axis=-1).max() < TOL
    # the comparison is not vacuous: the motion moves
    assert np.ptp(pos, axis=0).max() > 0.1


def test_unknown_bone_is_named(clean_scene, mocap_dir):
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import blender_io
    arm = blender_io.import_bvh(mocap_dir / "golf_cmu64_01.bvh", scale=0.05644)
    with pytest.raises(InputError, match="'Elbow'"):
        blender_io.joint_positions(arm, ["Hips", "Elbow.tip"], [1])
    with pytest.raises(InputError, match="no such BVH"):
        blender_io.import_bvh(mocap_dir / "missing.bvh")


def test_a_bvh_blenders_importer_rejects_is_named_and_leaves_nothing(clean_scene, mocap_dir,
                                                                     tmp_path):
    """A file cut off mid-motion: Blender's importer raises (it had reached the user as
    a traceback); the message names the file, and no object is left behind."""
    import bpy
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import blender_io
    text = (mocap_dir / "golf_cmu64_01.bvh").read_text()
    cut = tmp_path / "cut.bvh"
    cut.write_text(text[:text.index("MOTION")] + "MOTION\nFrames: 3\nFrame Time: 0.0083\n1 2\n")
    objects = set(bpy.data.objects)
    with pytest.raises(InputError, match=r"cut\.bvh: Blender's BVH importer cannot read it"):
        blender_io.import_bvh(cut, scale=0.05644)
    assert set(bpy.data.objects) == objects
