"""Tests of sportsreg.core.video: decoding, frame ranges, rotation, VFR, masks, writing."""

import struct
import warnings

import cv2
import numpy as np
import pytest

from sportsreg.core import video
from sportsreg.core.errors import InputError, SportsRegWarning
from sportsreg.core.video import VideoReader, exif_turn, open_video, read_masks, write_video

W, H, N, FPS = 64, 48, 12, 25.0
CODECS = {"mp4": "mp4v", "mov": "mp4v", "avi": "MJPG"}


def _grey_frames(n=N, w=W, h=H):
    """Frame i is flat grey 20 i with a white block at the top left (BGR, for cv2)."""
    out = []
    for i in range(n):
        f = np.full((h, w, 3), 10 + 20 * i, np.uint8)
        f[:10, :20] = 255
        out.append(f)
    return out


def _write_cv2(path, frames, fps=FPS, fourcc=None):
    """Write with cv2 directly, so reading is tested independently of write_video."""
    code = fourcc or CODECS[path.suffix[1:]]
    h, w = frames[0].shape[:2]
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*code), fps, (w, h))
    assert wr.isOpened()
    for f in frames:
        wr.write(f)
    wr.release()
    return path


def _level(frame):
    """Index i of a _grey_frames frame, from its grey level away from the block."""
    return (float(frame[30:, 30:].mean()) - 10) / 20


def _boxes(path):
    """(offset, size) of the mp4 boxes on the path to stbl, by name."""
    b = open(path, "rb").read()
    found = {}

    def walk(start, end):
        i = start
        while i < end:
            size, name = struct.unpack(">I4s", b[i:i + 8])
            found.setdefault(name, (i, size))
            if name in (b"moov", b"trak", b"mdia", b"minf", b"stbl"):
                walk(i + 8, i + size)
            i += size
    walk(0, len(b))
    return found


def _patch_rotation(src, dst, degrees=90):
    """Copy an mp4 and set its track matrix to a rotation (as phones do)."""
    b = bytearray(open(src, "rb").read())
    i, _ = _boxes(src)[b"tkhd"]
    version = b[i + 8]
    off = i + 12 + (32 if version == 1 else 20) + 8 + 8  # times, reserved, layer/group/volume
    one = 1 << 16
    c, s = {90: (0, 1), 180: (-1, 0), 270: (0, -1)}[degrees]
    b[off:off + 36] = struct.pack(">9i", c * one, s * one, 0, -s * one, c * one, 0, 0, 0,
                                  1 << 30)
    open(dst, "wb").write(b)
    return dst


def _patch_stts(src, dst, entries):
    """Copy an mp4 (moov after mdat) with new sample durations: [(count, delta), ...]."""
    boxes = _boxes(src)
    b = bytearray(open(src, "rb").read())
    i, n = boxes[b"stts"]
    new = struct.pack(">I4sII", 16 + 8 * len(entries), b"stts", 0, len(entries))
    new += b"".join(struct.pack(">II", c, d) for c, d in entries)
    grow = len(new) - n
    assert boxes[b"mdat"][0] < boxes[b"moov"][0]      # chunk offsets stay valid
    for name in (b"moov", b"trak", b"mdia", b"minf", b"stbl"):
        j, size = boxes[name]
        b[j:j + 4] = struct.pack(">I", size + grow)
    b[i:i + n] = new
    open(dst, "wb").write(b)
    return dst


@pytest.fixture
def clip(tmp_path):
    return _write_cv2(tmp_path / "clip.mp4", _grey_frames())


# -- decoding ---------------------------------------------------------------------
@pytest.mark.parametrize("ext", ["mp4", "mov", "avi"])
def test_reads_count_fps_size_and_order(tmp_path, ext):
    path = _write_cv2(tmp_path / f"c.{ext}", _grey_frames())
    r = open_video(path)
    assert isinstance(r, VideoReader)
    assert (len(r), r.fps, r.size, r.rotation) == (N, FPS, (W, H), 0)
    frames = list(r)
    assert len(frames) == N
    assert all(f.shape == (H, W, 3) and f.dtype == np.uint8 for f in frames)
    assert np.allclose([_level(f) for f in frames], np.arange(N), atol=0.2)
    assert r.timestamps_ms == pytest.approx(1000 / FPS * np.arange(N), abs=1)


def test_frames_are_rgb(tmp_path):
    bgr = np.zeros((H, W, 3), np.uint8)
    bgr[..., 2] = 200                                   # red in OpenCV's order
    r = open_video(_write_cv2(tmp_path / "red.avi", [bgr] * 3))
    f = next(iter(r))
    assert f[..., 0].mean() > 150 and f[..., 2].mean() < 50


def test_frame_range(clip):
    r = open_video(clip, start=2, stop=11, step=3)
    assert len(r) == 3 and list(r.frame_indices) == [2, 5, 8]
    assert r.fps == pytest.approx(FPS / 3) and r.source_fps == FPS
    assert np.allclose([_level(f) for f in r], [2, 5, 8], atol=0.2)
    assert len(open_video(clip, start=10, stop=100)) == 2
    assert list(open_video(clip, start=20)) == []


def test_reader_streams_and_is_reiterable(clip):
    r = open_video(clip)
    it = iter(r)
    assert not isinstance(it, list)
    first = next(it)
    again = next(iter(r))
    assert np.array_equal(first, again)


def test_downscale_keeps_aspect_and_never_enlarges(tmp_path):
    path = _write_cv2(tmp_path / "big.avi", _grey_frames(3, 320, 240))
    r = open_video(path, max_size=(100, 100))
    assert r.size == (100, 75) and r.source_size == (320, 240)
    assert r.scale == pytest.approx(100 / 320)
    assert next(iter(r)).shape == (75, 100, 3)
    assert open_video(path, max_size=(1000, 1000)).size == (320, 240)


def test_fps_override(clip):
    with pytest.warns(SportsRegWarning, match="the clip is taken as 50 fps"):
        assert open_video(clip, fps=50).fps == 50


def test_image_folder(tmp_path):
    folder = tmp_path / "seq"
    folder.mkdir()
    for i, f in enumerate(_grey_frames(11)):
        ext = "png" if i % 2 else "jpg"
        cv2.imwrite(str(folder / f"frame{i}.{ext}"), f)        # frame2 < frame10 by number
    (folder / "notes.txt").write_text("not an image")
    with pytest.raises(InputError, match="pass fps"):
        open_video(folder)
    r = open_video(folder, fps=30, step=2)
    assert (len(r), r.fps, r.size) == (6, 15, (W, H))
    assert np.allclose([_level(f) for f in r], [0, 2, 4, 6, 8, 10], atol=0.3)
    assert r.notes()["rotation_metadata"] == 0       # its first file, a JPEG without EXIF


def _with_orientation(jpeg, orientation, order="II"):
    """A JPEG's bytes with an EXIF block whose first IFD holds only Orientation."""
    o = "little" if order == "II" else "big"
    tiff = (order.encode() + (42).to_bytes(2, o) + (8).to_bytes(4, o) + (1).to_bytes(2, o)
            + (0x0112).to_bytes(2, o) + (3).to_bytes(2, o) + (1).to_bytes(4, o)
            + orientation.to_bytes(2, o) + bytes(2) + bytes(4))
    app1 = b"Exif\0\0" + tiff
    return jpeg[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + jpeg[2:]


def test_an_image_folder_records_the_exif_turn_that_opencv_applies(tmp_path):
    """OpenCV turns a JPEG by its EXIF orientation as it reads it; result.json's
    rotation_metadata said nothing of it (0, then null)."""
    folder = tmp_path / "phone"
    folder.mkdir()
    stored = np.zeros((40, 80, 3), np.uint8)
    stored[:10, :20] = 255                                    # a white block top left
    plain = cv2.imencode(".jpg", stored)[1].tobytes()
    for i in range(3):
        (folder / f"{i:05d}.jpg").write_bytes(_with_orientation(plain, 6))
    r = open_video(folder, fps=25)
    first = next(iter(r))
    assert first.shape[:2] == (80, 40)                        # turned a quarter, clockwise
    assert first[:20, -10:].min() > 200                       # the block now top right
    assert r.notes()["rotation_metadata"] == 90 and r.notes()["rotate"] == 0
    for orientation, order, turn in ((1, "II", 0), (3, "MM", 180), (8, "II", 270),
                                     (2, "II", None), (7, "MM", None)):
        path = tmp_path / f"o{orientation}.jpg"
        path.write_bytes(_with_orientation(plain, orientation, order))
        assert exif_turn(path) == turn, orientation
    (tmp_path / "bare.jpg").write_bytes(plain)
    cv2.imwrite(str(tmp_path / "frame.png"), stored)
    assert exif_turn(tmp_path / "bare.jpg") == 0 and exif_turn(tmp_path / "frame.png") is None


def test_image_folder_size_change_names_file_and_frame(tmp_path):
    folder = tmp_path / "seq"
    folder.mkdir()
    frames = _grey_frames(4)
    frames[2] = cv2.resize(frames[2], (32, 24))
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i:03d}.png"), f)
    r = open_video(folder, fps=25)
    with pytest.raises(InputError, match=r"002\.png.*frame 2: size 32x24"):
        list(r)


def test_unreadable_image_in_folder(tmp_path):
    folder = tmp_path / "seq"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), _grey_frames(1)[0])
    (folder / "1.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(InputError, match=r"1\.png.*frame 1: cannot read"):
        list(open_video(folder, fps=25))


class _ChangingCapture:
    """A stand-in for cv2.VideoCapture whose 4th frame is smaller."""

    def __init__(self, *args):
        self.frames = _grey_frames(6)
        self.frames[3] = self.frames[3][:24, :32]
        self.i = -1

    def isOpened(self):
        return True

    def get(self, prop):
        return {cv2.CAP_PROP_FPS: FPS, cv2.CAP_PROP_FRAME_COUNT: 6,
                cv2.CAP_PROP_POS_MSEC: 40.0 * self.i}.get(prop, 0.0)

    def set(self, prop, value):
        return False

    def grab(self):
        self.i += 1
        return self.i < len(self.frames)

    def retrieve(self):
        return True, self.frames[self.i].copy()

    def read(self):
        return (self.grab() and self.retrieve()) or (False, None)

    def release(self):
        pass


def test_video_size_change_names_file_and_frame(tmp_path, monkeypatch):
    path = tmp_path / "odd.mp4"
    path.write_bytes(b"x")
    monkeypatch.setattr(video.cv2, "VideoCapture", _ChangingCapture)
    r = open_video(path)
    assert len(r) == 6
    with pytest.raises(InputError, match=r"odd\.mp4: frame 3: size 32x24 differs"):
        list(r)


@pytest.mark.parametrize("content, message", [
    (b"", "empty file"),
    (b"this is not a video at all" * 40, "cannot be decoded"),
    (np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes(),
     "cannot be decoded|no frame"),
])
def test_bad_files(tmp_path, content, message):
    path = tmp_path / "bad.mp4"
    path.write_bytes(content)
    with pytest.raises(InputError, match=message) as err:
        open_video(path)
    assert "bad.mp4" in str(err.value) and err.value.source == str(path)


def test_a_file_without_frames(tmp_path):
    path = tmp_path / "none.avi"
    cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H)).release()
    assert path.stat().st_size > 0
    with pytest.raises(InputError, match=r"none\.avi: no frame could be decoded \(frame 0\)"):
        open_video(path)


def test_a_truncated_file_warns_and_stops(tmp_path):
    rng = np.random.default_rng(0)                       # noise: big frames, small header
    frames = [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(N)]
    path = _write_cv2(tmp_path / "full.avi", frames)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    r = open_video(cut)
    assert len(r) == N                                   # what the header says
    assert r.stopped_at is None
    with pytest.warns(SportsRegWarning, match=r"cut\.avi: decoding stopped at frame \d+, "
                                             r"before the \d+ frames the file states"):
        frames = list(r)
    assert 0 < len(frames) < N
    assert r.stopped_at == len(frames)                   # where result.json says it stopped
    with warnings.catch_warnings(record=True) as again:   # read again (segmentation rounds)
        warnings.simplefilter("always")
        assert len(list(r)) == len(frames)
    assert r.stopped_at == len(frames) and not again     # said once, not once a pass


def test_missing_path_and_empty_folder(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        open_video(tmp_path / "nope.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no png/jpg"):
        open_video(tmp_path / "empty", fps=25)


def test_bad_options(clip):
    for kw in (dict(step=0), dict(start=-1), dict(max_size=(0, 10)), dict(on_vfr="ignore"),
               dict(fps=-3)):
        with pytest.raises(ValueError):
            open_video(clip, **kw)


# -- rotation -------------------------------------------------------------------------
def test_rotation_metadata_is_applied(clip, tmp_path):
    rotated = _patch_rotation(clip, tmp_path / "phone.mp4", 90)
    cap = cv2.VideoCapture(str(rotated))
    assert cap.get(cv2.CAP_PROP_ORIENTATION_META) == 90     # what OpenCV reports
    cap.release()
    r = open_video(rotated)
    assert r.rotation == 90 and r.size == (H, W)
    f = next(iter(r))
    assert f.shape == (W, H, 3)
    # the white block, stored top left, is top right after a clockwise quarter turn
    assert f[:20, -10:].min() > 200 and f[:20, :10].max() < 100
    raw = open_video(rotated, auto_rotate=False)
    assert raw.rotation == 0 and next(iter(raw)).shape == (H, W, 3)


@pytest.mark.parametrize("degrees", [90, 180, 270])
def test_rotation_is_clockwise_by_the_metadata_angle(clip, tmp_path, degrees):
    rotated = _patch_rotation(clip, tmp_path / "phone.mp4", degrees)
    r = open_video(rotated)
    assert r.rotation == degrees
    stored = next(iter(open_video(rotated, auto_rotate=False)))
    shown = next(iter(r))
    assert np.array_equal(shown, np.rot90(stored, -degrees // 90))
    assert r.size == (shown.shape[1], shown.shape[0])


@pytest.mark.parametrize("degrees", [90, 180, 270])
def test_rotation_without_backend_support_is_done_by_hand(clip, tmp_path, monkeypatch,
                                                          degrees):
    rotated = _patch_rotation(clip, tmp_path / "phone.mp4", degrees)
    expected = next(iter(open_video(rotated)))
    real = cv2.VideoCapture

    class NoAuto:
        def __init__(self, *a):
            self.cap = real(*a)

        def set(self, prop, value):
            return False if prop == cv2.CAP_PROP_ORIENTATION_AUTO else self.cap.set(prop, value)

        def __getattr__(self, name):
            return getattr(self.cap, name)

    monkeypatch.setattr(video.cv2, "VideoCapture", NoAuto)
    r = open_video(rotated)
    assert r.rotation == degrees and r.size == (expected.shape[1], expected.shape[0])
    assert np.array_equal(next(iter(r)), expected)


# -- variable frame rate -------------------------------------------------------------
def test_constant_rate_does_not_warn(clip):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(list(open_video(clip))) == N


def test_variable_frame_rate_warns_or_raises(clip, tmp_path):
    # 12 frames at 512 ticks (12800/s -> 40 ms), one doubled and two halved: same length
    vfr = _patch_stts(clip, tmp_path / "vfr.mp4", [(4, 512), (1, 1024), (2, 256), (5, 512)])
    r = open_video(vfr)
    with pytest.warns(SportsRegWarning, match=r"vfr\.mp4: frame 5: timestamp step 80\.0 ms"):
        frames = list(r)
    assert len(frames) == N
    assert np.diff(r.timestamps_ms)[4] == pytest.approx(80, abs=1)
    assert r.notes()["variable_rate_from"] == 5   # for result.json's video block
    with pytest.raises(InputError, match=r"vfr\.mp4: frame 5: .*variable frame rate"):
        list(open_video(vfr, on_vfr="raise"))
    # a looser tolerance accepts it
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        list(open_video(vfr, vfr_tolerance=1.5))


def test_a_rate_that_changes_part_way_is_variable(clip, tmp_path):
    # 6 frames at 31.25 ms, then 6 at 48.75 ms (the same length as 12 at 40):
    # every step within 25 % of 40 ms, but by frame 6 the clip is more than a
    # frame ahead of an even rate
    vfr = _patch_stts(clip, tmp_path / "switch.mp4", [(6, 400), (6, 624)])
    with pytest.warns(SportsRegWarning, match=r"switch\.mp4: frame \d+: timestamp -\d+\.\d ms "
                                              r"from where \d+ fps puts it"):
        assert len(list(open_video(vfr))) == N


def test_a_given_fps_other_than_the_files_is_said_and_no_variable_rate(clip, tmp_path):
    # the timing check keeps to the frames' own 40 ms steps, whatever the clip is taken as
    with pytest.warns(SportsRegWarning) as said:
        r = open_video(clip, fps=60)
    assert [str(w.message) for w in said] == [
        f"{clip}: a frame rate of 60 fps was given, the file states 25 fps: the clip is "
        "taken as 60 fps"]
    assert (r.fps, r.source_fps, r.file_fps) == (60, 60, 25)
    with pytest.warns(SportsRegWarning, match="a frame rate of 3 fps was given"):
        slow = open_video(clip, fps=3, step=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(list(r)) == N and len(list(slow)) == N // 2
        assert len(list(r)) == N                             # read again: not said again
        open_video(clip, fps=25.2)                           # within 1 %: the file's, rounded
    assert r.variable_rate_from is None and r.notes()["variable_rate_from"] is None
    # a dropped frame is still one, timed by the frames' own steps (the given rate puts
    # the file's in doubt)
    vfr = _patch_stts(clip, tmp_path / "vfr.mp4", [(4, 512), (1, 1024), (2, 256), (5, 512)])
    with pytest.warns(SportsRegWarning, match="vfr.mp4: a frame rate of 60 fps was given"):
        r = open_video(vfr, fps=60)
    with pytest.warns(SportsRegWarning, match=r"vfr\.mp4: frame 5: timestamp step 80\.0 ms where "
                                              r"40\.0 ms \(25 fps by the median step\) was "
                                              r"expected"):
        list(r)
    assert r.variable_rate_from == 5


def _patch_timescale(src, dst, ticks_per_second):
    """Copy an mp4 with its media timescale changed, so that it states another rate
    (its samples keep their 512 ticks each)."""
    i, _ = _boxes(src)[b"mdhd"]
    b = bytearray(open(src, "rb").read())
    assert b[i + 8] == 0                                 # version 0: 32-bit times
    b[i + 20:i + 24] = struct.pack(">I", ticks_per_second)
    open(dst, "wb").write(b)
    return dst


def test_an_absurd_stated_rate_overridden_is_timed_by_the_files_own_steps(clip, tmp_path):
    absurd = _patch_timescale(clip, tmp_path / "fast.mp4", 512 * 20000)
    with pytest.raises(InputError, match=r"fast\.mp4: the file states 20000 frames per second"):
        open_video(absurd)
    with warnings.catch_warnings():
        warnings.simplefilter("error")        # the rate asked for: no override, no VFR
        r = open_video(absurd, fps=30)
        assert len(list(r)) == N
    assert r.timestamps_ms == pytest.approx(0.05 * np.arange(N))
    assert (r.fps, r.file_fps, r.variable_rate_from) == (30, None, None)


class _TimedCapture(_ChangingCapture):
    """A stand-in for cv2.VideoCapture that states a rate of FPS_PROP and times
    its frames STEPS ms apart (frame 0 at 0)."""
    FPS_PROP, STEPS = 0.0, [40.0] * 5

    def __init__(self, *args):
        self.frames = _grey_frames(len(self.STEPS) + 1)
        self.times = np.concatenate([[0.0], np.cumsum(self.STEPS)])
        self.i = -1

    def get(self, prop):
        return {cv2.CAP_PROP_FPS: self.FPS_PROP, cv2.CAP_PROP_FRAME_COUNT: len(self.frames),
                cv2.CAP_PROP_POS_MSEC: self.times[max(self.i, 0)]}.get(prop, 0.0)


@pytest.mark.parametrize("n, dropped", [(12, 5), (40, 5), (40, 31)])
@pytest.mark.parametrize("stated", [0.0, float("nan"), 20000.0])
def test_a_file_without_a_usable_rate_is_timed_by_its_median_step(tmp_path, monkeypatch, n,
                                                                    dropped, stated):
    path = tmp_path / "norate.mp4"
    path.write_bytes(b"x")
    steps = [40.0] * (n - 1)

    class Even(_TimedCapture):
        FPS_PROP, STEPS = stated, steps

    monkeypatch.setattr(video.cv2, "VideoCapture", Even)
    with pytest.raises(InputError, match="norate.mp4: the file states"):
        open_video(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = open_video(path, fps=60)                         # not 25: no word either way
        assert len(list(r)) == n and r.variable_rate_from is None
    steps[dropped - 1] = 80.0                                # the step to frame `dropped`

    class Dropped(_TimedCapture):
        FPS_PROP, STEPS = stated, steps

    monkeypatch.setattr(video.cv2, "VideoCapture", Dropped)
    r = open_video(path, fps=60)
    with pytest.warns(SportsRegWarning, match=rf"norate\.mp4: frame {dropped}: timestamp step "
                                              r"80\.0 ms where 40\.0 ms \(25 fps by the median "
                                              r"step\) was expected"):
        assert len(list(r)) == n
    assert r.variable_rate_from == dropped
    with pytest.raises(InputError, match=rf"norate\.mp4: frame {dropped}: .*variable frame rate"):
        list(open_video(path, fps=60, on_vfr="raise"))


def test_a_wrong_stated_rate_overridden_is_timed_by_the_frames_own_steps(tmp_path,
                                                                          monkeypatch):
    # a file stating 59.94 fps (a field rate) whose frames are 33.4 ms apart, taken
    # at the 29.97 the user gives: the override is said, no variable rate
    path = tmp_path / "fields.mp4"
    path.write_bytes(b"x")

    class Fields(_TimedCapture):
        FPS_PROP, STEPS = 59.94, [1000 / 29.97] * 30

    monkeypatch.setattr(video.cv2, "VideoCapture", Fields)
    with pytest.warns(SportsRegWarning) as said:
        r = open_video(path, fps=29.97)
        assert len(list(r)) == 31 and r.variable_rate_from is None
    assert [str(w.message) for w in said] == [
        f"{path}: a frame rate of 29.97 fps was given, the file states 59.94 fps: the clip "
        "is taken as 29.97 fps"]


# -- masks --------------------------------------------------------------------------
def _write_masks(folder, masks):
    folder.mkdir(exist_ok=True)
    for i, m in enumerate(masks):
        cv2.imwrite(str(folder / f"mask_{i}.png"), m.astype(np.uint8) * 255)


def test_read_masks_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    masks = rng.random((12, H, W)) > 0.5
    _write_masks(tmp_path / "m", masks)
    got = read_masks(tmp_path / "m", size=(W, H), count=12)
    assert got.dtype == bool and np.array_equal(got, masks)   # natural order: 2 before 10


def test_read_masks_16bit_and_rgba(tmp_path):
    folder = tmp_path / "m"
    folder.mkdir()
    m = np.zeros((H, W), bool)
    m[10:20, 5:30] = True
    cv2.imwrite(str(folder / "a.png"), m.astype(np.uint16) * 65535)
    rgba = np.zeros((H, W, 4), np.uint8)
    rgba[..., :3] = 255
    rgba[..., 3] = m * 255
    cv2.imwrite(str(folder / "b.png"), rgba)
    got = read_masks(folder)
    assert np.array_equal(got[0], m) and np.array_equal(got[1], m)


def test_read_masks_errors_name_the_file(tmp_path):
    folder = tmp_path / "m"
    _write_masks(folder, np.zeros((3, H, W), bool))
    with pytest.raises(InputError, match="3 masks where 4"):
        read_masks(folder, count=4)
    with pytest.raises(InputError, match=r"mask_0\.png: frame 0: mask is 64x48, expected 80x48"):
        read_masks(folder, size=(80, H))
    cv2.imwrite(str(folder / "mask_3.png"), np.zeros((H + 1, W), np.uint8))
    with pytest.raises(InputError, match=r"mask_3\.png: frame 3: mask is 64x49"):
        read_masks(folder)
    colour = np.zeros((H + 1, W, 3), np.uint8)
    colour[..., 2] = 255
    cv2.imwrite(str(folder / "mask_3.png"), colour)
    with pytest.raises(InputError, match=r"mask_3\.png.*coloured"):
        read_masks(folder)
    with pytest.raises(InputError, match="no png"):
        (tmp_path / "e").mkdir()
        read_masks(tmp_path / "e")


def test_a_gap_in_the_numbering_is_named(tmp_path):
    folder = tmp_path / "m"
    _write_masks(folder, np.ones((8, H, W), bool))
    (folder / "mask_4.png").unlink()
    with pytest.raises(InputError, match=r"skip from mask_3\.png to mask_5\.png \(after frame 3\)"):
        read_masks(folder)
    # an image-sequence video is checked the same way
    with pytest.raises(InputError, match=r"skip from mask_3\.png"):
        open_video(folder, fps=25)
    # every other frame exported is a steady numbering, not a gap
    for i in (1, 3, 5, 7):
        (folder / f"mask_{i}.png").unlink()
    (folder / "mask_4.png").write_bytes((folder / "mask_0.png").read_bytes())
    assert len(read_masks(folder)) == 4


def test_hidden_files_in_an_image_folder_are_not_frames(tmp_path):
    folder = tmp_path / "seq"
    folder.mkdir()
    for i, f in enumerate(_grey_frames(6)):
        cv2.imwrite(str(folder / f"{i:05d}.png"), f)
        # macOS's AppleDouble companion of each file, copied to a foreign disk
        (folder / f"._{i:05d}.png").write_bytes(b"\0\5\26\7" + bytes(4000))
    (folder / ".hidden.png").write_bytes((folder / "00000.png").read_bytes())
    r = open_video(folder, fps=25)
    assert len(r) == 6 and np.allclose([_level(f) for f in r], np.arange(6), atol=0.3)
    masks = tmp_path / "m"
    _write_masks(masks, np.ones((4, H, W), bool))
    (masks / "._mask_0.png").write_bytes(b"\0\5\26\7" + bytes(4000))
    assert len(read_masks(masks, count=4)) == 4


def test_two_files_of_one_frame_number_are_named(tmp_path):
    folder = tmp_path / "seq"
    folder.mkdir()
    frames = _grey_frames(6)
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i:05d}.png"), f)
    cv2.imwrite(str(folder / "00003.jpg"), frames[3])
    with pytest.raises(InputError, match=r"seq: two files have the number 3: 00003\.jpg and "
                                         r"00003\.png$"):
        open_video(folder, fps=25)
    for i in (1, 2, 4, 5):                                # two files in all: still said
        (folder / f"{i:05d}.png").unlink()
    (folder / "00000.png").unlink()
    with pytest.raises(InputError, match="two files have the number 3: 00003.jpg and 00003.png"):
        open_video(folder, fps=25)


def _noise_jpeg(seed):
    """The bytes of a JPEG of noise (big enough that a cut lands in its image data)."""
    rng = np.random.default_rng(seed)
    return cv2.imencode(".jpg", rng.integers(0, 256, (H, W, 3), dtype=np.uint8))[1].tobytes()


def test_a_cut_short_image_is_refused_naming_file_and_frame(tmp_path):
    folder = tmp_path / "seq"
    folder.mkdir()
    for i in range(5):
        (folder / f"{i:05d}.jpg").write_bytes(_noise_jpeg(i))
    whole = (folder / "00003.jpg").read_bytes()
    (folder / "00003.jpg").write_bytes(whole[: len(whole) * 2 // 3])
    (folder / "00004.jpg").write_bytes(_noise_jpeg(4) + bytes(300))   # padded: whole
    # what the check is for: libjpeg decodes the cut file (grey past the cut) and
    # OpenCV returns that as good
    assert cv2.imread(str(folder / "00003.jpg")) is not None
    r = open_video(folder, fps=25)
    with pytest.raises(InputError, match=r"00003\.jpg: frame 3: cannot read image: the file is "
                                         r"cut short or damaged \(a JPEG ends with the marker "
                                         r"FF D9; this one does not\)"):
        list(r)
    # a cut file whose EXIF thumbnail holds an FF D9 of its own: still cut short
    thumb = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))[1].tobytes()
    app1 = b"Exif\0\0" + thumb
    exif = whole[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + whole[2:]
    (folder / "00003.jpg").write_bytes(exif[: len(exif) * 2 // 3])
    with pytest.raises(InputError, match=r"00003\.jpg: frame 3: cannot read image: the file is "
                                         "cut short"):
        list(open_video(folder, fps=25))
    (folder / "00003.jpg").write_bytes(whole)
    assert len(list(open_video(folder, fps=25))) == 5
    # a movie appended after the end marker (a phone's "motion photo"): whole,
    # and read as the JPEG it is; and the thumbnail's file whole too
    (folder / "00002.jpg").write_bytes(_noise_jpeg(2) + b"\0\0\0\x18ftypmp42" + bytes(5000))
    (folder / "00001.jpg").write_bytes(exif)
    frames = list(open_video(folder, fps=25))
    assert len(frames) == 5
    np.testing.assert_array_equal(frames[2], cv2.cvtColor(
        cv2.imdecode(np.frombuffer(_noise_jpeg(2), np.uint8), cv2.IMREAD_COLOR),
        cv2.COLOR_BGR2RGB))
    # the first frame, read on opening, and a png without its IEND chunk
    (folder / "00000.jpg").write_bytes(_noise_jpeg(0)[:-2])
    with pytest.raises(InputError, match=r"00000\.jpg: frame 0: cannot read image: the file is "
                                         "cut short"):
        open_video(folder, fps=25)
    masks = tmp_path / "m"
    _write_masks(masks, np.ones((3, H, W), bool))
    png = (masks / "mask_1.png").read_bytes()
    (masks / "mask_1.png").write_bytes(png[:-12])
    with pytest.raises(InputError, match=r"mask_1\.png: frame 1: cannot read image: the file is "
                                         r"cut short or damaged \(a PNG ends with an IEND chunk"):
        read_masks(masks)


# -- writing ---------------------------------------------------------------------------
@pytest.mark.parametrize("ext", ["mp4", "avi"])
def test_write_video_round_trip(tmp_path, ext):
    frames = [cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in _grey_frames()]
    path = tmp_path / f"out.{ext}"
    assert write_video(path, iter(frames), 30) == N
    r = open_video(path)
    assert (len(r), r.fps, r.size) == (N, 30, (W, H))
    got = np.stack(list(r)).astype(int)
    assert np.abs(got - np.stack(frames)).mean() < 3
    assert [p.name for p in tmp_path.iterdir()] == [f"out.{ext}"]


def test_write_masks_as_video(tmp_path):
    masks = np.zeros((3, H, W), bool)
    masks[:, 10:30, 10:40] = True
    write_video(tmp_path / "m.avi", masks, 25)
    f = next(iter(open_video(tmp_path / "m.avi")))
    assert f[20, 20].min() > 200 and f[40, 50].max() < 50


def test_write_video_is_atomic(tmp_path):
    path = tmp_path / "out.avi"
    path.write_bytes(b"previous result")

    def failing():
        yield np.zeros((H, W, 3), np.uint8)
        yield np.zeros((H, W, 3), np.uint8)
        raise RuntimeError("renderer crashed")

    with pytest.raises(RuntimeError):
        write_video(path, failing(), 25)
    assert path.read_bytes() == b"previous result"
    bad = [np.zeros((H, W, 3), np.uint8), np.zeros((H, W + 2, 3), np.uint8)]
    with pytest.raises(InputError, match="frame 1: size 66x48 differs"):
        write_video(path, bad, 25)
    assert path.read_bytes() == b"previous result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.avi"]
    with pytest.raises(InputError, match="no frames"):
        write_video(tmp_path / "none.avi", [], 25)
    with pytest.raises(InputError, match="does not exist"):
        write_video(tmp_path / "nope" / "x.avi", [np.zeros((H, W, 3), np.uint8)], 25)
    with pytest.raises(InputError, match="no codec"):
        write_video(tmp_path / "x.webm", [np.zeros((H, W, 3), np.uint8)], 25)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.avi"]



def test_short_side_shrinks_the_frames_and_the_plate_alike(clip):
    full = open_video(clip)
    r = open_video(clip, short_side=H // 2)
    assert r.size == (W // 2, H // 2) and r.scale == pytest.approx(0.5)
    assert r.source_size == full.source_size
    first = next(iter(r))
    assert first.shape == (H // 2, W // 2, 3)
    # a plate is shrunk as the frames are: the first frame, decoded whole, then shrunk
    whole = next(iter(full))
    np.testing.assert_array_equal(r.plate(whole), first)
    with pytest.raises(InputError, match=f"plate.png: the background plate is 10x10, the "
                                         f"video's frames {W}x{H}: "):
        r.plate(np.zeros((10, 10, 3), np.uint8), source="plate.png")
    # turned as the frames are; a plate of the stored size named with the turn
    turned = open_video(clip, short_side=H // 2, rotate=90)
    np.testing.assert_array_equal(turned.plate(whole), next(iter(turned)))
    with pytest.raises(InputError, match=rf"the background plate is {W}x{H} \(turned 90° "
                                         rf"clockwise, as asked\), the video's frames {H}x{W}"):
        turned.plate(np.ascontiguousarray(np.rot90(whole)), source="plate.png")
    assert open_video(clip, short_side=10 * H).size == (W, H)       # never enlarged
    both = open_video(clip, short_side=H // 2, max_size=(W // 4, H))
    assert both.size == (W // 4, round(H / 4))                      # the smaller wins
    for bad in (0, -5, 2.5, True):
        with pytest.raises(InputError, match="short_side must be a whole number > 0"):
            open_video(clip, short_side=bad)


def test_rotate_turns_the_frames_after_the_metadata(clip):
    upright = next(iter(open_video(clip)))
    r = open_video(clip, rotate=90)
    assert r.size == (H, W) and r.source_size == (H, W) and r.rotation == 90
    np.testing.assert_array_equal(next(iter(r)), np.rot90(upright, k=-1))   # clockwise
    assert r.rotation == 90                                   # still, after reading
    half = open_video(clip, rotate=270, short_side=H // 2)
    assert half.size == (H // 2, W // 2)                      # turned, then shrunk
    for bad in (45, -90, 360, True):
        with pytest.raises(InputError, match="rotate must be 0, 90, 180 or 270"):
            open_video(clip, rotate=bad)


def test_rotate_adds_to_the_files_rotation_metadata(clip, tmp_path):
    stored = next(iter(open_video(clip)))
    phone = _patch_rotation(clip, tmp_path / "phone.mp4", 90)
    r = open_video(phone, rotate=90)                          # metadata 90, then 90 more
    assert r.rotation == 180 and r.size == (W, H)
    turned = next(iter(r))
    # the white block, stored top left, is bottom right after half a turn
    assert turned[-10:, -20:].min() > 200 and turned[:10, :20].max() < 100
    assert np.abs(turned.astype(int) - np.rot90(stored, 2)).mean() < 8   # mp4 re-encoded
    assert r.notes()["rotate"] == 90                         # the user's part, for result.json
    assert r.notes()["rotation_metadata"] == 90               # and the file's, applied first
    assert open_video(clip).notes()["rotation_metadata"] == 0
