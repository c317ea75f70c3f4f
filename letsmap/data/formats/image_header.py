"""Image sizes read from the file header, before decoding: a small file can decode to gigabytes
(a 30000 x 30000 PNG of 855 KB), so ``infer`` checks the size first. PNG and JPEG are read here;
other formats return None and are checked after decoding.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOF_MARKERS = set(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # start-of-frame, not DHT / JPG / DAC
JPEG_STANDALONE_MARKERS = set(range(0xD0, 0xDA)) | {0x01}  # RSTn, SOI, EOI: no length field


def header_size(path: Path) -> tuple[int, int] | None:
    """(height, width) from a PNG or JPEG header, else None (unknown format or a header cut short)."""
    with path.open("rb") as handle:
        head = handle.read(32)
        if head.startswith(PNG_SIGNATURE) and head[12:16] == b"IHDR":
            width, height = struct.unpack(">II", head[16:24])
            return height, width
        if head[:2] == b"\xff\xd8":
            handle.seek(2)
            return _jpeg_size(handle)
    return None


def _jpeg_size(handle: BinaryIO) -> tuple[int, int] | None:
    """Walk the JPEG segments to the first start-of-frame segment: ``FF Cx len P height width``."""
    read = handle.read
    while True:
        byte = read(1)
        while byte == b"\xff":  # fill bytes
            byte = read(1)
        if not byte:
            return None
        marker = byte[0]
        if marker in JPEG_STANDALONE_MARKERS:
            continue
        length_bytes = read(2)
        if len(length_bytes) < 2:
            return None
        (length,) = struct.unpack(">H", length_bytes)
        if marker in JPEG_SOF_MARKERS:
            frame = read(5)
            if len(frame) < 5:
                return None
            height, width = struct.unpack(">HH", frame[1:5])
            return height, width
        handle.seek(length - 2, 1)
