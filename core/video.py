"""Video in and out: decoding files and image folders, reading masks, writing.

Frames are ``(H, W, 3) uint8`` arrays in **RGB** order (as in Blender and
numpy image libraries; OpenCV's BGR stays inside this module). A clip is read
through a :class:`VideoReader`, which streams: it holds one decoded frame at a
time, and each ``iter()`` decodes the file again from the start, so a caller
that needs two passes (background model, then segmentation) can make them
without keeping the clip in memory.

Decisions worth knowing
-----------------------
* **Rotation.** Phone videos store the sensor's landscape frames plus a
  display matrix. OpenCV 4.11's FFmpeg backend reads that matrix into
  ``CAP_PROP_ORIENTATION_META`` (degrees: 90, 180, 270) but leaves
  ``CAP_PROP_ORIENTATION_AUTO`` *off* by default (checked on 4.11.0.86: a file
  whose track matrix says 90° reports ``ORIENTATION_META == 90``,
  ``ORIENTATION_AUTO == 0`` and decodes unrotated). With ``auto_rotate=True``
  (the default) the reader turns ``ORIENTATION_AUTO`` on, after which OpenCV
  rotates the frames itself (90 → clockwise) and swaps ``FRAME_WIDTH`` /
  ``FRAME_HEIGHT``; if a backend refuses the property, the reader rotates
  with ``cv2.rotate`` by the metadata angle instead. ``auto_rotate=False``
  gives the frames as stored. ``rotate`` (90, 180, 270: degrees clockwise)
  turns the frames further, for a clip whose file does not say it was shot
  turned. ``VideoReader.rotation`` says what was applied in all.
  Images of a folder are read with ``cv2.imread``, which applies a JPEG's EXIF
  orientation itself.
* **Variable frame rate.** The registration treats video frames as evenly
  spaced. While decoding, the reader compares each frame's
  ``CAP_PROP_POS_MSEC`` timestamp step with the file's own step: ``1000 /``
  the rate the file states or, where it states none (or one above
  ``MAX_FPS``), or a ``fps`` given to the reader is more than 1 % off it, the
  median of its first timestamp steps. A given ``fps`` sets the rate the clip
  is *taken* at (and warns, naming the file, where it differs from the
  file's), never the step its timestamps are checked against. A step off by more than ``vfr_tolerance`` (a fraction of the
  file's step) is a variable frame rate (a dropped or duplicated frame, or a
  truly VFR phone clip), and so is a timestamp more than a frame (and 0.5 % of
  the time elapsed) from where the file's rate puts it (a clip at 30 fps, then
  24, whose steps all stay near the mean). By default that *warns* once
  (:class:`SportsRegWarning`, naming the file and frame) and decoding goes
  on, since the temporal alignment (§5) absorbs small timing errors;
  ``on_vfr="raise"`` makes it an :class:`InputError`. The timestamps
  seen so far are in ``VideoReader.timestamps_ms``.
* **Frame count.** ``len()`` comes from the container's frame count
  (exact for mp4/mov/avi written by FFmpeg); a container without one is
  counted once by decoding. A file that ends before its stated count warns
  and stops early.
* **Downscaling.** ``max_size=(w, h)`` shrinks frames (never enlarges) by one
  factor so they fit inside ``w × h``, and ``short_side=n`` so that their
  shorter side is at most ``n`` (both: the smaller); the aspect ratio is kept,
  because the camera model (scaled orthographic) assumes square pixels.
  ``VideoReader.scale`` is output pixels per source pixel.
"""

import os
import re
import warnings
from pathlib import Path

import cv2
import numpy as np

from .camera import Camera, scaled_size
from .checks import MAX_FPS, frame_rate
from .errors import InputError, SportsRegWarning

__all__ = ["VideoReader", "open_video", "read_masks", "write_video", "list_images", "turn",
           "turn_masks", "read_image", "exif_turn", "IMAGE_SUFFIXES", "MASK_SUFFIXES", "WORK_SHORT_SIDE"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MASK_SUFFIXES = (".png",)  # lossless only: a mask is read by its pixel values
_ROTATE_CODES = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180,
                 270: cv2.ROTATE_90_COUNTERCLOCKWISE}
# a stated rate a little off the true one (29.97 stated as 30) drifts this share of the
# time elapsed; a variable rate drifts more, and at least a whole frame
_VFR_DRIFT = 0.005
# a given fps this share off the file's is another rate, not the file's rounded
# (29.97 given as 30)
_FPS_DIFFERS = 0.01
# a file without a usable stated rate is timed by the median of this many of its
# first timestamp steps: enough to outvote a dropped or doubled frame among them
_MEDIAN_STEPS = 24
_FOURCC_BY_SUFFIX = {".mp4": "mp4v", ".mov": "mp4v", ".m4v": "mp4v", ".avi": "MJPG"}


# the last bytes of an image file read to find its format's end marker: room
# for the zero padding some writers add after it
_TAIL_BYTES = 4096
# (signature, what the file ends with, the end's name for messages)
_IMAGE_ENDS = ((b"\xff\xd8\xff", b"\xff\xd9", "a JPEG ends with the marker FF D9"),
               (b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82", "a PNG ends with an IEND chunk"))


def _cut_short(file):
    """Why an image file is cut short -> str, or None when its end marker is there
    (or its format is not known here, or it cannot be opened: decoding says so).

    libjpeg decodes a cut JPEG, grey past the cut, with only "Premature end of
    JPEG file" on stderr, and OpenCV returns that image as good."""
    try:
        with open(file, "rb") as f:
            head = f.read(8)
            size = f.seek(0, os.SEEK_END)
            f.seek(max(0, size - _TAIL_BYTES))
            tail = f.read().rstrip(b"\0")
    except OSError:
        return None
    for signature, end, why in _IMAGE_ENDS:
        if head.startswith(signature):
            if tail.endswith(end) or (end == b"\xff\xd9" and _jpeg_ends(file)):
                return None
            return why
    return None


def _jpeg_ends(file):
    """Whether a JPEG's own data ends with its EOI marker, data after it allowed
    (a phone's "motion photo" appends a movie there) -> bool."""
    try:
        with open(file, "rb") as f:
            data = f.read()
    except OSError:
        return False
    return any(marker == 0xD9 for marker, _ in _jpeg_markers(data))


def _jpeg_markers(data):
    """(marker, segment body) of a JPEG's markers in order, from after SOI, up to
    its EOI; the walk stops early at bytes that are no marker or at the data's end.

    Segments are skipped by their lengths (an EXIF thumbnail's own FF D9 lies
    inside one), and the entropy-coded data after each SOS to the next marker
    (in it FF is followed by 00 or a restart marker).
    """
    pos, n = 2, len(data)
    while pos + 1 < n:
        if data[pos] != 0xFF:
            return
        marker = data[pos + 1]
        if marker == 0xFF:                       # fill byte before a marker
            pos += 1
            continue
        if marker == 0xD9:
            yield marker, b""
            return
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:   # markers without a length
            yield marker, b""
            pos += 2
            continue
        if pos + 3 >= n:
            return
        end = pos + 2 + ((data[pos + 2] << 8) | data[pos + 3])
        yield marker, data[pos + 4:end]
        pos = end
        if marker == 0xDA:                       # scan data: to the next real marker
            while True:
                pos = data.find(b"\xff", pos)
                if pos < 0 or pos + 1 >= n:
                    return
                after = data[pos + 1]
                if after == 0x00 or 0xD0 <= after <= 0xD7:
                    pos += 2
                else:
                    break


# EXIF orientation -> the clockwise turn that shows the image upright (1, 3, 6, 8);
# 2, 4, 5 and 7 mirror it as well
_EXIF_TURNS = {1: 0, 3: 180, 6: 90, 8: 270}


def exif_turn(file):
    """The clockwise turn (0, 90, 180, 270) by which a JPEG's EXIF orientation
    shows it, as OpenCV's imread applies it -> int; 0 for a JPEG without one;
    None for an orientation that mirrors the image, or a file that is not a
    JPEG or cannot be read."""
    try:
        with open(file, "rb") as f:
            data = f.read(1 << 16)        # the EXIF block comes first and is at most 64 kB
    except OSError:
        return None
    if not data.startswith(b"\xff\xd8"):
        return None
    for marker, body in _jpeg_markers(data):
        if marker in (0xDA, 0xD9):        # image data: no EXIF before it
            break
        if marker == 0xE1 and body.startswith(b"Exif\0\0"):
            return _EXIF_TURNS.get(_tiff_orientation(body[6:]), None)
    return 0


def _tiff_orientation(tiff):
    """The Orientation tag (0x0112) of a TIFF block's first IFD -> int (1 when absent)."""
    if len(tiff) < 8 or tiff[:2] not in (b"II", b"MM"):
        return 1
    order = "little" if tiff[:2] == b"II" else "big"
    ifd = int.from_bytes(tiff[4:8], order)
    if ifd + 2 > len(tiff):
        return 1
    for k in range(int.from_bytes(tiff[ifd:ifd + 2], order)):
        entry = tiff[ifd + 2 + 12 * k:ifd + 14 + 12 * k]
        if len(entry) < 12:
            break
        if int.from_bytes(entry[:2], order) == 0x0112:
            return int.from_bytes(entry[8:10], order)
    return 1


def read_image(file, flags=cv2.IMREAD_COLOR, *, what="image"):
    """cv2.imread of an image file -> (H, W, 3) uint8 BGR, or (H, W) with a grey
    `flags`; InputError naming the
    file and `what` it is (e.g. "frame 30") where it is cut short or cannot be
    decoded."""
    why = _cut_short(file)
    if why:
        raise InputError(f"{what}: cannot read image: the file is cut short or damaged "
                         f"({why}; this one does not)", source=str(file))
    img = cv2.imread(str(file), flags)
    if img is None:
        raise InputError(f"{what}: cannot read image", source=str(file))
    return img


def _imread(file, index, flags):
    """read_image of a folder's frame `index`."""
    return read_image(file, flags, what=f"frame {index}")


def _ms(value, sign=""):
    """A time in ms for messages: one decimal, more where it is under a ms (a file
    stating 20000 fps steps 0.05 ms)."""
    return f"{value:{sign}.1f}" if abs(value) >= 1 or value == 0 else f"{value:{sign}.2g}"


def _natural_key(path):
    """Sort key so that ``f2.png`` comes before ``f10.png``."""
    parts = re.split(r"(\d+)", path.name)
    return [int(p) if p.isdigit() else p.lower() for p in parts]


def list_images(folder, suffixes=IMAGE_SUFFIXES):
    """The image files of a folder in frame order (natural name order) -> list of
    Path; hidden files (names starting with ".") are left out. InputError where
    two files have the same number (00050.jpg and 00050.png), or where the
    numbers skip (00009.png, then 00015.png: five frames missing) while the
    others go up one (or n) at a time."""
    # macOS writes an AppleDouble "._00000.png" beside each file it copies to a
    # foreign disk: metadata, not a frame
    files = sorted((p for p in Path(folder).iterdir()
                    if p.is_file() and p.suffix.lower() in suffixes
                    and not p.name.startswith(".")), key=_natural_key)
    numbers = [re.search(r"(\d+)$", p.stem) for p in files]
    if len(files) > 1 and all(numbers):
        step = np.diff([int(m.group(1)) for m in numbers])
        # natural order puts files of one number side by side
        same = np.flatnonzero(step == 0)
        if len(same):
            k = int(same[0])
            raise InputError(f"two files have the number {int(numbers[k].group(1))}: "
                             f"{files[k].name} and {files[k + 1].name}", source=str(folder))
    if len(files) > 2 and all(numbers):
        # every other frame exported (0, 2, 4, ...) is a frame rate, not a gap
        gap = np.flatnonzero(step != np.median(step))
        if len(gap):
            a, b = files[gap[0]], files[gap[0] + 1]
            raise InputError(f"the files skip from {a.name} to {b.name} (after frame "
                             f"{gap[0]}): frames are missing, and the frames after them would "
                             "be numbered and timed wrong", source=str(folder))
    return files


WORK_SHORT_SIDE = 240
"""The shorter side front ends shrink video frames to by default: the paper's
320x240, where every figure is measured (docs/MEASUREMENTS.md, "Working size":
a golf take at 1280x960 registers far worse than shrunk, tools/working_size.py)."""


def turn(image, degrees):
    """(H, W, ...) image turned clockwise by `degrees` (0, 90, 180, 270)."""
    return cv2.rotate(image, _ROTATE_CODES[degrees]) if degrees else image


def turn_masks(masks, degrees):
    """(T, H, W) masks turned clockwise by `degrees` (0, 90, 180, 270), as :func:`turn`
    turns each frame -> (T, H', W')."""
    if not degrees:
        return masks
    return np.ascontiguousarray(np.rot90(masks, k=-(degrees // 90), axes=(1, 2)))


def _fit_size(size, max_size, short_side=None):
    """Output (w, h) for a source (w, h) shrunk to fit inside max_size (w, h) and
    to a shorter side of at most short_side -> ((w, h), scale)."""
    w, h = size
    s = 1.0
    if max_size is not None:
        s = min(s, max_size[0] / w, max_size[1] / h)
    if short_side is not None:
        s = min(s, short_side / min(w, h))
    if s >= 1.0:
        return (w, h), 1.0
    return scaled_size((w, h), s), s


class VideoReader:
    """A video file or an image-sequence folder, decoded frame by frame.

    Parameters
    ----------
    path : str or path-like
        An mp4 / mov / avi (anything OpenCV's FFmpeg backend decodes) or a
        folder of png / jpg images, taken in natural name order.
    fps : float, optional
        Frame rate. Required for a folder; for a file it overrides the
        container's rate (e.g. for a file that states none, or an absurd one),
        with a warning where the file states another (more than 1 % off); the
        variable-rate check then times the frames by their own median step.
    start, stop, step : int
        Frame range in source frames, as in ``range(start, stop, step)``;
        ``stop=None`` is the end of the clip.
    max_size : (2,) int (w, h), optional
        Shrink frames to fit inside this size (aspect kept, never enlarged).
    short_side : int, optional
        Shrink frames so that their shorter side is at most this.
    auto_rotate : bool
        Apply the file's rotation metadata (see the module notes).
    rotate : {0, 90, 180, 270}
        Degrees clockwise to turn the frames by, after the metadata's turn.
    on_vfr : {"warn", "raise"}
        What an unevenly spaced timestamp does.
    vfr_tolerance : float
        Allowed deviation of a timestamp step, as a fraction of the file's own
        step (see the module notes).

    Attributes
    ----------
    source : str
        The path, as given, for messages.
    fps : float
        Rate of the yielded frames (the source rate divided by ``step``).
    source_fps : float
        The given rate, else the file's.
    file_fps : float or None
        The rate the file states, where it states one in (0, ``MAX_FPS``];
        else (and for a folder) None.
    size : (2,) int
        (w, h) of the yielded frames.
    source_size : (2,) int
        (w, h) of the decoded frames after rotation, before downscaling.
    source_frames : int
        Frames in the file (or folder), whatever range is read.
    scale : float
        ``size / source_size``.
    rotation : int
        Degrees clockwise applied to the stored frames (0, 90, 180, 270): the
        metadata's and ``rotate``.
    frame_indices : range
        Source frame numbers that iteration yields.
    timestamps_ms : list of float
        Timestamps of the source frames decoded by the last iteration.
    stopped_at : int or None
        Source frame where the last iteration's decoding stopped before the
        frames the file states (it is cut short or damaged there), else None.

    Raises
    ------
    InputError
        The path does not exist, is empty, cannot be decoded, has no frames or
        no frame rate, or (while iterating) a frame changes size, an image
        cannot be read, or the frame rate varies with ``on_vfr="raise"``.
    """

    def __init__(self, path, *, fps=None, start=0, stop=None, step=1, max_size=None,
                 short_side=None, auto_rotate=True, rotate=0, on_vfr="warn",
                 vfr_tolerance=0.25):
        self.source = str(path)
        self._path = Path(path)
        if on_vfr not in ("warn", "raise"):
            raise InputError(f"on_vfr must be 'warn' or 'raise', got {on_vfr!r}")
        if not vfr_tolerance > 0:
            raise InputError(f"vfr_tolerance must be positive, got {vfr_tolerance!r}")
        if int(step) != step or step < 1:
            raise InputError(f"step must be a positive integer, got {step!r}")
        if int(start) != start or start < 0:
            raise InputError(f"start must be a non-negative integer, got {start!r}")
        if stop is not None and (int(stop) != stop or stop < 0):
            raise InputError(f"stop must be a non-negative integer or None, got {stop!r}")
        if max_size is not None:
            max_size = tuple(int(v) for v in max_size)
            if len(max_size) != 2 or min(max_size) < 1:
                raise InputError(f"max_size must be (w, h) > 0, got {max_size!r}")
        if short_side is not None and (isinstance(short_side, bool) or short_side < 1
                                       or int(short_side) != short_side):
            raise InputError(f"short_side must be a whole number > 0, got {short_side!r}")
        if fps is not None:
            frame_rate("fps", fps)
        if rotate not in (0, 90, 180, 270) or isinstance(rotate, bool):
            raise InputError(f"rotate must be 0, 90, 180 or 270 (degrees clockwise), got "
                             f"{rotate!r}")
        self._turn = int(rotate)
        self._auto_rotate = bool(auto_rotate)
        self._on_vfr = on_vfr
        self._vfr_tolerance = float(vfr_tolerance)
        self._max_size = max_size
        self.timestamps_ms = []
        self.stopped_at = None
        self.variable_rate_from = None   # the first frame whose timestamp strays
        self.file_fps = None
        self._timing_fps = None
        self._said = set()      # warnings given: a clip read again is not warned of again

        if not self._path.exists():
            raise InputError("no such file or folder", source=self.source)
        if self._path.is_dir():
            self._files = list_images(self._path)
            if not self._files:
                raise InputError("folder holds no png/jpg images", source=self.source)
            if fps is None:
                raise InputError("an image folder has no frame rate: pass fps (--fps on the "
                                 "command line)", source=self.source)
            first = self._turned(self._read_image(self._files[0], 0))
            count = len(self._files)
            self.source_fps = float(fps)
            self.rotation = self._turn
            self.source_size = (first.shape[1], first.shape[0])
        else:
            self._files = None
            if self._path.stat().st_size == 0:
                raise InputError("empty file (0 bytes)", source=self.source)
            cap = self._open_capture()
            try:
                native = cap.get(cv2.CAP_PROP_FPS)
                count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
                ok, first = cap.read()
                if not ok or first is None:
                    raise InputError("no frame could be decoded (frame 0)", source=self.source)
                first = self._turned(self._rotate(first))
                if count <= 0:
                    count = 1
                    while cap.grab():
                        count += 1
            finally:
                cap.release()
            if np.isfinite(native) and 0 < native <= MAX_FPS:
                self.file_fps = float(native)
            self._timing_fps = self.file_fps      # the rate the frames' timestamps keep
            if fps is not None:
                self.source_fps = float(fps)
                # no word where the file's rate is absent or absurd: the given one
                # is then the one asked for, not a second opinion
                if (self.file_fps is not None
                        and abs(self.source_fps - self.file_fps) > _FPS_DIFFERS * self.file_fps):
                    # the file's rate is then in doubt (a field rate, a container's
                    # timebase): its frames' own steps time them, as with none stated
                    self._timing_fps = None
                    # stacklevel: the caller of open_video
                    warnings.warn(f"{self.source}: a frame rate of {self.source_fps:g} fps "
                                  f"was given, the file states {self.file_fps:g} fps: the "
                                  f"clip is taken as {self.source_fps:g} fps",
                                  SportsRegWarning, stacklevel=3)
            elif self.file_fps is not None:
                self.source_fps = self.file_fps
            elif np.isfinite(native) and native > MAX_FPS:
                raise InputError(f"the file states {native:g} frames per second, above "
                                 f"{MAX_FPS:g}: pass the true rate (--fps on the command line)",
                                 source=self.source)
            else:
                raise InputError("the file states no frame rate: pass fps (--fps on the command "
                                 "line)", source=self.source)
            self.source_size = (first.shape[1], first.shape[0])
        self.source_frames = count
        self.frame_indices = range(start, count if stop is None else min(stop, count), step)
        self.fps = self.source_fps / step
        self.size, self.scale = _fit_size(self.source_size, max_size, short_side)

    # -- opening ---------------------------------------------------------------
    def _open_capture(self):
        cap = cv2.VideoCapture(self.source)
        if not cap.isOpened():
            cap.release()
            raise InputError("cannot be decoded as a video (unsupported or damaged)",
                             source=self.source)
        meta = int(round(cap.get(cv2.CAP_PROP_ORIENTATION_META) or 0)) % 360
        self._manual_rotation = 0
        self.rotation = self._turn
        if self._auto_rotate and meta in _ROTATE_CODES:
            self.rotation = (meta + self._turn) % 360
            cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)
            if cap.get(cv2.CAP_PROP_ORIENTATION_AUTO) != 1:
                self._manual_rotation = meta
        elif not self._auto_rotate:
            cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 0)
        return cap

    def _rotate(self, bgr):
        if self._manual_rotation:
            return turn(bgr, self._manual_rotation)
        return bgr

    def _turned(self, bgr):
        return turn(bgr, self._turn)

    def _read_image(self, file, index):
        return _imread(file, index, cv2.IMREAD_COLOR)

    def notes(self):
        """What result.json's video block says of this reader -> dict (see
        :func:`.report.result_dict`): where decoding stopped short and where the
        frame rate turned out variable (after an iteration; frames are taken as
        evenly spaced), the frames' own size, the user's turn and the turn of the
        file's rotation metadata that was applied before it: for an image
        folder, the EXIF orientation of its first JPEG, which OpenCV applies as
        it reads it (None when that mirrors the image, or for other images)."""
        return {"decoding_stopped_at": self.stopped_at,
                "variable_rate_from": self.variable_rate_from,
                "source_size": [int(v) for v in self.source_size], "rotate": self._turn,
                "rotation_metadata": (exif_turn(self._files[0]) if self._files is not None
                                      else (self.rotation - self._turn) % 360)}

    def plate(self, image, source=None):
        """(H, W, 3) background plate of the same camera, as a player shows the video
        (the file's rotation metadata applied, ``rotate`` not) -> turned by
        ``rotate`` as the frames are and shrunk to ``size``; source : its file, for
        the message, which names both turns when the sizes differ."""
        image = turn(image, self._turn)
        h, w = image.shape[:2]
        if (w, h) != tuple(self.source_size):
            meta = (self.rotation - self._turn) % 360
            raise InputError(
                f"the background plate is {w}x{h}"
                + (f" (turned {self._turn}° clockwise, as asked)" if self._turn else "")
                + f", the video's frames {self.source_size[0]}x{self.source_size[1]}"
                + (f" (turned {meta}° by the file's rotation metadata)" if meta else "")
                + ": the plate must be a frame of the same camera, at the video's size",
                source=source)
        return self._to_size(image)

    def shrink_camera(self, camera):
        """A core Camera of the video's own frames (``source_size``) -> the same view
        at ``size``; a camera of any other size is returned as it is."""
        if tuple(camera.size) != tuple(self.source_size) or self.scale == 1.0:
            return camera
        return camera.scaled(self.scale)

    def source_camera(self, camera):
        """A core Camera at ``size`` -> the same view in the video's own frames
        (``source_size``), the inverse of :meth:`shrink_camera`; a camera of any
        other size is returned as it is."""
        if tuple(camera.size) != tuple(self.size) or self.scale == 1.0:
            return camera
        c = camera.scaled(1.0 / self.scale)
        return Camera(c.azimuth, c.elevation, c.scale, c.offset, tuple(self.source_size))

    # -- iteration ---------------------------------------------------------------
    def __len__(self):
        return len(self.frame_indices)

    def __repr__(self):
        return (f"VideoReader({self.source!r}, frames={len(self)}, fps={self.fps:g}, "
                f"size={self.size})")

    def _finish(self, bgr, index):
        bgr = self._turned(bgr)
        h, w = bgr.shape[:2]
        if (w, h) != self.source_size:
            raise InputError(
                f"frame {index}: size {w}x{h} differs from {self.source_size[0]}x"
                f"{self.source_size[1]} of frame 0 (frames must not change size)",
                source=self.source if self._files is None else str(self._files[index]))
        return cv2.cvtColor(self._to_size(bgr), cv2.COLOR_BGR2RGB)

    def _to_size(self, image):
        """An image of ``source_size`` resampled to ``size``: the one rule for the
        frames and whatever must line up with them."""
        if self.size == self.source_size:
            return image
        return cv2.resize(image, self.size, interpolation=cv2.INTER_AREA)

    def __iter__(self):
        """Yield the frames of ``frame_indices``, each ``(H, W, 3) uint8`` RGB."""
        if self._files is not None:
            for i in self.frame_indices:
                yield self._finish(self._read_image(self._files[i], i), i)
            return
        yield from self._iter_capture()

    def _say(self, message, stacklevel=4):
        if message not in self._said:
            self._said.add(message)
            # stacklevel: the code iterating the reader (through __iter__)
            warnings.warn(message, SportsRegWarning, stacklevel=stacklevel)

    def _iter_capture(self):
        wanted = self.frame_indices
        if len(wanted) == 0:
            return
        cap = self._open_capture()
        self.timestamps_ms = []
        self.stopped_at = None
        # the file's own step, not that of a given fps: a 30 fps file taken as 60
        # still has its frames 33.3 ms apart
        step_ms = None if self._timing_fps is None else 1000.0 / self._timing_fps
        checked = 0             # frames 1..checked have had their timing checked
        try:
            last = wanted[-1]
            for i in range(last + 1):
                take = i >= wanted.start and (i - wanted.start) % wanted.step == 0
                ok = cap.grab()
                if not ok:
                    self.stopped_at = i
                    self._say(f"{self.source}: decoding stopped at frame {i}, before the "
                              f"{self.source_frames} frames the file states (it is cut short "
                              f"or damaged there); frames {i} on are left out")
                    break
                self.timestamps_ms.append(cap.get(cv2.CAP_PROP_POS_MSEC))
                if checked is not None:
                    if step_ms is None and i == _MEDIAN_STEPS:
                        step_ms = self._median_step()
                    if step_ms is not None:
                        # a median step found only now checks the frames before it too
                        found = self._stray(range(checked + 1, i + 1), step_ms)
                        checked = i if found is None else None     # said once a pass
                        self._vfr(found)
                if take:
                    ok, bgr = cap.retrieve()
                    if not ok or bgr is None:
                        raise InputError(f"frame {i}: cannot be decoded", source=self.source)
                    yield self._finish(self._rotate(bgr), i)
            if checked is not None and step_ms is None:      # fewer frames than _MEDIAN_STEPS
                step_ms = self._median_step()
                if step_ms is not None:
                    self._vfr(self._stray(range(1, len(self.timestamps_ms)), step_ms))
        finally:
            cap.release()

    def _median_step(self):
        """Median step of the timestamps so far (ms) -> float, or None where they
        do not advance (there is no timing to check against)."""
        steps = np.diff(np.asarray(self.timestamps_ms, float))
        steps = steps[np.isfinite(steps)]
        step = float(np.median(steps)) if len(steps) else 0.0
        return step if step > 0 else None

    def _stray(self, frames, step_ms):
        """The first of `frames` whose timestamp strays from an even `step_ms` ->
        (frame, message), or None."""
        ts = self.timestamps_ms
        rate = (f"{self._timing_fps:g} fps" if self._timing_fps is not None else
                f"{1000 / step_ms:.4g} fps by the median step")
        for i in frames:
            dt = ts[i] - ts[i - 1]
            if not np.isfinite(dt):
                continue
            # a rate that changes part way (30 fps, then 24) keeps every step
            # near the mean one but strays from where an even rate puts it
            drift = ts[i] - ts[0] - i * step_ms
            if abs(dt - step_ms) > self._vfr_tolerance * step_ms:
                return i, (f"frame {i}: timestamp step {_ms(dt)} ms where {_ms(step_ms)} ms "
                           f"({rate}) was expected: variable frame rate")
            if abs(drift) > max(step_ms, _VFR_DRIFT * i * step_ms):
                return i, (f"frame {i}: timestamp {_ms(drift, '+')} ms from where {rate} "
                           "puts it: variable frame rate")
        return None

    def _vfr(self, found):
        """Warn of (or, with on_vfr="raise", refuse) a stray timestamp from _stray."""
        if found is None:
            return
        i, msg = found
        if self._on_vfr == "raise":
            raise InputError(msg, source=self.source)
        self.variable_rate_from = i
        # stacklevel: the code iterating the reader (through __iter__)
        self._say(f"{self.source}: {msg}; frames are treated as evenly spaced", stacklevel=5)


def open_video(path, *, fps=None, start=0, stop=None, step=1, max_size=None, short_side=None,
               auto_rotate=True, rotate=0, on_vfr="warn", vfr_tolerance=0.25):
    """Open a video file or image folder for streaming; see :class:`VideoReader`."""
    return VideoReader(path, fps=fps, start=start, stop=stop, step=step, max_size=max_size,
                       short_side=short_side, auto_rotate=auto_rotate, rotate=rotate,
                       on_vfr=on_vfr, vfr_tolerance=vfr_tolerance)


def _mask_plane(img, file):
    """A mask image of any channel layout -> (H, W) array of its values."""
    if img.ndim == 2:
        return img
    if img.shape[2] == 4:
        colour = img[..., :3]
        if colour.min() == colour.max():          # flat colour, shape in alpha
            return img[..., 3]
        img = colour
    if not (np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 1], img[..., 2])):
        raise InputError("mask must be grey (0 = background, 255 = person), "
                         "got a coloured image", source=str(file))
    return img[..., 0]


def read_masks(folder, *, size=None, count=None):
    """Read a folder of mask images into a stack of boolean masks.

    Parameters
    ----------
    folder : str or path-like
        png files (natural name order), 0 = background, 255 = person. 16-bit
        and RGBA files are accepted; a pixel is person where its value is at
        least half the type's maximum (so anti-aliased edges split evenly).
    size : (2,) int (w, h), optional
        Required image size, e.g. the video's.
    count : int, optional
        Required number of masks, e.g. the video's frame count.

    Returns
    -------
    (T', H, W) ndarray of bool

    Raises
    ------
    InputError
        No png files, a file that cannot be read or is coloured, a mask whose
        size differs from ``size`` or from the first mask (naming the file), or
        a number of masks other than ``count`` (naming the folder).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of mask images", source=str(folder))
    files = list_images(folder, MASK_SUFFIXES)
    if not files:
        raise InputError("folder holds no png masks", source=str(folder))
    if count is not None and len(files) != count:
        raise InputError(f"{len(files)} masks where {count} frames were expected",
                         source=str(folder))
    want = None if size is None else (int(size[0]), int(size[1]))
    masks = None
    for t, file in enumerate(files):
        img = _imread(file, t, cv2.IMREAD_UNCHANGED)
        plane = _mask_plane(img, file)
        got = (plane.shape[1], plane.shape[0])
        if want is None:
            want = got
        if got != want:
            raise InputError(f"frame {t}: mask is {got[0]}x{got[1]}, expected "
                             f"{want[0]}x{want[1]}", source=str(file))
        if masks is None:
            masks = np.empty((len(files), want[1], want[0]), dtype=bool)
        half = (np.iinfo(plane.dtype).max + 1) // 2 if plane.dtype.kind in "ui" else 0.5
        masks[t] = plane >= half
    return masks


def write_video(path, frames, fps, *, fourcc=None):
    """Write frames to a video file atomically (a temporary file, then a rename).

    Parameters
    ----------
    path : str or path-like
        Output file; the suffix picks the container (.mp4/.mov: MPEG-4 part 2,
        .avi: Motion-JPEG), unless ``fourcc`` is given.
    frames : iterable of (H, W, 3) uint8 RGB or (H, W) bool / uint8
        All of one size; masks are written white on black.
    fps : float
        Frame rate of the file.
    fourcc : str, optional
        Four-character codec code, e.g. ``"MJPG"``, or ``"FFV1"`` (lossless, in .avi).

    Returns
    -------
    int
        Number of frames written.

    Raises
    ------
    InputError
        No frames, a frame of another size or layout (naming the frame), or
        a file OpenCV cannot open for writing. The target is left untouched.
    """
    path = Path(path)
    frame_rate("fps", fps)
    code = fourcc or _FOURCC_BY_SUFFIX.get(path.suffix.lower())
    if code is None or len(code) != 4:
        raise InputError(f"no codec known for suffix {path.suffix!r}: pass fourcc",
                         source=str(path))
    if not path.parent.is_dir():
        raise InputError(f"folder {str(path.parent)!r} does not exist", source=str(path))
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    writer = None
    n = 0
    try:
        for t, frame in enumerate(frames):
            frame = np.asarray(frame)
            if frame.ndim == 2:
                grey = frame.astype(np.uint8) * 255 if frame.dtype == bool else frame
                frame = np.repeat(grey[..., None].astype(np.uint8), 3, axis=2)
            if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
                raise InputError(f"frame {t}: expected (H, W, 3) uint8 or a mask, got "
                                 f"{frame.dtype} {frame.shape}", source=str(path))
            h, w = frame.shape[:2]
            if writer is None:
                size = (w, h)
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*code),
                                         float(fps), size)
                if not writer.isOpened():
                    raise InputError(f"OpenCV cannot write codec {code!r} here",
                                     source=str(path))
            elif (w, h) != size:
                raise InputError(f"frame {t}: size {w}x{h} differs from {size[0]}x{size[1]}"
                                 " of frame 0", source=str(path))
            writer.write(cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR))
            n += 1
        if writer is None:
            raise InputError("no frames to write", source=str(path))
        writer.release()
        writer = None
        os.replace(tmp, path)
    finally:
        if writer is not None:
            writer.release()
        if tmp.exists():
            tmp.unlink()
    return n
