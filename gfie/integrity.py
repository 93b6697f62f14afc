"""Integrity of a dataset's files: sizes and SHA-256 (the one file hasher), the extras seal, whole
JPEG and PNG files.

synthgaze (format 3 and later) records in each frame's extras JSON the size and SHA-256 of the
frame's other files (``"files"``), and seals the extras JSON itself with a last member
``"extras_sha256"``: the SHA-256 of the file's bytes before that member. A reader can
then tell a complete frame from one that a crash, a full disk or an edit damaged without
decoding anything (docs/format.md, "Integrity").
"""

from __future__ import annotations

import hashlib
import os
from typing import Any

SEAL_KEY = "extras_sha256"
_SEAL_PREFIX = b',"' + SEAL_KEY.encode("ascii") + b'":"'
_SEAL_END = b'"}\n'
_CHUNK = 1 << 20
JPEG_SOI, JPEG_EOI = b"\xff\xd8", b"\xff\xd9"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # the last chunk of every PNG: length 0, type, CRC


def digest(data: bytes) -> dict[str, Any]:
    """The record of a file's content: ``{"bytes": size, "sha256": lowercase hex}``."""
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def file_digest(path: str | os.PathLike) -> dict[str, Any]:
    """:func:`digest` of a file on disk, read in 1 MiB chunks (raises OSError)."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
            size += len(chunk)
    return {"bytes": size, "sha256": h.hexdigest()}


def record_problem(path: str | os.PathLike, record: Any) -> str | None:
    """Why the file at ``path`` is not the one ``record`` (a :func:`digest` dict) describes, or
    None when its size and SHA-256 match. The size is compared first, so a truncated or
    empty file is found without reading it."""
    if not (isinstance(record, dict) and isinstance(record.get("bytes"), int)
            and isinstance(record.get("sha256"), str)):
        return f"its record in the extras JSON is malformed: {record!r}"
    try:
        size = os.stat(path).st_size
    except FileNotFoundError:
        return "missing"
    except OSError as e:
        return f"cannot read it: {e}"
    if size != record["bytes"]:
        what = "empty" if size == 0 else f"{size} bytes"
        return f"{what}, the extras record says {record['bytes']} bytes (truncated or rewritten)"
    try:
        got = file_digest(path)["sha256"]
    except OSError as e:
        return f"cannot read it: {e}"
    if got != record["sha256"]:
        return "SHA-256 differs from the extras record (its content changed after it was written)"
    return None


def seal_json(text: bytes) -> bytes:
    """Seal the bytes of a compact JSON object (``{...}``, optionally newline-terminated).

    Returns the same object with one more, last, member ``"extras_sha256": H`` and a final
    newline, where ``H`` is the SHA-256 (lowercase hex) of every byte before that member's
    comma: ``text[:-1] + b',"extras_sha256":"' + H + b'"}\\n'``. The result is still JSON.
    """
    body = text.rstrip(b"\n")
    if not body.startswith(b"{") or not body.endswith(b"}") or body == b"{}":
        raise ValueError("seal_json needs the bytes of a non-empty JSON object")
    head = body[:-1]
    return head + _SEAL_PREFIX + hashlib.sha256(head).hexdigest().encode("ascii") + _SEAL_END


def seal_problem(data: bytes) -> str | None:
    """Why ``data`` is not a whole JSON object sealed by :func:`seal_json`, or None."""
    if not data:
        return "the file is empty"
    i = data.rfind(_SEAL_PREFIX)
    if i < 0:
        return f"no {SEAL_KEY} seal at its end (cut short, or not written by synthgaze format 3 or later)"
    want = data[:i] + _SEAL_PREFIX + hashlib.sha256(data[:i]).hexdigest().encode("ascii") + _SEAL_END
    if data == want:
        return None
    if len(data) < len(want) and want.startswith(data):
        return "cut short inside its seal"
    return f"its content does not match its {SEAL_KEY} (changed after it was written)"


def jpeg_problem(data: bytes) -> str | None:
    """Why ``data`` is not a whole JPEG file, or None.

    A JPEG starts with the start-of-image marker (FF D8) and ends with the end-of-image
    marker (FF D9); trailing zero bytes (as a crash can leave) are ignored. A JPEG cut short
    anywhere loses its end marker, which some OpenCV builds do not report: they decode such
    a file without an error, grey below the cut. (A changed byte inside the compressed data
    decodes silently everywhere: only a recorded checksum finds that.)
    """
    if not data:
        return "the file is empty"
    if not data.startswith(JPEG_SOI):
        return "not a JPEG (no start-of-image marker)"
    if not data.rstrip(b"\x00").endswith(JPEG_EOI):
        return "truncated JPEG (no end-of-image marker)"
    return None


def png_problem(data: bytes) -> str | None:
    """Why ``data`` is not a whole PNG file (signature first, the IEND chunk last), or None."""
    if not data:
        return "the file is empty"
    if not data.startswith(PNG_SIGNATURE):
        return "not a PNG (no PNG signature)"
    if not data.endswith(PNG_IEND):
        return "truncated PNG (no IEND chunk at its end)"
    return None
