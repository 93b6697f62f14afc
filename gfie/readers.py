"""Bounded readers: one reader per input kind, with limits a crafted or damaged file cannot get past.

A file is refused with a :class:`gfie.errors.DatasetError` naming it, before anything large is
allocated: JSON by size and nesting depth, .npy by its header (checked against the file's size
before any data is read), images by their header's pixel count (and, for a JPEG, its end marker).

It imports only NumPy, OpenCV and Pillow: reading a dataset never loads the renderer.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gfie.errors import DatasetError
from gfie.integrity import jpeg_problem

MAX_JSON_BYTES = 16 << 20  # an extras or key-point file is a few KB
MAX_JSON_DEPTH = 32  # nesting levels of arrays and objects (the extras layout uses 5)
# A frame's pixel count: 8192 x 8192 (a 1920x1080 GFIE frame has 2.1 Mpx). Images are refused
# above it before decoding (Pillow's own bomb limit, 89 Mpx, and OpenCV's, 1 Gpx, are higher).
MAX_IMAGE_PIXELS = 1 << 26
_MAX_MESSAGE = 300  # characters of a quoted value or library message in an error line


def short(text: Any, limit: int = _MAX_MESSAGE) -> str:
    """``str(text)`` on one line, cut to ``limit`` characters (an error line stays short
    whatever a file holds)."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[:limit - 3] + "..."


def _json_depth(obj: Any, limit: int) -> int:
    """Nesting depth of parsed JSON (iterative; stops counting past ``limit``)."""
    deepest, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, (dict, list)):
            deepest = max(deepest, d)
            if deepest > limit:
                return deepest
            stack.extend((v, d + 1) for v in (o.values() if isinstance(o, dict) else o))
    return deepest


def parse_json(data: bytes | str, where: str, max_bytes: int = MAX_JSON_BYTES,
               max_depth: int = MAX_JSON_DEPTH) -> Any:
    """JSON bytes -> Python data, bounded: at most ``max_bytes`` and ``max_depth`` nesting levels.

    Raises:
        DatasetError: too large, nested too deep, not UTF-8 or not JSON (``where`` names the file).
    """
    if len(data) > max_bytes:
        raise DatasetError(f"{where}: {len(data)} bytes, more than the {max_bytes} a JSON file here may have")
    try:
        obj = json.loads(data)
    except RecursionError:
        raise DatasetError(f"{where}: JSON nested more than {max_depth} levels deep") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{where}: invalid JSON ({short(e)})") from None
    if _json_depth(obj, max_depth) > max_depth:
        raise DatasetError(f"{where}: JSON nested more than {max_depth} levels deep")
    return obj


def read_json(path: str | os.PathLike, what: str = "JSON file", max_bytes: int = MAX_JSON_BYTES) -> Any:
    """A JSON file -> Python data, bounded (:func:`parse_json`); the size is checked before reading.

    Raises:
        DatasetError: missing, unreadable, too large, too deep or invalid (naming ``what`` and the file).
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > max_bytes:
                raise DatasetError(f"{what} {path}: {size} bytes, more than the {max_bytes} "
                                   f"a JSON file here may have")
            data = f.read(max_bytes + 1)
    except FileNotFoundError:
        raise DatasetError(f"missing {what} {path}") from None
    except OSError as e:
        raise DatasetError(f"cannot read {what} {path}: {short(e)}") from None
    return parse_json(data, f"{what} {path}", max_bytes)


def npy_header(path: str | os.PathLike) -> tuple[tuple[int, ...], np.dtype, int]:
    """The (shape, dtype, data offset) of a ``.npy`` file, read from its header alone.

    The header must describe a plain numeric array (no pickled objects, no structured dtype)
    whose data fits in the file: a header that claims more bytes than the file holds is
    refused here, before :func:`numpy.load` would allocate them.

    Raises:
        DatasetError: missing, empty, not a .npy file, a non-numeric dtype, or truncated.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size == 0:
                raise DatasetError(f"cannot read {path}: the file is empty")
            try:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                elif version in ((2, 0), (3, 0)):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    raise ValueError(f"unsupported .npy format version {version}")
            except (ValueError, EOFError, SyntaxError, TypeError) as e:
                raise DatasetError(f"cannot read {path} as a NumPy array: {short(e)}") from None
            offset = f.tell()
    except FileNotFoundError:
        raise DatasetError(f"cannot read {path}: no such file") from None
    except OSError as e:
        raise DatasetError(f"cannot read {path}: {short(e)}") from None
    if dtype.hasobject or dtype.fields is not None or not (np.issubdtype(dtype, np.number)
                                                            or dtype == np.bool_):
        raise DatasetError(f"{path} must hold a numeric array, its header says dtype {short(dtype, 60)}")
    n = 1
    for s in shape:
        n *= int(s)
    need = n * dtype.itemsize
    if size - offset < need:
        raise DatasetError(f"cannot read {path}: its header says {'x'.join(map(str, shape)) or 'scalar'} "
                           f"{dtype} ({need} bytes), the file holds {size - offset} (truncated or not a .npy file)")
    return tuple(int(s) for s in shape), dtype, offset


def read_npy(path: str | os.PathLike, mmap: bool = False) -> np.ndarray:
    """A numeric ``.npy`` array, its header checked first (:func:`npy_header`); never unpickles.

    With ``mmap=True``: a read-only memory map.

    Raises:
        DatasetError: see :func:`npy_header`; or the data cannot be read.
    """
    npy_header(path)
    try:
        return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise DatasetError(f"cannot read {path}: {short(e) or type(e).__name__}") from None


def _image_size(source: str | os.PathLike | bytes) -> tuple[tuple[int, int] | None, str | None]:
    """((width, height), None) from an image's header, or (None, why it cannot be used)."""
    import warnings

    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(source) if isinstance(source, bytes) else source) as im:
                w, h = im.size
    except Image.DecompressionBombError:
        w = h = None
    except FileNotFoundError:
        return None, "no such file"
    except (OSError, UnidentifiedImageError, ValueError, SyntaxError) as e:
        return None, f"not a readable image ({short(e)})"
    if w is None or w * h > MAX_IMAGE_PIXELS:
        dims = "" if w is None else f" ({w}x{h})"
        return None, (f"more than {MAX_IMAGE_PIXELS} pixels{dims}, refused before decoding "
                      f"(a decompression bomb, or not a camera frame)")
    return (int(w), int(h)), None


def image_size(source: str | os.PathLike | bytes, where: str | None = None) -> tuple[int, int]:
    """(width, height) of an image file (or its bytes) from its header, within :data:`MAX_IMAGE_PIXELS`.

    Nothing is decoded: Pillow reads the header lazily (its decompression-bomb check gives
    way to this one limit).

    Raises:
        DatasetError: missing, not an image, or more than :data:`MAX_IMAGE_PIXELS` pixels.
    """
    size, why = _image_size(source)
    if size is None:
        raise DatasetError(f"cannot read {where or f'image {source}'}: {why}")
    return size


def image_header_problem(source: str | os.PathLike | bytes) -> str | None:
    """Why an image (a file or its bytes) cannot be used, from its header alone, or None: not
    an image Pillow can identify, or more than :data:`MAX_IMAGE_PIXELS` pixels."""
    return _image_size(source)[1]


def jpeg_tail_problem(path: str | os.PathLike) -> str | None:
    """:func:`jpeg_problem` of a JPEG file on disk, reading only its first and last bytes
    (a JPEG cut short has no end-of-image marker)."""
    with open(path, "rb") as f:
        head = f.read(2)
        end = f.seek(0, os.SEEK_END)
        tail = b""
        while end > 0:  # skip trailing zero bytes (as a crash can leave), in 4 KiB steps
            start = max(0, end - 4096)
            f.seek(start)
            tail = f.read(end - start).rstrip(b"\x00")
            if tail:
                break
            end = start
    if not head:
        return "the file is empty"
    return jpeg_problem(head + tail[-2:])


def image_problem(path: str | os.PathLike) -> str | None:
    """Why an image file cannot be used as a frame, from its header and its end alone, or None:
    missing, not an image, over :data:`MAX_IMAGE_PIXELS` pixels, or a JPEG cut short."""
    try:
        _, why = _image_size(path)
        if why is None and Path(path).suffix.lower() in (".jpg", ".jpeg"):
            why = jpeg_tail_problem(path)
    except OSError as e:
        why = f"cannot read it: {short(e)}"
    return why


def read_image(path: str | os.PathLike, flags: int = cv2.IMREAD_COLOR, what: str = "image") -> np.ndarray:
    """Decode an image file with OpenCV (``flags``), after :func:`image_problem` found it whole and
    within the pixel limit.

    Raises:
        DatasetError: naming the file and the reason.
    """
    why = image_problem(path)
    if why is None:
        img = cv2.imread(str(path), flags)
        if img is None:
            why = "OpenCV cannot decode it"
    if why is not None:
        raise DatasetError(f"cannot read {what} {path}: {why}")
    return img


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """A JPEG/PNG image -> (H, W, 3) uint8 RGB.

    Raises:
        DatasetError: missing or undecodable file.
    """
    img = read_image(path, cv2.IMREAD_COLOR)
    return np.ascontiguousarray(img[:, :, ::-1])


def read_mask(path: str | os.PathLike) -> np.ndarray:
    """A synthgaze person mask PNG -> (H, W) uint8 (0 = no person, p + 1 = person p).

    Raises:
        DatasetError: missing or undecodable file.
    """
    return read_image(path, cv2.IMREAD_UNCHANGED, what="mask")
