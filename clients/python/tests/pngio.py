"""A small PNG reader for the tests (8-bit RGB/gray, 16-bit gray, non-interlaced), so that raw-pixel inputs
can be built from the data sets' files without numpy or Pillow."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path
from typing import List, Tuple, Union

from lore_client import RawImage


def _paeth(a: int, b: int, c: int) -> int:
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    if pa <= pb and pa <= pc:
        return a
    return b if pb <= pc else c


def read_png(path: Union[str, Path]) -> RawImage:
    """Decoded pixels; 16-bit samples come back little-endian, as the server's raw depth wants them."""
    data = Path(path).read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    pos = 8
    idat: List[bytes] = []
    width = height = depth = colour = interlace = 0
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        chunk = data[pos + 8 : pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            width, height, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", chunk)
        elif kind == b"IDAT":
            idat.append(chunk)
        elif kind == b"IEND":
            break
    channels = {0: 1, 2: 3}.get(colour)
    if channels is None or depth not in (8, 16) or interlace:
        raise ValueError(f"{path}: colour type {colour}, depth {depth}, interlace {interlace} not handled")
    bpp = channels * depth // 8
    stride = width * bpp
    raw = zlib.decompress(b"".join(idat))
    out = bytearray(height * stride)
    prev = bytearray(stride)
    for y in range(height):
        f = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1 : (y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if f == 1:
                line[i] = (line[i] + a) & 0xFF
            elif f == 2:
                line[i] = (line[i] + b) & 0xFF
            elif f == 3:
                line[i] = (line[i] + ((a + b) >> 1)) & 0xFF
            elif f == 4:
                line[i] = (line[i] + _paeth(a, b, c)) & 0xFF
        out[y * stride : (y + 1) * stride] = line
        prev = line
    if depth == 16:
        # PNG stores samples big-endian; raw images on the wire are little-endian.
        swapped = bytearray(len(out))
        swapped[0::2] = out[1::2]
        swapped[1::2] = out[0::2]
        out = swapped
    return RawImage(width, height, channels, bytes(out))


def paste(frame: bytearray, frame_width: int, bpp: int, image: RawImage, x: int, y: int) -> None:
    """Copies ``image`` into a row-major frame buffer at (x, y)."""
    row = image.width * bpp
    for r in range(image.height):
        start = ((y + r) * frame_width + x) * bpp
        frame[start : start + row] = image.data[r * row : (r + 1) * row]


def blank(width: int, height: int, bpp: int, fill: int = 0) -> bytearray:
    return bytearray([fill]) * (width * height * bpp)


Size = Tuple[int, int]
