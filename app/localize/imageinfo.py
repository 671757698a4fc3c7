"""Image dimensions read from the file header, before any pixel is decoded (PNG, JPEG, TIFF).

A decompression bomb (a few hundred kilobytes that decode to gigabytes) is refused here from what its
header says; the decoder then produces exactly that size (libpng, libjpeg and libtiff take their sizes from
the same fields: PNG's IHDR, JPEG's start-of-frame, the first TIFF directory).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from app.errors import BadImage, TooLarge

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_CHANNELS = {0: 1, 2: 3, 3: 4, 4: 2, 6: 4}  # colour type -> channels once decoded (palettes may carry alpha)
JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
TIFF_TYPES = {3: ("H", 2), 4: ("I", 4), 16: ("Q", 8)}  # SHORT, LONG, LONG8
MAX_JPEG_SEGMENTS = 10_000


@dataclass(frozen=True)
class ImageInfo:
    """What the header of an encoded image says."""

    format: str  # png | jpeg | tiff
    width: int
    height: int
    channels: int
    bytes_per_sample: int

    @property
    def pixels(self) -> int:
        return self.width * self.height

    def decoded_bytes(self) -> int:
        """Memory the decoded image and its conversion to 8-bit RGB take (an upper bound)."""
        raw = self.pixels * self.channels * self.bytes_per_sample
        to_float = self.pixels * self.channels * 4 if self.bytes_per_sample > 1 else 0  # the 8-bit stretch
        return raw + to_float + self.pixels * 3


def image_info(data: bytes) -> ImageInfo:
    """The format and size of a PNG, JPEG or TIFF from its header; BadImage for anything else."""
    if data.startswith(PNG_SIGNATURE):
        return _png(data)
    if data.startswith(b"\xff\xd8"):
        return _jpeg(data)
    if data[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return _tiff(data)
    raise BadImage("the image does not decode (JPEG, PNG or TIFF expected)")


def check_budget(info: ImageInfo, max_pixels: int, max_bytes: int) -> None:
    """TooLarge when the image has more pixels than `max_pixels` or would take more than `max_bytes` decoded."""
    if info.pixels > max_pixels:
        raise TooLarge(f"the image is {info.width} x {info.height} px ({info.pixels / 1e6:.1f} MP), over the limit of "
                       f"{max_pixels / 1e6:g} MP (VNPS_MAX_IMAGE_PIXELS)")
    if info.decoded_bytes() > max_bytes:
        raise TooLarge(f"the image would take {info.decoded_bytes() / 2**20:.0f} MiB decoded, over the limit of "
                       f"{max_bytes / 2**20:g} MiB per request (VNPS_REQUEST_MEMORY_MB)")


def _checked(fmt: str, width: int, height: int, channels: int, bits: int) -> ImageInfo:
    if width <= 0 or height <= 0:
        raise BadImage(f"the image does not decode: the {fmt.upper()} header gives no image size")
    return ImageInfo(fmt, width, height, max(1, channels), max(1, (bits + 7) // 8))


def _png(data: bytes) -> ImageInfo:
    if len(data) < 29 or data[12:16] != b"IHDR":
        raise BadImage("the image does not decode: the PNG has no header (IHDR)")
    width, height, bits, colour = struct.unpack(">IIBB", data[16:26])
    return _checked("png", width, height, PNG_CHANNELS.get(colour, 4), bits)


def _jpeg(data: bytes) -> ImageInfo:
    pos, n = 2, len(data)
    for _ in range(MAX_JPEG_SEGMENTS):
        while pos < n and data[pos] == 0xFF and pos + 1 < n and data[pos + 1] == 0xFF:
            pos += 1  # fill bytes
        if pos + 4 > n or data[pos] != 0xFF:
            break
        marker = data[pos + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
            pos += 2
            continue
        length = struct.unpack(">H", data[pos + 2 : pos + 4])[0]
        if marker in JPEG_SOF:
            if pos + 10 > n:
                break
            bits, height, width, components = struct.unpack(">BHHB", data[pos + 4 : pos + 10])
            return _checked("jpeg", width, height, components, bits)
        if marker in (0xDA, 0xD9) or length < 2:  # start of scan or end of image before any frame header
            break
        pos += 2 + length
    raise BadImage("the image does not decode: the JPEG has no frame header (SOF)")


def _tiff(data: bytes) -> ImageInfo:
    order = "<" if data[:2] == b"II" else ">"
    big = data[2:4] in (b"+\x00", b"\x00+")
    try:
        if big:
            offset = struct.unpack(order + "Q", data[8:16])[0]
            count = struct.unpack(order + "Q", data[offset : offset + 8])[0]
            entries, size, start = count, 20, offset + 8
        else:
            offset = struct.unpack(order + "I", data[4:8])[0]
            count = struct.unpack(order + "H", data[offset : offset + 2])[0]
            entries, size, start = count, 12, offset + 2
        tags: dict[int, int] = {}
        for i in range(min(entries, 4096)):
            entry = data[start + i * size : start + (i + 1) * size]
            tag, kind = struct.unpack(order + "HH", entry[:4])
            if tag not in (256, 257, 258, 277) or kind not in TIFF_TYPES:
                continue
            code, width = TIFF_TYPES[kind]
            values = struct.unpack(order + ("Q" if big else "I"), entry[4 : 12 if big else 8])[0]
            value_at, inline = (12, 8) if big else (8, 4)
            field = entry[value_at : value_at + width]
            if values * width > inline:  # the values live elsewhere: the first one (all samples alike)
                at = struct.unpack(order + ("Q" if big else "I"), entry[value_at : value_at + inline])[0]
                field = data[at : at + width]
            tags[tag] = struct.unpack(order + code, field)[0]
    except struct.error as exc:
        raise BadImage("the image does not decode: the TIFF header is truncated") from exc
    return _checked("tiff", tags.get(256, 0), tags.get(257, 0), tags.get(277, 1), tags.get(258, 8))
