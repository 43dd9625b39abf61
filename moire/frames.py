"""Camera frames from video files, image folders, image lists, TIFF and HDF5 stacks.

Every source is read *sequentially* and *streamed*: iterating a
:class:`FrameSource` decodes one frame at a time, so memory does not grow with
the length of the movie. Frames come out as 2-D ``float32`` arrays of raw code
values (colour is converted to luminance, ITU-R BT.601 weights), indexed
``[y, x]`` like every image of the project.

Sources (``open_frames(sources)``):

* a video file (anything OpenCV's FFmpeg backend decodes). OpenCV's seeking
  and frame counts are unreliable for many containers, so a video is only ever
  read from its start, frame after frame; :attr:`FrameSource.n_frames` is
  ``None`` for a video until it has been read to its end once;
* a folder of images (PNG, TIFF, JPEG, BMP), or a list of image files; both
  are sorted *numerically* by the numbers in their names (``img_2.tif`` before
  ``img_10.tif``), not lexically, because shell globs sort lexically;
* multi-page TIFF stacks (tifffile), alone or in a list: their pages are
  frames, in order;
* an HDF5 stack (``.h5``, ``.hdf5``): a dataset of shape ``[t, y, x]`` (or
  ``[t, y, x, channel]``), read one frame at a time with h5py. Name it as
  ``file.h5:/group/dataset``; without a name the file's only 3-D or 4-D
  numeric dataset is taken (several: name one). The frame rate comes from
  an attribute ``fps`` or ``frame_rate`` (Hz) of the dataset or the file,
  if there is one.

Bit depth and full scale: 8-bit data has full scale 255, 16-bit data 65535.
Many scientific cameras write 12-bit samples into 16-bit containers; when the
first frame of a 16-bit source has no code above 4095, the source is taken as
12-bit (full scale 4095). That guess is wrong only for a 16-bit camera whose
first frame is very dim; pass ``bit_depth=16`` (or 12) to :func:`open_frames`
to state it. The full scale is what saturation detection
(:mod:`moire.defects`) compares against.

Bad input raises :class:`moire.movie.InputError` with a one-line reason:
missing files, an empty folder, an unreadable or truncated video, frames of
another size, a reference-frame index beyond the movie, an ROI outside the
frame.
"""

from __future__ import annotations

import logging
import os
import re
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from moire.movie import InputError

__all__ = [
    "HDF5_SUFFIXES",
    "IMAGE_SUFFIXES",
    "FrameSource",
    "Roi",
    "open_frames",
    "read_image",
    "numeric_sort",
    "fill_unmeasured",
    "frame_numbering",
    "parse_frame_range",
    "reference_from_frames",
    "stray_note",
    "to_gray",
]

#: File name endings read as still images (case-insensitive).
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")
_TIFF_SUFFIXES = (".tif", ".tiff")
#: File name endings read as HDF5 frame stacks.
HDF5_SUFFIXES = (".h5", ".hdf5", ".hdf")

# ITU-R BT.601 luma weights, the ones OpenCV's BGR2GRAY uses.
_LUMA_RGB = np.array([0.299, 0.587, 0.114], dtype=np.float32)

_DIGITS = re.compile(r"(\d+)")


def numeric_sort(paths: Iterable[str | os.PathLike]) -> list[str]:
    """Sort file names by their numbers, not lexically (``img_2`` before ``img_10``).

    The key splits each base name into text and digit runs and compares digit
    runs as integers, so names that differ only in their numeric suffix come
    out in frame order whatever their zero padding. Files of different folders
    are sorted by folder first, in the same way (``part2/`` before ``part10/``),
    so that a list of two folders' frames keeps each folder's frames together
    (keyed on the base name alone, ``part1/frame_1`` fell between
    ``part2/frame_0`` and ``part2/frame_1``).

    Parameters
    ----------
    paths : iterable of path-like
        File names.

    Returns
    -------
    list of str
        The same names, sorted.
    """

    def runs(text: str) -> tuple:
        parts = _DIGITS.split(text)
        # (text, number) pairs; the number compares as an integer
        return tuple((parts[i].lower(), int(parts[i + 1]) if i + 1 < len(parts) else -1)
                     for i in range(0, len(parts), 2))

    def key(p: str) -> tuple:
        # the full path breaks ties so that the order is total and reproducible
        return (runs(os.path.dirname(os.path.abspath(p))), runs(os.path.basename(p)), p)

    return sorted((os.fspath(p) for p in paths), key=key)


def to_gray(img: np.ndarray, channel_order: str = "rgb") -> np.ndarray:
    """Convert an image to a 2-D float32 array of code values.

    Parameters
    ----------
    img : ndarray
        ``[y, x]`` grayscale or ``[y, x, c]`` colour (c = 3 or 4; alpha is
        dropped), any integer or float dtype.
    channel_order : {"rgb", "bgr"}
        Order of the colour channels (OpenCV decodes to BGR).

    Returns
    -------
    ndarray of float32, shape [y, x]
        Luminance (BT.601 weights) in the input's code units.
    """
    a = np.asarray(img)
    if a.ndim == 2:
        return a.astype(np.float32, copy=False)
    if a.ndim == 3 and a.shape[2] in (1, 3, 4):
        if a.shape[2] == 1:
            return a[:, :, 0].astype(np.float32)
        w = _LUMA_RGB if channel_order == "rgb" else _LUMA_RGB[::-1]
        return np.tensordot(a[:, :, :3].astype(np.float32), w, axes=([2], [0])).astype(np.float32)
    raise InputError(f"cannot use an image of shape {a.shape} as a grayscale frame")


class _TiffWarnings(logging.Handler):
    """Collects what tifffile logs (it warns, on stderr, of a page chain cut off by a truncated
    file, and reads on with the pages before it)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@contextmanager
def _open_tiff(path: str, check: bool = True):
    """``tifffile.TiffFile(path)``, or :class:`InputError` (one line, no warning printed) when the
    file is unreadable or, with ``check``, cut off (all its pages are then read once: a
    :class:`FrameSource` checks a stack when it is opened, not at every page it reads)."""
    import tifffile

    log = logging.getLogger("tifffile")
    catch = _TiffWarnings()
    log.addHandler(catch)
    propagate, log.propagate = log.propagate, False
    try:
        try:
            tf = tifffile.TiffFile(path)
            n = len(tf.pages) if check else -1
        except Exception as exc:
            raise InputError(f"cannot read TIFF file {path}: {exc}".splitlines()[0]) from None
    finally:
        log.removeHandler(catch)
        log.propagate = propagate
    with tf:
        if check:
            size = os.path.getsize(path)
            if catch.messages or any(max((o + c for o, c in zip(tf.pages[k].dataoffsets, tf.pages[k].databytecounts)),
                                         default=0) > size for k in range(n)):
                why = catch.messages[0] if catch.messages else "page data past the end of the file"
                raise InputError(f"TIFF file {path} is cut off after {n} page(s) (truncated? {why})".splitlines()[0])
            if not n:
                raise InputError(f"TIFF file has no pages: {path}")
        yield tf


def _tiff_page(tf, path: str, index: int) -> np.ndarray:
    """Page ``index`` of the open TIFF ``tf`` (of file ``path``) as its native array.

    tifffile decodes uncompressed, Deflate and PackBits pages itself; for the compressions it
    leaves to the optional imagecodecs package (LZW, which OpenCV and many camera programs
    write by default, JPEG, ...) the page is decoded by OpenCV's libtiff instead.
    """
    try:
        arr = tf.pages[index].asarray()
    except ValueError as exc:
        if "imagecodecs" not in str(exc):
            raise
        import cv2

        ok, mats = cv2.imreadmulti(path, start=index, count=1, flags=cv2.IMREAD_UNCHANGED)
        if not ok or not mats:
            raise InputError(f"cannot decode page {index} of {path} ({exc})".splitlines()[0]) from None
        arr = mats[0]
        return arr[:, :, 2::-1] if arr.ndim == 3 and arr.shape[2] >= 3 else arr  # BGR(A) -> RGB
    if arr.ndim == 3 and arr.shape[0] in (3, 4) and arr.shape[2] not in (3, 4):
        arr = np.moveaxis(arr, 0, -1)  # planar RGB
    return arr


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_damage(data: bytes) -> str | None:
    """Why the bytes of a PNG file are not a whole, intact PNG (None if they are).

    Walks the chunks up to IEND and checks each one's CRC-32 (zlib's), so that a cut-off or
    corrupted file is refused with one line before libpng decodes it and prints its own error on
    stderr. About a millisecond per megabyte.
    """
    import zlib

    if not data.startswith(_PNG_SIGNATURE):
        return "not a PNG signature"
    pos = len(_PNG_SIGNATURE)
    while pos + 12 <= len(data):
        n = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        end = pos + 8 + n
        if end + 4 > len(data):
            break
        if zlib.crc32(data[pos + 4:end]) != int.from_bytes(data[end:end + 4], "big"):
            return f"CRC error in its {kind.decode('latin-1')!r} chunk at byte {pos}"
        if kind == b"IEND":
            return None
        pos = end + 4
    return "truncated PNG, no IEND chunk"


def _read_raw(path: str) -> np.ndarray:
    """Decode one still image to its native array (TIFF: first page)."""
    if not os.path.isfile(path):
        raise InputError(f"no such image file: {path}")
    low = path.lower()
    try:
        if low.endswith(_TIFF_SUFFIXES):
            with _open_tiff(path) as tf:
                return _tiff_page(tf, path, 0)
        import cv2

        if low.endswith(".png"):
            with open(path, "rb") as f:
                data = f.read()
            damage = _png_damage(data)
            if damage:
                # caught here, before libpng prints its own error on stderr
                raise InputError(f"cannot decode image ({damage}): {path}")
            arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        else:
            arr = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if arr is None:
            raise InputError(f"cannot decode image: {path}")
        if arr.ndim == 3:
            arr = arr[:, :, 2::-1] if arr.shape[2] >= 3 else arr  # BGR(A) -> RGB
        return arr
    except InputError:
        raise
    except Exception as exc:  # tifffile / OpenCV raise many types on corrupt files
        raise InputError(f"cannot read image {path}: {type(exc).__name__}: {exc}".splitlines()[0]) from None


def read_image(path: str | os.PathLike, like: "FrameSource | None" = None) -> np.ndarray:
    """Read one still image (PNG, TIFF, JPEG, BMP) as a 2-D float32 array.

    Parameters
    ----------
    path : path-like
        Image file. For a multi-page TIFF only the first page is read.
    like : FrameSource, optional
        The movie the image goes with (a reference, a plate). An image stored
        with another sample type than the movie's frames (a 16-bit TIFF still
        beside an 8-bit video, say) is brought to the frames' code scale: its
        codes times ``like.full_scale / own full scale`` (its own from its
        type, 12-bit for 16-bit data up to 4095 as in the module docstring).
        The same type as the frames keeps its codes: one camera, one scale.

    Returns
    -------
    ndarray of float32, shape [y, x]
        Code values (luminance for colour images), on ``like``'s scale if given.

    Raises
    ------
    InputError
        Missing or undecodable file.
    """
    raw = _read_raw(os.fspath(path))
    g = to_gray(raw)
    if like is not None and getattr(like, "depth_stated", False) and np.dtype(raw.dtype) == like.dtype and \
            raw.size and int(raw.max()) > like.full_scale:
        raise InputError(_above_stated(int(like.bit_depth), os.path.basename(os.fspath(path)), int(raw.max()),
                                       raw.dtype))
    if like is not None and np.dtype(raw.dtype) != like.dtype:
        _, own = _depth_of(np.dtype(raw.dtype), raw, None)
        g = g * np.float32(like.full_scale / own)
    return g


def fill_unmeasured(image: np.ndarray, window_px: int = 9) -> tuple[np.ndarray, np.ndarray | None, int]:
    """Pixels that hold no measurement (NaN or infinite) filled, and the holes to mask.

    Float frames out of a flat-field or dark-frame correction mark dead pixels NaN; one NaN spreads
    over the whole frame in a Fourier transform (QA qa11 F2: every frame holding one was NaN, a
    reference holding one had "no fringes"). An isolated NaN pixel (no other among its 8
    neighbours) takes the mean of the pair of opposite neighbours that differ least, of the four
    pairs (axes and diagonals): the pair closest to the fringe line through it, so the fill misses
    the grid by at most about ``(1 - cos(2 pi / period))`` of the fringe amplitude (0.19 at 10 px),
    and the band-pass turns that into a phase error below 0.01 rad - less than masking it would cost
    (the quality mask's margin: about two fringe periods around it, so that a sensor with 0.1 % dead
    pixels would lose every frame). Larger holes are filled with the mean of the finite pixels
    around them, only to keep the transform finite, and returned as unmeasured: the pipeline masks
    them as it masks dead pixels.

    Parameters
    ----------
    image : ndarray [y, x]
        Code values.
    window_px : int
        Side of the window whose finite pixels fill a hole (doubled until every hole is filled;
        an image with no finite pixel is filled with 0).

    Returns
    -------
    filled : ndarray of float32 [y, x]
        ``image`` itself (as float32) when every pixel is finite.
    holes : ndarray of bool [y, x] or None
        The NaN pixels that are not isolated (unmeasured); None when there are none.
    n_isolated : int
        Isolated NaN pixels filled from their neighbours.
    """
    import cv2

    src = np.asarray(image)
    a = src.astype(np.float32, copy=False)
    # integer codes hold no NaN: no pass over the frame (this runs on every frame, and again in the
    # defect detector)
    if src.dtype.kind in "biu" or np.isfinite(a.sum(dtype=np.float64)):
        return a, None, 0
    bad = ~np.isfinite(a)
    if not bad.any():  # (the sum overflowed)
        return a, None, 0
    nb = cv2.filter2D(bad.view(np.uint8), -1, np.ones((3, 3), np.float32), borderType=cv2.BORDER_CONSTANT)
    lone = bad & (nb == 1)
    out = np.where(bad, np.float32(0.0), a).astype(np.float32)
    if lone.any():
        pad = np.pad(np.where(bad, np.float32(np.nan), a), 1, mode="reflect")
        ys, xs = np.nonzero(lone)
        best = np.full(ys.size, np.inf, np.float32)
        val = np.zeros(ys.size, np.float32)
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            p, q = pad[ys + 1 + dy, xs + 1 + dx], pad[ys + 1 - dy, xs + 1 - dx]
            d = np.abs(p - q)
            take = d < best  # (False for NaN: a border pixel's reflected hole)
            best[take], val[take] = d[take], 0.5 * (p[take] + q[take])
        out[ys, xs] = val
    holes = bad & ~lone
    if not holes.any():
        return out, None, int(lone.sum())
    good = (~holes).astype(np.float32)
    vals = np.where(holes, np.float32(0.0), out).astype(np.float32)
    todo = holes.copy()
    w = max(3, int(window_px) | 1)
    while todo.any() and good.any():
        num = cv2.blur(vals, (w, w), borderType=cv2.BORDER_REFLECT)
        den = cv2.blur(good, (w, w), borderType=cv2.BORDER_REFLECT)
        ok = todo & (den > 1e-6)
        out[ok] = num[ok] / den[ok]
        todo &= ~ok
        if w > 2 * max(a.shape):
            break
        w = 2 * w + 1
    out[todo] = 0.0
    return out, holes, int(lone.sum())


def _bits_text(dtype: np.dtype) -> str:
    """'8-bit integer', '32-bit float', ... (for messages)."""
    kind = "float" if np.issubdtype(dtype, np.floating) else "integer"
    return f"{8 * np.dtype(dtype).itemsize}-bit {kind}"


def _above_stated(bit_depth: int, what: str, top: int, dtype: np.dtype) -> str:
    """The refusal of a stated bit depth that an image's codes exceed."""
    fits = next((b for b in (8, 10, 12, 14, 16) if top <= 2**b - 1), None)
    fix = f"give --bit-depth {fits} or leave it out" if fits else "leave --bit-depth out"
    return (f"--bit-depth {bit_depth}: {what} holds codes up to {top}, above {2**bit_depth - 1} "
            f"({_bits_text(dtype)} samples); {fix}")


def _depth_of(dtype: np.dtype, first: np.ndarray | None, bit_depth: int | None) -> tuple[int | None, float]:
    """Bits per sample and full-scale code of a source (see the module docstring)."""
    if bit_depth is not None:
        if bit_depth not in (8, 10, 12, 14, 16):
            raise InputError(f"bit depth must be 8, 10, 12, 14 or 16, got {bit_depth}")
        top = 2**bit_depth - 1
        if first is not None and first.size and np.issubdtype(dtype, np.integer) and int(first.max()) > top:
            # QA qa11 F3: every pixel above the stated full scale was 'saturated', the movie NaN, exit 0
            raise InputError(_above_stated(bit_depth, "the first frame", int(first.max()), dtype))
        return bit_depth, float(top)
    if dtype == np.uint8 or dtype == np.int8:
        return 8, 255.0
    if dtype == np.uint16 or dtype == np.int16:
        if first is not None and first.size and int(first.max()) <= 4095:
            return 12, 4095.0
        return 16, 65535.0
    if np.issubdtype(dtype, np.floating):
        # Float images carry no code range; 1.0 is the usual normalised full scale,
        # otherwise the first frame's maximum is the best guess available.
        top = float(np.nanmax(first)) if first is not None and first.size else 1.0
        return None, 1.0 if top <= 1.0 else top
    if np.issubdtype(dtype, np.integer):
        bits = np.iinfo(dtype).bits
        return bits, float(np.iinfo(dtype).max)
    raise InputError(f"unsupported sample type {dtype}")


@dataclass(frozen=True)
class _Item:
    """One entry of an image sequence: a file and a page in it."""

    path: str
    page: int


class FrameSource:
    """A sequential, streaming source of 2-D float32 grayscale frames.

    Build it with :func:`open_frames`. Iterating yields the frames in order,
    one at a time; every iteration starts again from the first frame.

    Attributes
    ----------
    kind : {"video", "images", "hdf5"}
        How the frames are stored ("images" covers folders, lists and
        multi-page TIFF stacks; "hdf5" a dataset of an HDF5 file).
    shape : tuple of int
        ``(ny, nx)`` of every frame.
    dtype : numpy.dtype
        Sample type as stored (frames are always returned as float32).
    bit_depth : int or None
        Bits per sample (12 for 12-bit data in 16-bit containers); None for
        float data.
    full_scale : float
        Largest code value the sensor can produce (saturation level).
    depth_guessed : bool
        12 bits were guessed from a 16-bit first frame with no code above 4095 (a frame
        with a higher code is then refused, naming ``bit_depth``).
    fps : float or None
        Frame rate from the video container or the HDF5 attributes; None for
        images or when the file gives none.
    n_frames : int or None
        Number of frames; None for a video until it has been read to its end.
    name : str
        The source as given, for messages.
    excluded : tuple of str
        Image files of the given folders or lists left out because they were named in
        ``open_frames(..., exclude=...)`` (the reference and plate images kept beside the frames).
    strays : tuple of (int, str, str)
        ``(frame index, file, the others' pattern)`` for each file of a folder whose name does not
        follow the numbered pattern most of the folder's images share (``dark.png`` among
        ``f_000.png ... f_011.png``, read as frame 12): kept as frames, for a note (:func:`stray_note`).
    """

    def __init__(self, kind: str, name: str, *, items: Sequence[_Item] = (), video: str | None = None,
                 stack: tuple[str, str] | None = None, bit_depth: int | None = None, strict: bool = True,
                 excluded: Sequence[str] = (), strays: Sequence[tuple[int, str, str]] = ()) -> None:
        self.kind = kind
        self.name = name
        self.excluded: tuple[str, ...] = tuple(excluded)
        self.strays: tuple[tuple[int, str, str], ...] = tuple(strays)
        self._items = tuple(items)
        self._video = video
        self._stack = stack
        self._strict = strict
        self.fps: float | None = None
        self._claimed: int | None = None
        self.n_frames: int | None = None
        first = self._first_raw()
        self.dtype = np.dtype(first.dtype)
        self.bit_depth, self.full_scale = _depth_of(self.dtype, first, bit_depth)
        # 12 bits guessed from the first frame (module doc): a later code above 4095 disproves it
        self.depth_guessed = bit_depth is None and self.bit_depth == 12 and self.dtype.itemsize == 2
        # a stated depth below the container's: a later code above its full scale disproves it
        self.depth_stated = bit_depth is not None and np.issubdtype(self.dtype, np.integer) and \
            2**bit_depth - 1 < np.iinfo(self.dtype).max
        g = to_gray(first)
        self.shape: tuple[int, int] = (int(g.shape[0]), int(g.shape[1]))
        if kind == "images":
            self.n_frames = len(self._items)

    # -- opening -----------------------------------------------------------------
    def _first_raw(self) -> np.ndarray:
        if self.kind == "images":
            return self._page_raw(self._items[0])
        if self.kind == "hdf5":
            with _open_stack(*self._stack) as ds:
                self.n_frames = int(ds.shape[0])
                self.fps = _stack_fps(ds)
                return _stack_frame(ds, 0, self._stack)
        import cv2

        cap = _open_capture(self._video)
        try:
            if not cap.isOpened():
                raise InputError(f"cannot open video (unreadable or not a video): {self._video}")
            fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
            self.fps = fps if np.isfinite(fps) and 0.0 < fps < 1e6 else None
            claimed = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
            self._claimed = claimed if claimed > 0 else None
            ok, frame = cap.read()
            if not ok or frame is None:
                raise InputError(f"video has no readable frame (truncated or corrupt): {self._video}")
            return frame[:, :, ::-1] if frame.ndim == 3 else frame
        finally:
            cap.release()

    def _page_raw(self, item: _Item) -> np.ndarray:
        if not item.path.lower().endswith(_TIFF_SUFFIXES):
            return _read_raw(item.path)
        try:
            with _open_tiff(item.path, check=False) as tf:  # checked by open_frames (_tiff_pages)
                return _tiff_page(tf, item.path, item.page)
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"cannot read page {item.page} of {item.path}: {exc}".splitlines()[0]) from None

    # -- reading -----------------------------------------------------------------
    def _check(self, raw: np.ndarray, where: str, channel_order: str = "rgb") -> np.ndarray:
        """The frame as float32 grayscale, refused unless it has the first frame's size and sample
        type (another type has another full scale: its saturation level and its modulation
        against the reference would be read on the wrong scale)."""
        if np.dtype(raw.dtype) != self.dtype:
            raise InputError(
                f"frame {where} holds {_bits_text(raw.dtype)} samples, the first frame "
                f"{_bits_text(self.dtype)} ones: save every frame with the same bit depth"
            )
        if self.depth_guessed and raw.size and int(raw.max()) > 4095:
            # QA: a dark first frame (shutter still closed) made a 16-bit movie 12-bit, and every
            # later code above 4095 'saturated': 0.0 % trusted, exit 0
            raise InputError(
                f"frame {where} holds codes up to {int(raw.max())}, above 4095: the frames were taken as 12-bit "
                f"data from the first frame (no code above 4095); give --bit-depth 16"
            )
        if self.depth_stated and raw.size and int(raw.max()) > self.full_scale:
            raise InputError(_above_stated(int(self.bit_depth), f"frame {where}", int(raw.max()), raw.dtype))
        g = to_gray(raw, channel_order)
        if g.shape != self.shape:
            raise InputError(
                f"frame {where} is {g.shape[1]}x{g.shape[0]} px, the first frame is "
                f"{self.shape[1]}x{self.shape[0]} px"
            )
        return g

    def _iter_images(self) -> Iterator[np.ndarray]:
        # Pages of one TIFF are read through one open file handle, in order.
        i = 0
        items = self._items
        while i < len(items):
            it = items[i]
            j = i
            while j + 1 < len(items) and items[j + 1].path == it.path:
                j += 1
            if j == i:
                yield self._check(self._page_raw(it), f"{os.path.basename(it.path)}")
            else:
                with _open_tiff(it.path, check=False) as tf:
                    for k in range(i, j + 1):
                        try:
                            arr = _tiff_page(tf, it.path, items[k].page)
                        except InputError:
                            raise
                        except Exception as exc:
                            raise InputError(
                                f"cannot read page {items[k].page} of {it.path} (truncated?): {exc}".splitlines()[0]
                            ) from None
                        yield self._check(arr, f"{items[k].page} of {os.path.basename(it.path)}")
            i = j + 1

    def _iter_video(self) -> Iterator[np.ndarray]:
        cap = _open_capture(self._video)
        if not cap.isOpened():
            raise InputError(f"cannot open video: {self._video}")
        n = 0
        try:
            while True:
                ok, frame = cap.read()
                if not ok or frame is None:
                    break
                yield self._check(frame, f"{n} of {os.path.basename(self._video)}", "bgr")
                n += 1
        finally:
            cap.release()
        # Frame counts in containers are estimates (from duration x fps for
        # many formats), so only a large shortfall is called a truncation.
        if self._strict and self._claimed is not None and n < self._claimed - max(2, int(0.05 * self._claimed)):
            raise InputError(
                f"video ended after {n} of the {self._claimed} frames its header announces "
                f"(truncated or corrupt): {self._video}"
            )
        self.n_frames = n

    def _iter_stack(self, ks: Iterable[int]) -> Iterator[tuple[int, np.ndarray]]:
        # one open file for the whole pass; h5py reads one [y, x] slab (chunk) at a time
        with _open_stack(*self._stack) as ds:
            for k in ks:
                yield k, self._check(_stack_frame(ds, k, self._stack), f"{k} of {self.name}")

    def __iter__(self) -> Iterator[np.ndarray]:
        """Yield every frame in order as a 2-D float32 array (streamed)."""
        if self.kind == "hdf5":
            return (f for _, f in self._iter_stack(range(self.n_frames)))
        return self._iter_images() if self.kind == "images" else self._iter_video()

    def __len__(self) -> int:
        if self.n_frames is None:
            raise TypeError("the number of frames of a video is known only after reading it once")
        return self.n_frames

    def frames(self, selection: slice | range | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, frame)`` for the frames a slice selects, in order.

        Parameters
        ----------
        selection : slice or range, optional
            Non-negative start/stop/step (step > 0); None selects every frame.
            A video is decoded from its start up to the last selected frame
            (sequential reading is the only reliable kind).

        Yields
        ------
        index : int
        frame : ndarray of float32, shape [y, x]
        """
        if selection is None:
            selection = slice(None)
        start = selection.start or 0
        stop = selection.stop
        step = selection.step or 1
        if start < 0 or step <= 0 or (stop is not None and stop < 0):
            raise InputError(f"frame selection must be non-negative and increasing, got {selection}")
        if self.kind == "hdf5":  # random access is reliable in HDF5
            yield from self._iter_stack(range(start, self.n_frames if stop is None else min(stop, self.n_frames),
                                              step))
            return
        if self.kind == "images":
            n = len(self._items)
            stop = n if stop is None else min(stop, n)
            for k in range(start, stop, step):
                it = self._items[k]
                yield k, self._check(self._page_raw(it), os.path.basename(it.path))
            return
        for k, f in enumerate(self):
            if stop is not None and k >= stop:
                break
            if k >= start and (k - start) % step == 0:
                yield k, f

    def read(self, index: int) -> np.ndarray:
        """Return frame ``index`` (a video is decoded from its start up to it)."""
        for _, f in self.frames(slice(index, index + 1)):
            return f
        raise InputError(f"frame {index} is beyond the end of {self.name} ({self._count_text()})")

    def _count_text(self) -> str:
        return f"{self.n_frames} frames" if self.n_frames is not None else "fewer frames"

    def __repr__(self) -> str:
        return (f"FrameSource(kind={self.kind!r}, name={self.name!r}, shape={self.shape}, "
                f"bit_depth={self.bit_depth}, fps={self.fps}, n_frames={self.n_frames})")


def _open_capture(path: str):
    """cv2.VideoCapture with FFmpeg's own log quiet.

    Decoding errors are reported by this module as one-line InputErrors; left
    alone, FFmpeg also prints its own lines on stderr for every damaged
    packet. The variable is read when a capture opens; a value the user set is
    kept.
    """
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    import cv2

    return cv2.VideoCapture(path)


def _h5_file(path: str):
    """An HDF5 file opened for reading; InputError with a one-line reason if it cannot be."""
    import h5py

    try:
        return h5py.File(path, "r")
    except Exception as exc:
        raise InputError(f"cannot read HDF5 file {path}: {exc}".splitlines()[0]) from None


def _h5_dataset(f, path: str, name: str):
    import h5py

    ds = f.get(name)
    if not isinstance(ds, h5py.Dataset):
        raise InputError(f"HDF5 file {path} has no dataset {name}")
    return ds


@contextmanager
def _open_stack(path: str, dataset: str):
    """The frame dataset of an HDF5 stack, the file open for the ``with`` block."""
    with _h5_file(path) as f:
        yield _h5_dataset(f, path, dataset)


def _stack_frame(ds, k: int, where: tuple[str, str]) -> np.ndarray:
    try:
        return np.asarray(ds[k])
    except Exception as exc:
        raise InputError(f"cannot read frame {k} of {where[0]}:{where[1]} (truncated?): {exc}".splitlines()[0]) \
            from None


def _stack_fps(ds) -> float | None:
    for obj in (ds, ds.file):
        for key in ("fps", "frame_rate"):
            if key in obj.attrs:
                try:
                    v = float(np.asarray(obj.attrs[key]).ravel()[0])
                except (TypeError, ValueError, IndexError):
                    continue
                if np.isfinite(v) and v > 0:
                    return v
    return None


def _stack_dataset(path: str, name: str | None) -> tuple[str, str]:
    """The (file, dataset) of an HDF5 frame stack; checks shape and type (see the module docstring)."""
    import h5py

    with _h5_file(path) as f:
        if name is None:
            found = []
            f.visititems(lambda n, o: found.append(n) if isinstance(o, h5py.Dataset) and o.ndim in (3, 4)
                         and o.dtype.kind in "uif" else None)
            if not found:
                raise InputError(f"HDF5 file {path} holds no 3-D [t, y, x] frame dataset")
            if len(found) > 1:
                raise InputError(f"HDF5 file {path} holds several frame datasets ({', '.join(found)}): "
                                 f"name one as {path}:/{found[0]}")
            name = found[0]
        ds = _h5_dataset(f, path, name)
        if ds.ndim not in (3, 4) or ds.dtype.kind not in "uif" or (ds.ndim == 4 and ds.shape[3] not in (3, 4)):
            raise InputError(f"HDF5 dataset {path}:{name} must be numeric [t, y, x] (or [t, y, x, 3|4]), "
                             f"got shape {ds.shape} of {ds.dtype}")
        if ds.shape[0] == 0:
            raise InputError(f"HDF5 dataset {path}:{name} holds no frames")
        return path, ds.name


def _split_stack(p: str) -> tuple[str, str | None] | None:
    """``file.h5`` or ``file.h5:/dataset`` -> (file, dataset or None); None if p names no HDF5 file."""
    low = p.lower()
    for suf in HDF5_SUFFIXES:
        if low.endswith(suf):
            return p, None
        k = low.find(suf + ":")
        if k > 0:
            return p[:k + len(suf)], p[k + len(suf) + 1:] or None
    return None


def _tiff_pages(path: str) -> int:
    with _open_tiff(path) as tf:
        return len(tf.pages)


def _file_key(path: str) -> tuple:
    """What identifies a file whatever the path that names it (relative, through a link): its device
    and inode, or its resolved path where the system gives none."""
    try:
        st = os.stat(path)
    except OSError:
        return ("path", os.path.normcase(os.path.realpath(path)))
    if st.st_ino:
        return ("inode", st.st_dev, st.st_ino)
    return ("path", os.path.normcase(os.path.realpath(path)))


def _name_pattern(path: str) -> str:
    """A file's base name with each run of digits as ``#`` (``f_007.png`` -> ``f_#.png``)."""
    return _DIGITS.sub("#", os.path.basename(path).lower())


def _strays(folder_files: list[str]) -> list[tuple[str, str]]:
    """``(file, pattern)`` for the files of one folder whose names do not follow the numbered pattern
    that most of them share (a strict majority of at least 2 files with digits in their names)."""
    pats = [_name_pattern(f) for f in folder_files]
    counts: dict[str, int] = {}
    for p in pats:
        counts[p] = counts.get(p, 0) + 1
    top = max(counts, key=lambda p: (counts[p], p))
    n = counts[top]
    if "#" not in top or n < 2 or 2 * n <= len(pats):
        return []
    return [(f, top) for f, p in zip(folder_files, pats) if p != top]


def stray_note(source: FrameSource, limit: int = 3) -> str | None:
    """A note on the images read as frames whose names do not follow their folder's numbered
    pattern (:attr:`FrameSource.strays`), or None.

    Such a file sorts among the frames by its name alone: a ``dark.png`` or ``background.png`` kept
    beside ``f_000.png ... f_011.png`` comes after them and is read as the movie's last frame (the
    deposit), so it is named with the frame it became.
    """
    if not source.strays:
        return None
    shown = ", ".join(f"{os.path.basename(f)} (frame {k})" for k, f, _ in source.strays[:limit])
    more = f" and {len(source.strays) - limit} more" if len(source.strays) > limit else ""
    pattern = source.strays[0][2].replace("#", "N")
    if len(source.strays) == 1:
        return (f"{shown} does not follow the numbered names of the other frames ({pattern}) and was read as "
                "a frame where its name sorts; move it out of the frames folder if it is not one")
    return (f"{shown}{more} do not follow the numbered names of the other frames ({pattern}) and were read as "
            "frames where their names sort; move them out of the frames folder if they are not frames")


def frame_numbering(source: FrameSource) -> tuple[list[float] | None, str | None]:
    """Each frame's place in the recording, in frame intervals, from the numbers in its file's name.

    A folder of numbered images whose numbering skips (a dropped frame: ``img_6.png`` then
    ``img_8.png``) was timed as if contiguous, every later frame a frame interval early (QA qa11
    F6). The number is the digit run that varies along the files (one pattern, one folder, one
    page each); the numbering's step is its most common difference (1, or 2 for every other
    frame saved). The places are ``(number - first number) / step``: where every difference is
    the step they are the frames' indices and nothing is returned, else the gaps show.

    Parameters
    ----------
    source : FrameSource

    Returns
    -------
    places : list of float or None
        Per frame; None when the frames are contiguous or their numbers do not tell (a video, a
        stack, files of several folders or patterns, more than one varying number).
    note : str or None
        What the numbering shows: gaps (the times then follow the numbers), or a constant step
        above 1 (the times then take ``--fps`` as the rate of the files given).
    """
    items = getattr(source, "_items", ())
    if source.kind != "images" or len(items) < 3 or source.strays or any(it.page != 0 for it in items):
        return None, None
    files = [it.path for it in items]
    if len({os.path.dirname(os.path.abspath(f)) for f in files}) != 1 or len(set(files)) != len(files):
        return None, None
    runs = [_DIGITS.findall(os.path.basename(f)) for f in files]
    if len({len(r) for r in runs}) != 1 or not runs[0]:
        return None, None
    varying = [k for k in range(len(runs[0])) if len({int(r[k]) for r in runs}) > 1]
    if len(varying) != 1:
        return None, None
    nums = np.array([int(r[varying[0]]) for r in runs], dtype=np.int64)
    d = np.diff(nums)
    if np.any(d <= 0):
        return None, None
    vals, counts = np.unique(d, return_counts=True)
    step = int(vals[np.argmax(counts)])  # (np.unique sorts: a tie takes the smaller step)
    if np.all(d == step):
        if step == 1:
            return None, None
        return None, (f"the frames' file numbers step by {step} ({nums[0]}, {nums[1]}, ... {nums[-1]}): the times "
                      f"take --fps as the rate of the files given; if it is the camera's rate (one file every {step} "
                      f"frames), divide it by {step}")
    gaps = [(int(nums[k]), int(nums[k + 1])) for k in np.nonzero(d != step)[0]]
    missing = int(round(float(np.sum(d[d != step] - step)) / step))
    shown = ", ".join(f"{a} to {b}" for a, b in gaps[:3]) + (", ..." if len(gaps) > 3 else "")
    return [float(v) for v in (nums - nums[0]) / step], (
        f"the frames' file numbers jump ({shown}; {len(gaps)} gap(s), about {missing} frame(s) missing"
        f"{f' at a step of {step}' if step != 1 else ''}): the times follow the numbers, not the files' order")


def open_frames(sources: Sequence[str | os.PathLike] | str | os.PathLike, *, bit_depth: int | None = None,
                strict: bool = True, exclude: Sequence[str | os.PathLike | None] = ()) -> FrameSource:
    """Open camera frames for sequential, streamed reading.

    Parameters
    ----------
    sources : path-like or sequence of path-like
        One video file; or one HDF5 stack (``file.h5`` or
        ``file.h5:/dataset``); or one folder of images; or image files and/or
        multi-page TIFF stacks (sorted numerically by the numbers in their
        names, pages kept in order).
    bit_depth : int, optional
        Bits per sample, overriding the detection (see the module docstring).
    strict : bool
        For videos: raise InputError when reading stops far short of the frame
        count the container announces (a truncated file).
    exclude : sequence of path-like (None entries ignored)
        Image files that are not frames even where a folder or a list given
        holds them: the reference and plate images, often written by the camera
        into the frames' folder. Matched as files (device and inode), whatever
        the path that names them; left out and listed in
        :attr:`FrameSource.excluded`. (Kept in, a reference named
        ``reference.png`` sorts after ``f_000.png ...`` and became the movie's
        last frame: a flat plane as the deposit.)

    Returns
    -------
    FrameSource

    Raises
    ------
    InputError
        No sources, missing paths, an empty folder, a video mixed with other
        sources, an unreadable video or image, nothing left once ``exclude``
        is left out.
    """
    if isinstance(sources, (str, os.PathLike)):
        sources = [sources]
    paths = [os.fspath(s) for s in sources]
    if not paths:
        raise InputError("no frames given")
    stacks = [_split_stack(p) for p in paths]
    if any(stacks):
        if len(paths) != 1:
            raise InputError(f"an HDF5 stack must be given alone, got {len(paths)} sources")
        path, dataset = stacks[0]
        if not os.path.isfile(path):
            raise InputError(f"no such file: {path}")
        return FrameSource("hdf5", paths[0], stack=_stack_dataset(path, dataset), bit_depth=bit_depth,
                           strict=strict)
    for p in paths:
        if not os.path.exists(p):
            raise InputError(f"no such file or folder: {p}")
    name = paths[0] if len(paths) == 1 else f"{paths[0]} ... ({len(paths)} files)"

    skip = {_file_key(os.fspath(e)) for e in exclude if e is not None}
    excluded: list[str] = []
    stray_files: dict[str, str] = {}
    files: list[str] = []
    for p in paths:
        if os.path.isdir(p):
            found = [str(q) for q in Path(p).iterdir() if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES
                     and not q.name.startswith(".")]
            if not found:
                raise InputError(f"folder holds no images ({', '.join(IMAGE_SUFFIXES)}): {p}")
            kept = [f for f in found if _file_key(f) not in skip]
            excluded.extend(numeric_sort(f for f in found if _file_key(f) in skip))
            if not kept:
                raise InputError(f"folder holds no images but the reference / plate image(s) given: {p}")
            kept = numeric_sort(kept)
            stray_files.update(_strays(kept))
            files.extend(kept)
        elif skip and p.lower().endswith(IMAGE_SUFFIXES) and _file_key(p) in skip:
            excluded.append(p)
        else:
            files.append(p)
    if not files:
        raise InputError(f"no frames left once the reference / plate image(s) are left out: {name}")

    videos = [f for f in files if not f.lower().endswith(IMAGE_SUFFIXES)]
    if videos:
        if len(files) != 1:
            raise InputError(f"a video must be given alone, got {videos[0]} among {len(files)} sources")
        return FrameSource("video", name, video=videos[0], bit_depth=bit_depth, strict=strict)

    if not any(os.path.isdir(p) for p in paths):
        files = numeric_sort(files)
    items: list[_Item] = []
    strays: list[tuple[int, str, str]] = []
    for f in files:
        n = _tiff_pages(f) if f.lower().endswith(_TIFF_SUFFIXES) else 1
        if n == 0:
            raise InputError(f"TIFF file has no pages: {f}")
        if f in stray_files:
            strays.append((len(items), f, stray_files[f]))
        items.extend(_Item(f, k) for k in range(n))
    return FrameSource("images", name, items=items, bit_depth=bit_depth, strict=strict, excluded=excluded,
                       strays=strays)


def parse_frame_range(text: str) -> range:
    """Parse ``"N"`` or ``"A:B"`` (B exclusive, like Python slices) into a range of frame indices.

    Raises
    ------
    InputError
        Not an integer or ``A:B`` with 0 <= A < B.
    """
    s = str(text).strip()
    try:
        if ":" in s:
            a, b = s.split(":", 1)
            r = range(int(a) if a.strip() else 0, int(b))
        else:
            n = int(s)
            r = range(n, n + 1)
    except ValueError:
        raise InputError(f"expected a frame index N or a range A:B, got {text!r}") from None
    if r.start < 0 or len(r) == 0:
        raise InputError(f"frame range must satisfy 0 <= A < B, got {text!r}")
    return r


#: Fraction of the image where a reference frame may differ from the first one beyond the noise.
REFERENCE_CHANGE_FRACTION = 0.005


def _differs_from(frame: np.ndarray, first: np.ndarray, k_sigma: float = 6.0) -> float:
    """Fraction of the pixels where ``frame`` differs from ``first`` by more than ``k_sigma`` times the
    noise of their difference (its robust deviation, MAD), once ``frame`` is scaled to ``first``'s
    brightness (lamp flicker changes it). Two frames of the same flat plane differ by their noise
    alone (about 1e-9 of the pixels beyond 6 sigma); a mass that moves the fringes changes its whole
    footprint by up to the fringes' amplitude."""
    a = np.asarray(first, np.float64)
    b = np.asarray(frame, np.float64)
    g = float(np.vdot(a, b) / max(float(np.vdot(a, a)), 1e-30))
    d = b - g * a
    d -= np.median(d)
    mad = 1.4826 * float(np.median(np.abs(d)))
    if not mad > 0:
        return float(np.mean(d != 0)) if np.any(d != 0) else 0.0
    return float(np.mean(np.abs(d) > k_sigma * mad))


def reference_from_frames(source: FrameSource, indices: int | Sequence[int] | range | slice) -> np.ndarray:
    """Average flat frames of the movie itself into a reference image.

    Averaging N frames of a flat plane lowers the reference's sensor noise by
    sqrt(N), and with it the noise the reference adds to every measured phase
    difference (--reference-frame N, --reference-frames A:B).

    Parameters
    ----------
    source : FrameSource
        The movie.
    indices : int, sequence of int, range or slice
        Frames to average (each must exist).

    Returns
    -------
    ndarray of float32, shape [y, x]
        Mean of the selected frames, in code values.

    Raises
    ------
    InputError
        An index beyond the end of the movie, or a negative one; a selected frame that is not of the
        same flat plane as the first selected one (:func:`_differs_from`: a mass in view, QA: frames
        0-3 of a movie whose mass appears at frame 2 averaged into a reference, and the refusal that
        followed blamed the plate).
    """
    if isinstance(indices, slice):
        if indices.stop is None:
            raise InputError("a reference-frame range needs an end")
        indices = range(indices.start or 0, indices.stop, indices.step or 1)
    if isinstance(indices, (int, np.integer)):
        indices = [int(indices)]
    wanted = sorted(set(int(i) for i in indices))
    if not wanted:
        raise InputError("no reference frames selected")
    if wanted[0] < 0:
        raise InputError(f"reference frame index must be >= 0, got {wanted[0]}")
    if source.n_frames is not None and wanted[-1] >= source.n_frames:
        raise InputError(
            f"reference frame {wanted[-1]} is beyond the movie ({source.n_frames} frames, indices 0..{source.n_frames - 1})"
        )
    acc = np.zeros(source.shape, dtype=np.float64)
    got = 0
    want = set(wanted)
    last = -1
    first = None
    for k, f in source.frames(slice(wanted[0], wanted[-1] + 1)):
        last = k
        if k in want:
            if first is None:
                first = f
            else:
                frac = _differs_from(f, first)
                if frac > REFERENCE_CHANGE_FRACTION:
                    raise InputError(
                        f"reference frame {k} is not of the same flat plane as frame {wanted[0]}: they differ beyond "
                        f"the noise over {100 * frac:.1f} % of the image (a mass in view, or the camera moved); "
                        f"average frames before the release only (e.g. --reference-frames {wanted[0]}:{k})")
            acc += f
            got += 1
    if got != len(wanted):
        raise InputError(f"reference frame {wanted[-1]} is beyond the movie (it has {last + 1} frames)")
    return (acc / got).astype(np.float32)


@dataclass(frozen=True)
class Roi:
    """A rectangular region of interest in pixels: columns x0..x1-1, rows y0..y1-1.

    The corners follow Python's half-open slices, so ``--roi 0,0,NX,NY`` is the
    whole frame.
    """

    x0: int
    y0: int
    x1: int
    y1: int

    @classmethod
    def parse(cls, text: str | Sequence[int]) -> "Roi":
        """Build from ``"X0,Y0,X1,Y1"`` or a 4-sequence (InputError if malformed)."""
        if isinstance(text, str):
            try:
                vals = [int(v) for v in text.split(",")]
            except ValueError:
                raise InputError(f"expected an ROI X0,Y0,X1,Y1 in pixels, got {text!r}") from None
        else:
            vals = [int(v) for v in text]
        if len(vals) != 4:
            raise InputError(f"expected an ROI X0,Y0,X1,Y1 in pixels, got {text!r}")
        return cls(*vals)

    def check(self, shape: tuple[int, ...]) -> "Roi":
        """Raise InputError unless the ROI is non-empty and inside a frame of ``shape`` = (ny, nx)."""
        ny, nx = int(shape[-2]), int(shape[-1])
        if not (0 <= self.x0 < self.x1 <= nx and 0 <= self.y0 < self.y1 <= ny):
            raise InputError(
                f"ROI {self.x0},{self.y0},{self.x1},{self.y1} is empty or outside the {nx}x{ny} px frame "
                f"(need 0 <= X0 < X1 <= {nx}, 0 <= Y0 < Y1 <= {ny})"
            )
        return self

    @property
    def slices(self) -> tuple[slice, slice]:
        """``(rows, columns)`` slices: ``frame[roi.slices]`` is the cropped frame."""
        return slice(self.y0, self.y1), slice(self.x0, self.x1)

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) of the cropped region."""
        return self.y1 - self.y0, self.x1 - self.x0

    def crop(self, frame: np.ndarray) -> np.ndarray:
        """Crop the last two axes of ``frame`` (checked against its shape); returns a view."""
        self.check(frame.shape)
        return frame[..., self.y0:self.y1, self.x0:self.x1]
