"""Tests of sportsreg.core.segment on synthetic scenes with a known body mask.

The scene: a textured wall and a tiled floor, a stick figure with a red shirt,
blue trousers and skin-coloured head and hands, swinging its arms, a soft
cast shadow (half the light) on the floor from its feet, a global lighting
flicker of ±10 % and sensor noise. It is drawn at twice the size and
averaged down, so edges are mixed pixels; the true mask is coverage ≥ 0.5.
"""

import warnings

import cv2
import numpy as np
import pytest

from sportsreg.core import segment as seg
from sportsreg.core.errors import InputError, SportsRegError, SportsRegWarning
from sportsreg.core.segment import (FrameStatus, SegmentParams, align_plate, clean_mask,
                                    difference, estimate_background, frame_status, mask_iou,
                                    person_frames, plate_offset, segment, segment_with_plate)
from sportsreg.core.video import open_video, write_video

W, H, SS = 320, 240, 2
FLOOR = 0.62                                   # the floor starts at this height fraction
COLOURS = {"trousers": (40, 50, 110), "shirt": (200, 40, 50), "skin": (225, 180, 150)}


def _background(rng):
    h, w = H * SS, W * SS
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.empty((h, w, 3), np.float32)
    img[..., 0] = 150 + 40 * x / w
    img[..., 1] = 160 - 30 * y / h
    img[..., 2] = 120 + 30 * np.sin(x / 37.0)
    tile = ((x // 40 + y // 24) % 2)[..., None]
    floor = np.array([170, 150, 110], np.float32) * (0.9 + 0.12 * tile)
    img = np.where((y >= FLOOR * h)[..., None], floor, img)
    img += 60 * cv2.GaussianBlur(rng.normal(0, 1, (h, w, 3)).astype(np.float32), (0, 0), 6)
    img += 10 * cv2.GaussianBlur(rng.normal(0, 1, (h, w, 3)).astype(np.float32), (0, 0), 1.2)
    return np.clip(img, 0, 255)


def _figure(cx, arm_angle, lean):
    """Supersampled coverage (h, w) float32 per colour, and the hip position."""
    s = SS
    hip = np.array([cx, 150.0]) * s
    neck = hip + np.array([lean * 40, -62.0]) * s
    layers = {k: np.zeros((H * s, W * s), np.uint8) for k in COLOURS}

    def line(layer, a, b, width):
        cv2.line(layers[layer], tuple(np.int32(a)), tuple(np.int32(b)), 255, int(width * s))

    line("shirt", hip, neck, 30)
    for dx in (-12, 12):
        line("trousers", hip + [dx * s * 0.6, 0], hip + np.array([dx * 1.4, 68.0]) * s, 13)
    shoulder = neck + np.array([0, 8.0]) * s
    for sign in (-1, 1):
        a = np.radians(arm_angle + sign * 12)
        u = np.array([np.sin(a), np.cos(a)])
        elbow, hand = shoulder + u * 30 * s, shoulder + u * 56 * s
        line("shirt", shoulder, elbow, 11)
        line("shirt", elbow, hand, 9)
        cv2.circle(layers["skin"], tuple(np.int32(hand)), 6 * s, 255, -1)
    cv2.circle(layers["skin"], tuple(np.int32(neck + [0, -14 * s])), 12 * s, 255, -1)
    return {k: v.astype(np.float32) / 255 for k, v in layers.items()}, hip


def _shadow(cover, hip):
    """The body flattened onto the floor behind the feet, soft-edged."""
    feet = hip[1] + 68 * SS
    m = np.float32([[1, -0.9, 0.9 * feet], [0, 0.3, 0.7 * feet]])
    sh = cv2.GaussianBlur(cv2.warpAffine(cover, m, cover.shape[::-1]), (0, 0), 2.0 * SS)
    sh[: int(FLOOR * sh.shape[0])] = 0
    return np.clip(sh, 0, 1)


def _render(bg, cx, arm, lean, gain, rng, person=True):
    img = bg.copy()
    cover = shade = np.zeros(bg.shape[:2], np.float32)
    if person:
        layers, hip = _figure(cx, arm, lean)
        cover = np.max(np.stack(list(layers.values())), axis=0)
        shade = _shadow(cover, hip)
        img *= (1 - 0.5 * shade)[..., None]
        for k, a in layers.items():
            img = img * (1 - a[..., None]) + np.float32(COLOURS[k]) * a[..., None]
    small = cv2.resize(img * gain, (W, H), interpolation=cv2.INTER_AREA)
    frame = np.clip(small + rng.normal(0, 2.0, small.shape), 0, 255).round().astype(np.uint8)
    body = cv2.resize(cover, (W, H), interpolation=cv2.INTER_AREA) >= 0.5
    shadow = (cv2.resize(shade, (W, H), interpolation=cv2.INTER_AREA) >= 0.25) & ~body
    return frame, body, shadow


def make_clip(n=12, seed=0, *, move=0.0, person=True, flicker=0.1):
    """(frames (n, H, W, 3) uint8, plate (H, W, 3) uint8, body masks, shadow masks)."""
    rng = np.random.default_rng(seed)
    bg = _background(rng)
    small = cv2.resize(bg, (W, H), interpolation=cv2.INTER_AREA)
    plate = np.clip(small + rng.normal(0, 2.0, small.shape), 0, 255).round().astype(np.uint8)
    out = []
    for t in range(n):
        u = t / max(1, n - 1)
        out.append(_render(bg, 120 + move * (u - 0.5), 160 * np.sin(np.pi * u) - 20,
                           0.2 * np.sin(3 * u), 1 + flicker * np.sin(2.3 * t), rng, person))
    frames, bodies, shadows = (np.stack(x) for x in zip(*out))
    return frames, plate, bodies, shadows


@pytest.fixture(scope="module")
def scene():
    return make_clip(12, seed=0)


def _shadow_fraction(masks, shadows):
    return (masks & shadows).sum() / shadows.sum()


# -- the scene is what it claims to be ---------------------------------------------
def test_scene_has_a_real_shadow_and_flicker(scene):
    frames, plate, bodies, shadows = scene
    assert shadows.sum(axis=(1, 2)).min() > 500                 # a big shadow every frame
    naive = np.abs(frames.astype(int) - plate).max(axis=3) > 30  # plain RGB difference
    assert naive[shadows].mean() > 0.8                           # ...would call it body
    assert np.ptp(frames[:, :20, :20].mean(axis=(1, 2, 3))) > 20  # the light flickers


# -- (b) with a plate ------------------------------------------------------------------
def test_with_plate_matches_truth_and_ignores_shadow(scene):
    frames, plate, bodies, shadows = scene
    masks = segment_with_plate(frames, plate)
    iou = mask_iou(masks, bodies)
    assert iou.shape == (len(frames),)
    assert iou.mean() >= 0.95 and iou.min() >= 0.93
    assert _shadow_fraction(masks, shadows) < 0.01


def _moved(img, dx, dy):
    return cv2.warpAffine(img, np.float32([[1, 0, dx], [0, 1, dy]]), img.shape[1::-1],
                          borderMode=cv2.BORDER_REFLECT)


def _busy(scene):
    """The scene's figure before a busy wall (its own is too smooth for a camera's
    move to matter, or to be sure of) -> frames, plate, bodies."""
    frames, _, bodies, _ = scene
    rng = np.random.default_rng(2)
    wall = cv2.GaussianBlur(rng.normal(0, 1, (H, W, 3)).astype(np.float32), (0, 0), 1.5)
    plate = np.clip(128 + 300 * wall, 0, 255).astype(np.uint8)
    return np.where(bodies[..., None], frames, plate), plate, bodies


def test_a_plate_from_before_the_camera_was_bumped_is_moved_onto_the_frames(scene):
    frames, plate, bodies = _busy(scene)
    bumped = _moved(plate, -7, 4)          # the frames are this plate moved by (+7, -4)
    assert mask_iou(segment_with_plate(frames, bumped), bodies).mean() < 0.6
    dx, dy, offsets, picked = plate_offset(frames, bumped)
    assert dx == pytest.approx(7, abs=0.3) and dy == pytest.approx(-4, abs=0.3)
    assert offsets.shape == (len(picked), 2) and not np.isnan(offsets).any()
    with pytest.warns(SportsRegWarning, match=r"the clip's frames are the background plate "
                                              r"moved by \(\+7\.\d, -4\.\d\) px \(x right"):
        found = segment(frames, plate=bumped)
    iou = mask_iou(found.masks, bodies)
    assert iou.mean() >= 0.95 and iou.min() >= 0.93
    np.testing.assert_allclose(found.background[10:-10, 10:-10].astype(float),
                               plate[10:-10, 10:-10], atol=12)     # the plate, back in place


class _Shrunk(np.ndarray):
    """Frames as a reader that shrank them by `scale` gives them."""
    scale = 0.5


def test_a_moved_plate_is_said_in_the_videos_own_pixels_when_the_frames_are_shrunk(scene):
    """The camera options are in the video's own pixels; the warning was in the
    working frames' (a (+25, -3) px bump read (-17.1, +2.0) at --work-size 160)."""
    frames, plate, _ = _busy(scene)
    bumped = _moved(plate, -7, 4)
    with pytest.warns(SportsRegWarning, match=r"moved by \(\+1[34]\.\d, -8\.\d\) px of the "
                                              r"video's own \(x right"):
        align_plate(frames.view(_Shrunk), bumped)


def test_a_plate_in_place_or_of_another_scene_is_left_as_it_is(scene):
    frames, plate, _ = _busy(scene)
    noise = np.random.default_rng(1).integers(0, 256, plate.shape, dtype=np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert align_plate(frames, plate) is plate
        nearly = _moved(plate, 0.4, -0.3)          # within a pixel: left alone
        assert align_plate(frames, nearly) is nearly
        assert align_plate(frames, noise) is noise
        mirrored = plate[:, ::-1].copy()            # a wall much like it, not it
        assert align_plate(frames, mirrored) is mirrored
    assert np.isnan(plate_offset(frames, noise)[2]).all()   # no frame matches it


def test_a_camera_that_moves_during_the_clip_is_named_with_its_frames(scene):
    frames, plate, _ = _busy(scene)
    moving = frames.copy()
    moving[8:] = [_moved(f, 5, 0) for f in frames[8:]]
    # the frames looked at: 0 1 3 4 6 7 8 10 11; those from 8 on stand apart
    with pytest.warns(SportsRegWarning, match=r"clip\.avi: the camera moves during the clip: "
                                              r"frames 8, 10, 11 are offset"):
        assert align_plate(moving, plate, source="clip.avi") is plate


def test_with_plate_without_grabcut(scene):
    frames, plate, bodies, shadows = scene
    masks = segment_with_plate(frames, plate, grabcut=False)
    assert mask_iou(masks, bodies).mean() >= 0.92
    assert _shadow_fraction(masks, shadows) < 0.02


def test_progress_and_plain_iterables(scene):
    frames, plate, bodies, _ = scene
    calls = []
    masks = segment_with_plate(frames[:3], plate, grabcut=False,
                               progress=lambda done, total: calls.append((done, total)))
    assert calls == [(1, 3), (2, 3), (3, 3)]
    calls.clear()
    again = segment_with_plate((f for f in frames[:3]), plate, grabcut=False,
                               progress=lambda done, total: calls.append((done, total)))
    assert calls == [(1, None), (2, None), (3, None)]
    assert np.array_equal(masks, again)


@pytest.fixture(scope="module")
def pool():
    # a pool of its own: the pipeline's worker_pool gives none once bpy is loaded
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as p:
        yield p


def test_worker_processes_give_the_same_masks_in_order(scene, pool):
    frames, plate, bodies, _ = scene
    alone = segment_with_plate(frames, plate)
    calls = []
    # streamed: 12 frames are more than one unit of work, read ahead
    shared = segment_with_plate((f for f in frames), plate, pool=pool,
                                progress=lambda done, total: calls.append(done))
    np.testing.assert_array_equal(shared, alone)
    assert calls == list(range(1, len(frames) + 1))
    # without a plate too (the background from the clip, then the same frames)
    np.testing.assert_array_equal(segment(frames, pool=pool).masks, segment(frames).masks)
    # a bad frame is still named, with the frames before it in the workers
    bad = list(frames[:10]) + [frames[0][:, :-2]]
    with pytest.raises(InputError, match="frame 10: size"):
        segment_with_plate(bad, plate, pool=pool)


class _BrokenPool:
    def submit(self, *args):
        from concurrent.futures.process import BrokenProcessPool
        raise BrokenProcessPool("no")


def test_frames_are_segmented_here_when_the_workers_cannot_start(scene):
    from sportsreg.core.errors import SportsRegWarning
    frames, plate, _, _ = scene
    with pytest.warns(SportsRegWarning, match="could not start"):
        masks = segment_with_plate(frames[:3], plate, grabcut=False, pool=_BrokenPool())
    np.testing.assert_array_equal(masks, segment_with_plate(frames[:3], plate, grabcut=False))


def test_shadow_tolerance_is_what_keeps_the_shadow_out(scene):
    frames, plate, bodies, shadows = scene
    strict = SegmentParams(shadow_min=0.9, grabcut_iterations=0)   # no room for shadows
    masks = segment_with_plate(frames[:3], plate, params=strict)
    assert _shadow_fraction(masks, shadows[:3]) > 0.3


@pytest.mark.parametrize("fourcc, bar", [("FFV1", 0.95), ("MJPG", 0.93)])
def test_streamed_from_a_video_file(tmp_path, scene, fourcc, bar):
    """Through a file: lossless (FFV1) must meet the plate bar; Motion-JPEG nearly."""
    frames, plate, bodies, shadows = scene
    path = tmp_path / "take.avi"
    write_video(path, list(frames) + [plate], 25, fourcc=fourcc)
    decoded_plate = next(iter(open_video(path, start=len(frames))))
    reader = open_video(path, stop=len(frames))
    masks = segment_with_plate(reader, decoded_plate)
    assert mask_iou(masks, bodies).mean() >= bar
    assert _shadow_fraction(masks, shadows) < 0.02


# -- texture: a cast shadow keeps the plate's, a body hides it -------------------------
WALL = np.array([205, 188, 160], np.float32)


def textured_shadow_scene(seed=0, *, shadow_blur=3.0, textured=True, shape=(180, 240)):
    """A beige wall with fine texture (stripes and grain), a figure of the wall's own
    hue at half its brightness, smoothly shaded, and a cast shadow at its feet
    that darkens the wall to 0.6 of its light (soft-edged by ``shadow_blur``).

    Returns (frame, plate, body, shadow, factor): uint8 RGB images, bool masks
    (the shadow where it is at least half as deep, outside the body) and the
    shadow's brightness factor (H, W).
    """
    rng = np.random.default_rng(seed)
    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    grain = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 0.8)
    tex = 1 + 0.12 * np.sin(2 * np.pi * x / 5 + 0.8 * np.sin(y / 9)) + 0.23 * grain
    wall = WALL * (tex if textured else np.ones_like(tex))[..., None]
    body = np.zeros((h, w), np.uint8)
    cv2.ellipse(body, (100, 70), (14, 30), 0, 0, 360, 1, -1)
    cv2.circle(body, (100, 30), 10, 1, -1)
    cv2.line(body, (94, 95), (86, 150), 1, 9)
    cv2.line(body, (106, 95), (114, 150), 1, 9)
    body = body.astype(bool)
    cast = np.zeros((h, w), np.float32)
    cv2.ellipse(cast, (160, 150), (55, 14), -10, 0, 360, 1, -1)
    cv2.ellipse(cast, (130, 125), (12, 30), 50, 0, 360, 1, -1)
    if shadow_blur > 0:
        cast = cv2.GaussianBlur(cast, (0, 0), shadow_blur)
    factor = 1 - 0.4 * cast
    img = wall * factor[..., None]
    figure = 0.5 * WALL * (1 + 0.06 * (x - 100) / 14)[..., None]    # lit from the right
    img = np.where(body[..., None], figure, img)

    def camera(a):
        return np.clip(a + rng.normal(0, 2.0, a.shape), 0, 255).round().astype(np.uint8)

    return camera(img), camera(wall), body, (cast > 0.5) & ~body, factor


def test_textured_scene_is_what_it_claims():
    frame, plate, body, shadow, factor = textured_shadow_scene()
    assert shadow.sum() > 2500 and body.sum() > 2500
    assert 0.55 < factor[shadow].mean() < 0.7                     # a real, deep shadow
    assert np.ptp(plate[..., 1][~body & ~shadow]) > 100           # a textured wall
    ratio = frame.astype(float).sum(axis=2) / (plate.astype(float).sum(axis=2) + 1)
    assert 0.4 < np.median(ratio[body]) < 0.7                     # darker, inside the shadow range
    # colour alone does not see the body: with the texture check off it is all "shadow"
    d = difference(frame, plate, params=SegmentParams(texture_scale=0))
    assert np.percentile(d[body], 90) < SegmentParams().floor


@pytest.mark.parametrize("seed, shadow_blur", [(0, 3.0), (1, 3.0), (2, 0.5), (3, 0.0)])
def test_darker_body_of_the_plates_hue_is_found_its_cast_shadow_is_not(seed, shadow_blur):
    """The shadow keeps the wall's texture, soft-edged or hard; the figure hides it."""
    frame, plate, body, shadow, _ = textured_shadow_scene(seed, shadow_blur=shadow_blur)
    for grabcut in (True, False):
        mask = segment_with_plate(frame[None], plate, grabcut=grabcut)[0]
        assert mask_iou(mask, body) >= 0.95
        assert _shadow_fraction(mask, shadow) < (0.02 if shadow_blur >= 3 else 0.03)
    # the old rule (every darker pixel with the wall's chroma is shadow) loses the figure
    with pytest.raises(SportsRegError, match="no person"):
        segment_with_plate(frame[None], plate, params=SegmentParams(texture_scale=0))


def test_flat_plate_gives_no_texture_evidence():
    """Over a plain wall texture cannot tell a shadow from a darker body of its hue:
    both stay shadow (the documented price), and noise is no evidence."""
    frame, plate, body, shadow, _ = textured_shadow_scene(4, textured=False)
    d = difference(frame, plate)
    assert np.percentile(d[shadow], 99) < SegmentParams().floor
    assert np.percentile(d[body], 90) < SegmentParams().floor


def test_texture_check_leaves_the_flickering_scene_alone(scene):
    """The stick-figure scene's soft shadow on tiles: texture kept, no change to d
    there; and on the body d only grows."""
    frames, plate, bodies, shadows = scene
    for t in (0, 5):
        d = difference(frames[t], plate)
        d0 = difference(frames[t], plate, params=SegmentParams(texture_scale=0))
        assert np.all(d >= d0)
        assert np.percentile(d[shadows[t]], 99) < SegmentParams().floor


def test_grabcut_seeds_thin_limbs_only_with_a_clean_plate():
    """Sure foreground deep in the torso and, with a clean plate, along every thin
    limb too: an unseeded shin can be cut off by GrabCut's smoothness."""
    m = np.zeros((120, 100), np.uint8)
    m[20:70, 35:65] = 1                                  # torso, 30 wide
    cv2.line(m, (40, 70), (25, 115), 1, 5)               # legs, 5 wide
    cv2.line(m, (60, 70), (75, 115), 1, 5)
    d = np.where(m > 0, 5.0, 0.1).astype(np.float32)
    d[50, 31] = 1.0                                      # near the body, not like the plate
    legs = np.zeros(m.shape, bool)
    legs[75:] = True
    for limbs in (True, False):
        gc = seg._grabcut_labels(m, d, high=2.0, low=0.8, band=6, limbs=limbs)
        sure = gc == cv2.GC_FGD
        assert sure[45, 50] and not sure[20, 35]         # the torso's core, not its edge
        assert not (sure & (m == 0)).any()
        n, labels = cv2.connectedComponents((legs & (m > 0)).astype(np.uint8))
        seeded = [bool(sure[labels == k].any()) for k in range(1, n)]
        assert seeded == [limbs, limbs]
        assert gc[50, 31] == cv2.GC_PR_BGD and gc[50, 30] == cv2.GC_BGD and gc[0, 0] == cv2.GC_BGD


def test_difference_hand_worked():
    plate = np.full((20, 20, 3), 200, np.uint8)
    plate[..., 0] = 100                                  # colour (100, 200, 200)
    frame = plate.copy()
    frame[0, 0] = (60, 120, 120)                         # 0.6 x plate: a shadow
    frame[0, 1] = (20, 40, 40)                           # 0.2 x plate: darker than shadows
    frame[0, 2] = (124, 248, 248)                        # 1.24 x plate: brighter
    frame[0, 3] = (200, 100, 100)                        # another hue
    p = SegmentParams(blur=0, dark_level=0)
    d = difference(frame, plate, params=p)
    assert d[5, 5] == pytest.approx(0, abs=0.05)
    assert d[0, 0] == pytest.approx(0, abs=0.05)
    assert d[0, 1] == pytest.approx((0.4 - 0.2) / 0.1, abs=0.05)
    assert d[0, 2] == pytest.approx(0.24 / 0.12, abs=0.05)
    # (200,100,100) vs (100,200,200): alpha = 2/3, residual (133, -33, -33), |alpha E| = 200,
    # their ratio the tangent of the angle between the colours
    angle = np.arccos(6 / (np.sqrt(6) * 3))
    assert d[0, 3] == pytest.approx(np.tan(angle) / 0.05, rel=0.01)
    # a global change of light (gain 0.8) is not a difference
    dim = difference((frame * 0.8).round().astype(np.uint8), plate, params=p)
    assert dim[5, 5] == pytest.approx(0, abs=0.05) and dim[0, 0] == pytest.approx(0, abs=0.05)


def test_a_body_faint_against_the_wall_and_strong_against_the_floor_is_kept_whole():
    # d has two body populations: Otsu's high threshold lands between them
    # (above 3), and a low threshold at low_ratio of it would cut the torso off
    rng = np.random.default_rng(0)
    plate = np.zeros((120, 160, 3))
    plate[:70] = (200, 190, 160)                         # a beige wall
    plate[70:] = (70, 110, 160)                          # a blue floor
    plate += rng.normal(0, 2.0, plate.shape)
    body = np.zeros((120, 160), bool)
    body[30:70, 70:90] = True                            # a torso before the wall
    body[70:118, 55:105] = True                          # legs (and a skirt) on the floor
    ramp = np.linspace(0.25, 1.0, 48)[:, None, None]     # faint to strong, top to bottom
    frames = []
    for _ in range(3):
        f = plate + rng.normal(0, 2.0, plate.shape)
        f[30:70, 70:90] = (202, 175, 135) + rng.normal(0, 2.0, (40, 20, 3))
        f[70:118, 55:105] = (1 - ramp) * (70, 110, 160) + ramp * (150, 90, 60)
        frames.append(np.clip(f, 0, 255).astype(np.uint8))
    plate = np.clip(plate, 0, 255).astype(np.uint8)
    d = difference(frames[0], plate)
    p = SegmentParams()
    high, low = seg._thresholds(d, p)
    torso = np.median(d[30:70, 70:90])
    assert p.floor < torso < p.low_ratio * high                # the case this is about
    assert low == p.floor
    masks = segment_with_plate(frames, plate)
    assert mask_iou(masks, np.stack([body] * 3)).min() > 0.95
    assert masks[:, 30:70, 70:90].mean() > 0.95


def test_flicker_and_noise_stay_below_the_floor(scene):
    frames, plate, bodies, shadows = scene
    gains = 1 + 0.1 * np.sin(2.3 * np.arange(len(frames)))
    t = int(np.argmax(np.abs(gains - 1)))
    d = difference(frames[t], plate)
    empty = ~cv2.dilate(bodies[t].astype(np.uint8), np.ones((5, 5))).astype(bool) & ~shadows[t]
    assert np.percentile(d[empty], 99) < SegmentParams().floor
    assert np.percentile(d[bodies[t]], 10) > 1.5 * SegmentParams().floor


def test_no_person_raises_and_names_the_file(tmp_path):
    frames, plate, _, _ = make_clip(6, seed=4, person=False)
    with pytest.raises(SportsRegError, match="no person found in any frame of the clip"):
        segment_with_plate(frames, plate)
    folder = tmp_path / "empty_scene"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    with pytest.raises(SportsRegError, match="empty_scene"):
        segment(open_video(folder, fps=25), plate=plate)
    with pytest.raises(SportsRegError, match="no person"):
        segment(frames)                              # no plate either


def test_status_flags_frames_without_person_and_at_border():
    frames, plate, bodies, _ = make_clip(4, seed=5, move=0)
    empty, _, _, _ = make_clip(2, seed=5, person=False)
    edge, _, edge_bodies, _ = make_clip(3, seed=5, move=200)      # starts at x = 20
    clip = np.concatenate([empty, frames, edge[:1]])
    r = segment(clip, plate=plate)
    assert r.masks.shape == clip.shape[:3] and r.background.shape == plate.shape
    assert list(r.status[:2]) == [FrameStatus.NO_PERSON] * 2
    assert not r.masks[:2].any()
    assert list(r.status[2:6]) == [FrameStatus.OK] * 4
    assert r.status[6] == FrameStatus.AT_BORDER
    assert edge_bodies[0][:, 0].any()                        # the truth does touch it
    assert seg.border_frames(r.masks).tolist() == [6]


def test_an_empty_scene_re_encoded_is_no_person():
    # a frame of the empty scene through a lossy codec differs from the plate
    # along its edges, by a mask as large as a person; none of it is far from
    # the plate, as a person is, so the frame has no person
    frames, plate, _, _ = make_clip(3, seed=6, move=0)
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(plate, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, 8])
    empty = cv2.cvtColor(cv2.imdecode(jpg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    clip = np.concatenate([frames, empty[None]])
    noise = segment_with_plate(clip, plate, params=SegmentParams(sure_area=0.0))
    assert noise[-1].sum() > 0.002 * noise[-1].size      # without the rule: a "person"
    r = segment(clip, plate=plate)
    assert r.status[-1] == FrameStatus.NO_PERSON and not r.masks[-1].any()
    assert list(r.status[:3]) == [FrameStatus.OK] * 3


def test_frame_status_hand_worked():
    m = np.zeros((3, 5, 6), bool)
    m[1, 2, 2] = True
    m[2, 4, 3] = True
    assert list(frame_status(m)) == [FrameStatus.NO_PERSON, FrameStatus.OK,
                                     FrameStatus.AT_BORDER]
    assert list(person_frames(frame_status(m), 3)) == [1, 2]
    assert list(person_frames(None, 3)) == [0, 1, 2]


def test_bad_frames():
    plate = np.zeros((24, 32, 3), np.uint8)
    with pytest.raises(InputError, match="frame 1: size 30x24 differs"):
        segment_with_plate([plate, np.zeros((24, 30, 3), np.uint8)], plate)
    with pytest.raises(InputError, match=r"frame 0: expected \(H, W, 3\) uint8"):
        segment_with_plate([plate.astype(float)], plate)
    with pytest.raises(InputError, match="no frames"):
        segment_with_plate([], plate)
    with pytest.raises(ValueError, match="plate"):
        segment_with_plate([plate], plate[..., 0])


def test_params_are_checked():
    with pytest.raises(ValueError, match="shadow_min"):
        SegmentParams(shadow_min=1.5)
    with pytest.raises(ValueError, match="grabcut_iterations"):
        SegmentParams(grabcut_iterations=-1)
    with pytest.raises(ValueError, match="floor"):
        SegmentParams(floor=0)
    with pytest.raises(ValueError, match="texture_loss"):
        SegmentParams(texture_loss=1.0)
    with pytest.raises(ValueError, match="texture_window"):
        SegmentParams(texture_window=0)
    with pytest.raises(ValueError, match="texture_scale"):
        SegmentParams(texture_scale=-1)


# -- cleaning -----------------------------------------------------------------------
def test_clean_mask_keeps_a_split_limb_drops_far_blobs_and_speckle():
    m = np.zeros((200, 200), bool)
    m[50:150, 80:120] = True                 # body
    m[60:66, 124:150] = True                 # forearm, cut off by a 4-pixel gap
    m[10:22, 5:17] = True                    # a blob far away, 144 pixels
    m[180, 180] = m[100, 30] = True          # speckle
    m[100:104, 100:104] = False              # a small hole in the body
    out = clean_mask(m)
    assert out[62, 140] and out[102, 102]
    assert not out[15, 10] and not out[180, 180] and not out[100, 30]
    tiny = np.zeros((200, 200), bool)
    tiny[5:8, 5:8] = True                    # below min_area: no person
    assert not clean_mask(tiny).any()


def test_clean_mask_keeps_a_big_hole():
    m = np.zeros((200, 200), bool)
    m[40:160, 60:140] = True
    m[70:130, 80:120] = False                # the gap between arm and torso, 2400 pixels
    out = clean_mask(m)
    assert not out[100, 100] and out[50, 70]


def test_mask_iou_hand_worked():
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[:2, :2] = True                          # 4 pixels
    b[1:3, 1:3] = True                        # 4 pixels, 1 shared
    assert mask_iou(a, b) == pytest.approx(1 / 7)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(np.zeros((4, 4)), np.zeros((4, 4))) == 1.0
    assert list(mask_iou(np.stack([a, a]), np.stack([b, a]))) == pytest.approx([1 / 7, 1])
    with pytest.raises(ValueError):
        mask_iou(a, b[:3])


# -- (c) no plate ---------------------------------------------------------------------
def test_background_from_a_moving_performer():
    frames, plate, bodies, shadows = make_clip(24, seed=2, move=160)
    est = estimate_background(frames)
    assert np.abs(est.astype(int) - plate).mean() < 6
    r = segment(frames)
    iou = mask_iou(r.masks, bodies)
    assert iou.mean() >= 0.85
    assert _shadow_fraction(r.masks, shadows) < 0.05


def test_a_still_performer_needs_the_prior():
    frames, plate, bodies, shadows = make_clip(16, seed=3, move=0)
    assert mask_iou(segment(frames, grabcut=False).masks, bodies).mean() < 0.5
    # the caller's prior: the projected reference posture, here the truth grown by 6 px
    grow = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (13, 13))
    prior = np.stack([cv2.dilate(b.astype(np.uint8), grow) > 0 for b in bodies])
    r = segment(frames, prior=prior)
    assert mask_iou(r.masks, bodies).mean() >= 0.85
    assert _shadow_fraction(r.masks, shadows) < 0.05
    # one seed mask for the whole clip (where the person probably is)
    r = segment(frames, prior=prior.any(axis=0))
    assert mask_iou(r.masks, bodies).mean() >= 0.85


def _still_figure_on_a_horizon(n=12, seed=0):
    """A still figure, legs apart, standing across a beige wall / blue floor edge.

    -> frames (n, h, w, 3) uint8, plate, body (h, w), prior (h, w), gap (h, w):
    the prior is the body grown by 12 px with the gap between the legs filled,
    so the pixels of the horizon behind the figure are covered in every frame.
    """
    rng = np.random.default_rng(seed)
    h, w, horizon = 120, 160, 70
    plate = np.empty((h, w, 3), np.float32)
    plate[:horizon] = (200, 190, 160)
    plate[horizon:] = (70, 130, 150)
    plate += rng.normal(0, 3, plate.shape)
    body = np.zeros((h, w), bool)
    body[30:72, 70:90] = True                  # torso, to just below the horizon
    body[72:110, 70:77] = True                 # legs, six columns apart
    body[72:110, 83:90] = True
    body[18:30, 75:85] = True                  # head
    gap = np.zeros((h, w), bool)
    gap[72:110, 77:83] = True
    frames = []
    for t in range(n):
        f = plate + rng.normal(0, 2, plate.shape)
        f[body] = np.array([120, 80, 60]) * (1 + 0.05 * np.sin(t))
        frames.append(np.clip(f, 0, 255).round().astype(np.uint8))
    prior = cv2.dilate(body.astype(np.uint8), np.ones((25, 25), np.uint8)) > 0
    prior |= gap
    return (np.stack(frames), np.clip(plate, 0, 255).round().astype(np.uint8), body, prior,
            gap)


def test_the_background_behind_a_still_figure_keeps_its_horizon():
    # Where the prior covers every frame the plate is filled in along its rows;
    # an isotropic inpainting smears the wall-floor edge there into a band that
    # the segmentation then calls body between the legs (16 px a frame here).
    frames, plate, body, prior, gap = _still_figure_on_a_horizon()
    est = estimate_background(frames, prior=prior)
    assert np.abs(est.astype(int) - plate)[gap].mean() < 4
    r = segment(frames, prior=prior)
    assert (r.masks & gap).sum(axis=(1, 2)).mean() < 8
    assert mask_iou(r.masks, np.broadcast_to(body, r.masks.shape)).mean() > 0.98


def test_thin_limbs_are_seeded_unless_the_plate_was_estimated_without_a_prior(monkeypatch):
    # a plate from the clip without a prior may hold remnants of the person next
    # to it; with the person's likely place left out (a prior) it does not, and
    # GrabCut seeds the thin limbs as with a clean plate
    frames, plate, body, prior, _ = _still_figure_on_a_horizon(n=4)
    seen = []
    real = seg.segment_with_plate

    def spy(frames, plate, *, estimated=False, **kw):
        seen.append(estimated)
        return real(frames, plate, estimated=estimated, **kw)

    monkeypatch.setattr(seg, "segment_with_plate", spy)
    segment(make_clip(8, seed=2, move=160)[0])        # a still figure would vanish
    segment(frames, prior=prior)
    segment(frames, plate=plate)
    assert seen == [True, False, False]


def test_background_from_a_streamed_reader(tmp_path):
    frames, plate, bodies, _ = make_clip(12, seed=6, move=160)
    folder = tmp_path / "seq"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    reader = open_video(folder, fps=25)
    assert np.array_equal(estimate_background(reader), estimate_background(frames))
    assert np.array_equal(estimate_background(iter(frames)), estimate_background(frames))
    r = segment(reader)
    assert np.array_equal(r.masks, segment(frames).masks)


def test_mog2_alternative():
    frames, plate, bodies, _ = make_clip(24, seed=2, move=160)
    est = estimate_background(frames, method="mog2")
    assert est.shape == plate.shape and est.dtype == np.uint8
    far = ~cv2.dilate(bodies.any(axis=0).astype(np.uint8), np.ones((9, 9))).astype(bool)
    assert np.abs(est.astype(int) - plate)[far].mean() < 8
    with pytest.raises(ValueError, match="prior"):
        estimate_background(frames, method="mog2", prior=bodies)


def test_estimate_background_bad_input():
    frames, _, bodies, _ = make_clip(4, seed=7)
    with pytest.raises(ValueError, match="prior must be"):
        estimate_background(frames, prior=bodies[:, :10])
    with pytest.raises(SportsRegError, match="no background"):
        estimate_background(frames, prior=np.ones(frames.shape[1:3], bool))
    with pytest.raises(ValueError, match="method"):
        estimate_background(frames, method="mean")
    with pytest.raises(InputError, match="frame 1: size"):
        estimate_background([frames[0], frames[1, :100]])


def test_module_exports():
    for name in seg.__all__:
        assert hasattr(seg, name)


# -- (a) masks given ------------------------------------------------------------------
def test_given_masks_are_validated_not_recomputed(tmp_path):
    frames = np.zeros((3, 24, 32, 3), np.uint8)
    masks = np.zeros((3, 24, 32), np.uint8)
    masks[1, 5:10, 5:10] = 255
    masks[2, 0:4, 0:4] = 255
    r = segment(frames, masks=masks)
    assert r.masks.dtype == bool and r.background is None
    assert np.array_equal(r.masks, masks > 0)
    assert list(r.status) == [FrameStatus.NO_PERSON, FrameStatus.OK, FrameStatus.AT_BORDER]
    assert segment(None, masks=masks > 0).masks.shape == (3, 24, 32)
    with pytest.raises(InputError, match="2 masks for 3 frames"):
        segment(frames, masks=masks[:2])
    with pytest.raises(InputError, match="masks are 32x24, frames 30x24"):
        segment(frames[:, :, :30], masks=masks)
    with pytest.raises(InputError, match="0/255"):
        segment(frames, masks=masks // 2)
    with pytest.raises(SportsRegError, match="no person in any mask"):
        segment(frames, masks=np.zeros_like(masks))
    folder = tmp_path / "masks"
    folder.mkdir()
    for i, m in enumerate(masks):
        cv2.imwrite(str(folder / f"{i}.png"), m)
    assert np.array_equal(segment(frames, masks=folder).masks, masks > 0)
    with pytest.raises(InputError, match=r"masks.*3 masks where 2"):
        segment(frames[:2], masks=folder)
    with pytest.raises(InputError, match=r"0\.png: frame 0: mask is 32x24, expected 30x24"):
        segment(frames[:, :, :30], masks=str(folder))


def test_masked_median_matches_nanmedian():
    rng = np.random.default_rng(3)
    stack = rng.integers(0, 256, (9, 30, 20, 3)).astype(np.uint8)
    exclude = rng.random((9, 30, 20)) < 0.6
    exclude[:, 4, 7] = True                                  # never seen
    got = seg._masked_median(stack, exclude)
    naive = np.full((30, 20, 3), np.nan)
    for y in range(30):
        for x in range(20):
            keep = ~exclude[:, y, x]
            if keep.any():
                naive[y, x] = np.median(stack[keep, y, x].astype(float), axis=0)
    assert np.allclose(got, naive, equal_nan=True)
    assert np.isnan(got[4, 7]).all()


def test_a_grey_clip_finding_no_person_says_why():
    from sportsreg.core.errors import SportsRegError
    rng = np.random.default_rng(0)
    grey = rng.integers(60, 120, (60, 80)).astype(np.uint8)
    plate = np.repeat(grey[..., None], 3, axis=2)
    frames = []
    for k in range(3):           # a figure 15 levels brighter, grey like the rest
        f = plate.astype(int)
        f[10:50, 30 + k:45 + k] += 15
        frames.append(f.astype(np.uint8))
    with pytest.raises(SportsRegError, match=r"no person found in any frame of the clip \(its "
                                             r"background is grey: with no colour"):
        segment_with_plate(frames, plate, grabcut=False)
    coloured = plate.copy()
    coloured[..., 2] //= 2       # the same clip against a plate with colour: no grey hint
    with pytest.raises(SportsRegError, match=r"no person found in any frame of the clip$"):
        segment_with_plate([coloured] * 3, coloured, grabcut=False)
