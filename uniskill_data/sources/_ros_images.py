"""ROS image messages to RGB uint8 frames: ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage``.

Raw ``Image`` encodings: rgb8, bgr8, rgba8, bgra8, mono8 (and 8UC1), mono16, 16UC1 and 32FC1.
Rows are cut to ``width * pixel size`` so a padded ``step`` is honoured, and 16/32-bit data is
read with the message's ``is_bigendian``.

Going to 8 bits (frames are RGB uint8), chosen so that a pixel maps the same way in every frame
of an episode (no per-frame min-max, which would flicker):
- ``mono16`` is an intensity image using the full 16-bit range: its high byte (``>> 8``).
- ``16UC1`` (depth in millimetres, REP 118) and ``32FC1`` (depth in metres) map 0..``depth_max_m``
  linearly to 0..255, clipped; NaN, inf and 0 ("no return") become 0.
Grey results are repeated into three channels.

``CompressedImage`` ``format`` strings come in several dialects; all of these are understood:
``jpeg`` / ``png`` (ROS 2 plain), ``rgb8; jpeg compressed bgr8`` (image_transport: original
encoding, codec, the byte order fed to the encoder), ``16UC1; png compressed`` (cv_image_transport,
as Spot's depth camera sends it) and ``16UC1; compressedDepth png`` / ``32FC1; compressedDepth png``
(compressed_depth_image_transport, with its 12-byte config header; 32FC1 is stored as quantised
inverse depth). The codec is checked against the payload's magic bytes. Colour JPEG/PNG payloads
are BGR-ordered (what OpenCV encodes) unless the format says the encoder was fed ``rgb8``/``rgba8``.

Size limit: every message's declared size is checked against ``max_pixels`` (``frames.max_pixels``)
before it is decoded: ``width`` x ``height`` of a raw Image, the JPEG/PNG header of a compressed
payload (a few KB claiming 30000x30000 would decode to 2.7 GB). A payload whose header cannot be
read is refused too, so nothing of unknown size reaches the decoder.
"""

from __future__ import annotations

import struct
from functools import lru_cache

import numpy as np

from uniskill_data.config import DEFAULT_MAX_PIXELS
from uniskill_data.image_files import image_size, over_pixels

RAW_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8uc1", "mono16", "16uc1", "32fc1")
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE_TYPE, COMPRESSED_TYPE)

_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class UnknownEncoding(Exception):
    """Raised with just the reason; the caller adds file, topic and message index."""


def _gray_to_rgb(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_GRAY2RGB)


@lru_cache(maxsize=4)
def _millimetre_lut(depth_max_m: float) -> np.ndarray:
    """uint16 millimetres -> uint8, every value computed once with the same float32 steps as
    ``depth_to_u8``'s metre path: one table lookup per pixel instead of five array passes."""
    d = np.arange(65536, dtype=np.float32)
    d /= 1000.0
    return np.clip(d * (255.0 / depth_max_m), 0, 255).round().astype(np.uint8)


def depth_to_u8(depth: np.ndarray, *, millimetres: bool, depth_max_m: float) -> np.ndarray:
    if millimetres:  # uint16: 0 ("no return") maps to 0 by itself
        return _gray_to_rgb(_millimetre_lut(depth_max_m).take(depth))
    d = depth.astype(np.float32)  # a copy: the message buffer is never written
    d[~np.isfinite(d)] = 0.0  # NaN and +-inf are "no reading"
    d *= 255.0 / depth_max_m
    np.clip(d, 0, 255, out=d)
    return _gray_to_rgb(d.round().astype(np.uint8))


def _to_rgb(img: np.ndarray, source_encoding: str, *, bgr_order: bool, depth_max_m: float) -> np.ndarray:
    """A decoded array (H, W[, C], uint8/uint16/float32) to RGB uint8 (H, W, 3)."""
    if img.ndim == 2:
        if img.dtype == np.uint8:
            return _gray_to_rgb(img)
        if source_encoding in ("16uc1", "32fc1"):
            return depth_to_u8(img, millimetres=img.dtype == np.uint16, depth_max_m=depth_max_m)
        if img.dtype == np.uint16:  # mono16: an intensity image
            return _gray_to_rgb((img >> 8).astype(np.uint8))
        raise UnknownEncoding(f"single-channel {img.dtype} image with encoding {source_encoding!r}")
    if img.dtype == np.uint16:  # 16-bit colour PNG: keep the high byte
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise UnknownEncoding(f"{img.shape[2]}-channel {img.dtype} image")
    import cv2

    img = np.ascontiguousarray(img)
    channels = img.shape[2]
    if channels == 1:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if channels not in (3, 4):
        raise UnknownEncoding(f"{channels}-channel image")
    if bgr_order:  # cv2's channel swaps are several times faster than a numpy reversal + copy
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB if channels == 3 else cv2.COLOR_BGRA2RGB)
    return img if channels == 3 else cv2.cvtColor(img, cv2.COLOR_RGBA2RGB)


def decode_raw(msg, *, depth_max_m: float, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """``sensor_msgs/Image`` to RGB uint8, honouring ``step`` and ``is_bigendian``."""
    enc = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    reason = over_pixels(w, h, max_pixels)
    if reason:
        raise UnknownEncoding(reason)
    channels, dtype = {
        "rgb8": (3, np.uint8), "bgr8": (3, np.uint8), "rgba8": (4, np.uint8), "bgra8": (4, np.uint8),
        "mono8": (1, np.uint8), "8uc1": (1, np.uint8),
        "mono16": (1, np.uint16), "16uc1": (1, np.uint16), "32fc1": (1, np.float32),
    }.get(enc, (0, None))
    if dtype is None:
        raise UnknownEncoding(
            f"unsupported Image encoding {msg.encoding!r} (supported: {', '.join(RAW_ENCODINGS)})"
        )
    row_bytes = w * channels * np.dtype(dtype).itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if h == 0 or w == 0:
        raise UnknownEncoding(f"empty image ({w}x{h})")
    if step < row_bytes or len(data) < (h - 1) * step + row_bytes:
        raise UnknownEncoding(
            f"{enc} {w}x{h} needs rows of {row_bytes} bytes; got step={step} and {len(data)} bytes of data"
        )
    if len(data) < h * step:  # the last row's padding may be left out
        data = np.concatenate([data, np.zeros(h * step - len(data), np.uint8)])
    rows = data[: h * step].reshape(h, step)[:, :row_bytes]
    order = ">" if msg.is_bigendian else "<"
    pixels = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order)).reshape(h, w, channels)
    pixels = pixels.astype(np.dtype(dtype).newbyteorder("="), copy=False)
    img = pixels[:, :, 0] if channels == 1 else pixels
    return _to_rgb(img, enc, bgr_order=enc.startswith("bgr"), depth_max_m=depth_max_m)


def parse_format(fmt: str) -> tuple[str, str, str]:
    """``(source encoding, codec, encoder input order)`` from a CompressedImage ``format``.

    ``'rgb8; jpeg compressed bgr8'`` -> ``('rgb8', 'jpeg', 'bgr8')``; ``'jpeg'`` -> ``('', 'jpeg', '')``;
    ``'16UC1; compressedDepth png'`` -> ``('16uc1', 'compresseddepth png', '')``.
    """
    fmt = str(fmt).strip().lower()
    source, _, rest = fmt.rpartition(";") if ";" in fmt else ("", "", fmt)
    words = rest.split()
    order = ""
    if "compressed" in words and words.index("compressed") + 1 < len(words):
        order = words[words.index("compressed") + 1]
    codec = " ".join(w for w in words if w != "compressed" and w != order)
    return source.strip(), codec, order


def _payload(msg) -> tuple[np.ndarray, tuple[float, float] | None]:
    """The JPEG/PNG bytes of a CompressedImage, and compressedDepth's (A, B) when it has them."""
    _, codec, _ = parse_format(msg.format)
    data = np.asarray(msg.data, dtype=np.uint8)
    if "compresseddepth" not in codec:
        return data, None
    # compressed_depth_image_transport: ConfigHeader {int32 format; float depthParam[2]} + PNG
    if len(data) < 12:
        raise UnknownEncoding(f"compressedDepth payload of {len(data)} bytes is shorter than its header")
    return data[12:], struct.unpack("<ff", data[4:12].tobytes())


def declared_size(msg, msgtype: str) -> tuple[int, int]:
    """(width, height) a message says it holds, from its fields or its payload's header; nothing
    is decoded."""
    if msgtype != COMPRESSED_TYPE:
        return int(msg.width), int(msg.height)
    payload, _ = _payload(msg)
    size = image_size(np.ascontiguousarray(payload).data)
    if size is None:
        raise UnknownEncoding(f"CompressedImage payload of {len(payload)} bytes has no readable JPEG or PNG header "
                              f"(format {msg.format!r}; first bytes {payload[:8].tobytes().hex()})")
    return size


def decode_compressed(msg, *, depth_max_m: float, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` (JPEG or PNG, image_transport dialects) to RGB uint8."""
    import cv2

    source, codec, order = parse_format(msg.format)
    payload, depth_params = _payload(msg)
    head = payload[:8].tobytes()
    kind = "jpeg" if head.startswith(_JPEG_MAGIC) else "png" if head.startswith(_PNG_MAGIC) else None
    if kind is None:
        raise UnknownEncoding(
            f"unsupported CompressedImage format {msg.format!r}: payload is neither JPEG nor PNG "
            f"(first bytes {head.hex()})"
        )
    if not set(codec.split()) - {"compresseddepth"} <= {"jpeg", "jpg", "png"}:
        raise UnknownEncoding(f"unsupported CompressedImage format {msg.format!r} (reads jpeg and png)")
    reason = over_pixels(*declared_size(msg, COMPRESSED_TYPE), max_pixels)  # before any decoding
    if reason:
        raise UnknownEncoding(reason)
    bgr_order = order not in ("rgb8", "rgba8")
    if depth_params is None and source not in ("16uc1", "32fc1"):
        # An image to look at: let the decoder write RGB uint8 itself (grey expanded, alpha
        # dropped, 16-bit to its high byte), saving a full-frame channel swap per message.
        img = cv2.imdecode(payload, cv2.IMREAD_COLOR_RGB if bgr_order else cv2.IMREAD_COLOR)
        if img is None:
            raise UnknownEncoding(f"{kind} payload of {len(payload)} bytes does not decode (truncated?)")
        return img
    img = cv2.imdecode(payload, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise UnknownEncoding(f"{kind} payload of {len(payload)} bytes does not decode (truncated?)")
    if depth_params is not None and source == "32fc1" and img.dtype == np.uint16:
        # quantised inverse depth: depth = A / (q - B), q == 0 means no reading
        a, b = depth_params
        q = img.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(q > 0, a / (q - b), 0.0).astype(np.float32)
        return depth_to_u8(depth, millimetres=False, depth_max_m=depth_max_m)
    return _to_rgb(img, source, bgr_order=bgr_order, depth_max_m=depth_max_m)


def decode_image(msg, msgtype: str, *, depth_max_m: float, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    if msgtype == COMPRESSED_TYPE:
        return decode_compressed(msg, depth_max_m=depth_max_m, max_pixels=max_pixels)
    return decode_raw(msg, depth_max_m=depth_max_m, max_pixels=max_pixels)


def header_stamp_ns(raw: bytes | memoryview, *, ros2: bool) -> int:
    """``header.stamp`` in ns read straight from a serialised Image/CompressedImage (both start with
    a std_msgs/Header), without deserialising the pixels."""
    buf = memoryview(raw)
    if ros2:  # CDR: 4-byte encapsulation (byte 1: 0 big-, 1 little-endian), int32 sec, uint32 nanosec
        if len(buf) < 12:
            raise UnknownEncoding(f"message of {len(buf)} bytes is too short for a header")
        sec, nsec = struct.unpack(("<" if buf[1] == 1 else ">") + "iI", buf[4:12])
    else:  # ROS1: uint32 seq, uint32 secs, uint32 nsecs, little-endian
        if len(buf) < 12:
            raise UnknownEncoding(f"message of {len(buf)} bytes is too short for a header")
        sec, nsec = struct.unpack("<II", buf[4:12])
    return sec * 1_000_000_000 + nsec
