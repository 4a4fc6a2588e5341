"""Blender renders agree with core's camera; the generated body is skinned and moves."""

import numpy as np
import pytest

from sportsreg.core.camera import Camera


def _sphere(name, centre, radius):
    import bpy
    from sportsreg.sportsreg_addon import render
    v, loops, sizes = render._uv_sphere(np.asarray(centre, float), radius, rings=48, segments=96)
    ob = bpy.data.objects.new(name, render._new_mesh(name, v, loops, sizes))
    bpy.context.scene.collection.objects.link(ob)
    return ob


@pytest.mark.parametrize("cam", [
    Camera(35.0, 20.0, 80.0, (97.3, 141.7), (320, 240)),
    Camera(-120.0, -8.0, 55.5, (101.6, 120.2), (200, 260)),  # portrait, looking up
])
def test_blender_camera_renders_what_core_projects(cam, clean_scene):
    import cv2
    from sportsreg.sportsreg_addon import render
    centres = np.array([[0.0, 0.0, 0.0], [0.6, -0.3, 0.5], [-0.5, 0.4, -0.4]])
    radius = 0.18
    for k, c in enumerate(centres):
        _sphere(f"ball{k}", c, radius)
    render.make_camera(cam)
    mask = render.render_masks([1])[0]
    assert mask.shape == (cam.size[1], cam.size[0])
    n, labels = cv2.connectedComponents(mask.astype(np.uint8))
    assert n - 1 == len(centres)
    expected = cam.project(centres)
    area = np.pi * (radius * cam.scale) ** 2
    for k in range(1, n):
        ys, xs = np.nonzero(labels == k)
        got = np.array([xs.mean(), ys.mean()])
        j = np.argmin(np.linalg.norm(expected - got, axis=1))
        # well under a pixel: centroid of a ~15 px disc
        assert np.linalg.norm(got - expected[j]) < 0.1, (got, expected[j])
        assert len(xs) == pytest.approx(area, rel=0.02)  # the scale is right too


def test_body_is_skinned_to_every_moving_bone(clean_scene, mocap_dir):
    from sportsreg.sportsreg_addon import blender_io, render
    arm = blender_io.import_bvh(mocap_dir / "golf_cmu64_01.bvh", scale=0.05644)
    body = render.make_body(arm)
    me = body.data
    assert body.parent == arm and body.modifiers["armature"].object == arm
    groups = {g.index: g.name for g in body.vertex_groups}
    assert set(groups.values()) == set(blender_io.bone_names(arm))
    total = np.zeros(len(me.vertices))
    used = set()
    for v in me.vertices:  # test only: inspect the weights
        for g in v.groups:
            total[v.index] += g.weight
            used.add(groups[g.group])
    np.testing.assert_allclose(total, 1.0, atol=1e-6)
    for bone in ("Hips", "Spine1", "Head", "LeftForeArm", "RightUpLeg", "RightFoot"):
        assert bone in used
    # in the rest pose (arms out along X) the chest is wider than deep: a
    # torso, not a stick of tubes
    co = np.array([v.co[:] for v in me.vertices])
    z = arm.data.bones["Spine1"].head_local.z
    chest = co[(np.abs(co[:, 2] - z) < 0.03) & (np.abs(co[:, 0]) < 0.3)]
    width, depth = np.ptp(chest[:, 0]), np.ptp(chest[:, 1])
    assert width > 0.25 and width > 1.3 * depth


def test_body_follows_the_armature(clean_scene, mocap_dir):
    from sportsreg.sportsreg_addon import blender_io, render
    path = mocap_dir / "golf_cmu64_01.bvh"
    arm = blender_io.import_bvh(path, scale=0.05644)
    render.make_body(arm)
    from sportsreg.core.bvh import read_bvh
    pos = read_bvh(path, scale=0.05644).positions()
    cam = Camera(90.0, 0.0, 60.0, (0, 0), (160, 120)).looking_at(pos[:300].reshape(-1, 3).mean(0))
    render.make_camera(cam)
    frames = [1, 150, 250]
    masks = render.render_masks(frames)
    for k, f in enumerate(frames):
        uv = np.round(cam.project(pos[f - 1])).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < 160) & (uv[:, 1] >= 0) & (uv[:, 1] < 120)
        hit = masks[k][uv[ok, 1], uv[ok, 0]]
        assert hit.mean() > 0.9
    assert (masks[0] ^ masks[2]).sum() > 0.2 * masks[0].sum()  # the pose changed


def test_colour_pass_composites_over_the_clean_plate(clean_scene):
    from sportsreg.sportsreg_addon import render
    _sphere("ball", [0, 0, 0], 0.3)
    cam = Camera(0, 0, 100.0, (80, 60), (160, 120))
    render.make_camera(cam)
    bg = render.background_image((160, 120), rng=1)
    assert bg.shape == (120, 160, 3) and bg.std() > 10  # textured, not flat
    np.testing.assert_array_equal(bg, render.background_image((160, 120), rng=1))
    rgba = render.render_colour([1])
    img = render.composite(rgba, bg)[0]
    mask = render.render_masks([1])[0]
    assert np.array_equal(img[~mask & (rgba[0, ..., 3] == 0)], bg[~mask & (rgba[0, ..., 3] == 0)])
    assert np.abs(img[mask].astype(int) - bg[mask]).mean() > 20  # the body is visible
    # the colour pass's alpha agrees with the mask up to anti-aliased edges
    assert ((rgba[0, ..., 3] >= 128) ^ mask).sum() < 0.1 * mask.sum()


def test_capsules_fitted_to_the_armatures_mesh_match_blenders_render_of_it(clean_scene,
                                                                            mocap_dir):
    """Body Shape "Armature's Mesh": core's capsules, fitted to the mesh skinned to the
    reference, outline what Blender renders of that mesh better than the standard ones."""
    from sportsreg.core import silhouette as sil
    from sportsreg.sportsreg_addon import blender_io, body_model, operators, render
    arm = blender_io.import_bvh(mocap_dir / "golf_cmu64_01.bvh", scale=0.05644)
    standard = operators._body(arm, body_model.read_skeleton(arm))
    body, said = operators._shaped(arm, standard, "MESH")      # no mesh yet: said
    assert body is standard and "no mesh is skinned to" in said[0]
    render.make_body(arm)
    assert operators._shaped(arm, standard, "CAPSULES") == (standard, [])
    fitted, warnings = operators._shaped(arm, standard, "MESH")
    assert fitted.shape == f"mesh {arm.name}_body" and warnings == []
    frames = [1, 150, 250, 330]
    motion = body_model.read_motion(arm, frames=frames)
    cam = Camera(90.0, 5.0, 100.0, (0, 0), (320, 240)).looking_at(motion.root.mean(0))
    render.make_camera(cam)
    truth = render.render_masks(frames)
    iou = {}
    for name, body in (("standard", standard), ("fitted", fitted)):
        got = np.array([sil.posture_mask(body, r, p, cam)
                        for r, p in zip(motion.rotations, motion.root)])
        iou[name] = (got & truth).sum((1, 2)) / (got | truth).sum((1, 2))
    assert iou["fitted"].mean() > iou["standard"].mean() + 0.01, iou
    assert np.all(iou["fitted"] > iou["standard"]), iou


def test_the_body_of_an_armature_scaled_as_an_object_is_the_same_body(clean_scene, mocap_dir):
    """A skeleton in other units scaled to metres by its object (a CMU take imported at
    scale 1 and scaled by 0.05644, an FBX in centimetres at 0.01) gets the body, and so
    the fitted capsules, of the same skeleton imported in metres: the weights blend
    over metres in the world, not over a length in the armature's units."""
    import bpy
    from sportsreg.sportsreg_addon import blender_io, body_model, operators, render
    fitted = {}
    for name, scale, object_scale in (("metres", 0.05644, 1.0), ("object", 1.0, 0.05644)):
        arm = blender_io.import_bvh(mocap_dir / "golf_cmu64_01.bvh", scale=scale)
        arm.name = name
        arm.scale = (object_scale,) * 3
        bpy.context.view_layer.update()
        render.make_body(arm)
        standard = operators._body(arm, body_model.read_skeleton(arm))
        body, warnings = operators._shaped(arm, standard, "MESH")
        assert warnings == [] and body.shape == f"mesh {name}_body"
        fitted[name] = body.cap_radius
    np.testing.assert_allclose(fitted["object"], fitted["metres"], rtol=0.02)
