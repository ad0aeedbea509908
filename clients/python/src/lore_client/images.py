"""Images as the server takes them: encoded files (PNG/JPEG) or raw pixels, in JSON bodies."""

from __future__ import annotations

import base64
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Optional, Protocol, Tuple, Union, runtime_checkable


@dataclass(frozen=True)
class RawImage:
    """Raw pixels, row-major, no padding.

    RGB: 3 channels of u8. Depth: 1 channel of little-endian u16 millimetres (0 = missing), so ``data`` holds
    ``2 * width * height`` bytes. Masks and label images: 1 channel of u8 (labels may also be u16).
    """

    width: int
    height: int
    channels: int
    data: bytes


@runtime_checkable
class RawLike(Protocol):
    """Anything with the four attributes of :class:`RawImage` (no numpy needed)."""

    @property
    def width(self) -> int: ...

    @property
    def height(self) -> int: ...

    @property
    def channels(self) -> int: ...

    @property
    def data(self) -> bytes: ...


#: A path to a PNG/JPEG file, its bytes, raw pixels, or a ``(width, height, channels, data)`` tuple.
ImageLike = Union[str, "os.PathLike[str]", bytes, bytearray, memoryview, RawImage, RawLike, Tuple[int, int, int, bytes]]


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def encode_image(image: ImageLike) -> Any:
    """The JSON form of one image: base64 of the file, or ``{"raw": {...}}``."""
    if isinstance(image, (bytes, bytearray, memoryview)):
        return _b64(bytes(image))
    if isinstance(image, (str, os.PathLike)):
        return _b64(Path(image).read_bytes())
    if isinstance(image, tuple):
        if len(image) != 4:
            raise ValueError("a raw image tuple is (width, height, channels, data)")
        width, height, channels, data = image
        return _raw(int(width), int(height), int(channels), bytes(data))
    if isinstance(image, RawLike):
        return _raw(int(image.width), int(image.height), int(image.channels), bytes(image.data))
    raise TypeError(f"not an image: {type(image).__name__} (give a path, bytes or a raw image)")


def _raw(width: int, height: int, channels: int, data: bytes) -> Dict[str, Any]:
    return {"raw": {"width": width, "height": height, "channels": channels, "data": _b64(data)}}


def encode_optional(image: Optional[ImageLike]) -> Optional[Any]:
    return None if image is None else encode_image(image)


def crop_json(
    rgb: ImageLike, depth: Optional[ImageLike] = None, mask: Optional[ImageLike] = None
) -> Dict[str, Any]:
    """A ``Crop`` object: rgb, and depth and mask when given."""
    crop: Dict[str, Any] = {"rgb": encode_image(rgb)}
    if depth is not None:
        crop["depth"] = encode_image(depth)
    if mask is not None:
        crop["mask"] = encode_image(mask)
    return crop


__all__ = ["ImageLike", "RawImage", "RawLike", "crop_json", "encode_image", "encode_optional"]
