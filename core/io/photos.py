"""Photos of the person and the point pairs clicked on them (issue 13): reading images with a clear message for what
cannot be used, their EXIF focal length, and the pairs file.

Pixel coordinates are those of the stored image as Blender's Image Editor shows it (x right, y down from the top-left
corner of the top-left pixel; EXIF orientation not applied), so pairs clicked in Blender and pairs given in a file
mean the same pixels.

The pairs file (JSON):

    {"photos": [{"file": "front.jpg", "focal_35mm": 50,
                 "pairs": [{"landmark": "nose_tip", "px": [1012.5, 840.0]},
                           {"point": [0.031, -0.082, 0.004], "px": [1180.0, 702.5]}, ...]}, ...]}

A pair's 3-D point is a landmark of the head (by name) or a point in the head frame, metres. focal_35mm (optional)
overrides the photo's EXIF value.
"""

import json
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MimeticError
from ..texture.calibration import PhotoPoints

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp", ".exr")
# The largest photo read (pixels): a 20000 x 20000 image would take 1.2 GB decoded; the bake needs far fewer.
MAX_PIXELS = 100_000_000


def list_photos(folder: str | os.PathLike[str]) -> list[Path]:
    """The image files in `folder` (PHOTO_SUFFIXES, sorted by name). Raises MimeticError when it is not a folder or
    holds none."""
    d = Path(folder)
    if not d.is_dir():
        raise MimeticError(f"{d}: not a folder of photos")
    found = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES)
    if not found:
        raise MimeticError(f"{d}: no photos in it (looked for {', '.join(PHOTO_SUFFIXES)})")
    return found


def _jpeg_segments(data):
    """(marker, payload) of a JPEG's header segments, up to the start of the scan."""
    i = 2
    while i + 4 <= len(data) and data[i] == 0xFF:
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = struct.unpack(">H", data[i + 2:i + 4])[0]
        yield marker, data[i + 4:i + 2 + length]
        if marker == 0xDA:
            return
        i += 2 + length


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) px from a PNG's or JPEG's header bytes, without decoding; None for other formats."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if data[:2] == b"\xff\xd8":
        for marker, payload in _jpeg_segments(data):
            # SOF0-SOF15 except DHT (C4), JPG (C8) and DAC (CC) carry the frame size.
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC) and len(payload) >= 5:
                h, w = struct.unpack(">HH", payload[1:5])
                return int(w), int(h)
    return None


def exif_focal_35mm(data: bytes) -> float | None:
    """FocalLengthIn35mmFilm (EXIF tag 0xA405, mm) from a JPEG's APP1 Exif segment; None when absent or unreadable
    (EXIF 2.3, CIPA DC-008: a TIFF header, IFD0, and the Exif IFD it points to with tag 0x8769)."""
    if data[:2] != b"\xff\xd8":
        return None
    for marker, payload in _jpeg_segments(data):
        if marker != 0xE1 or payload[:6] != b"Exif\x00\x00":
            continue
        tiff = payload[6:]
        try:
            order = {b"II": "<", b"MM": ">"}[tiff[:2]]

            def entries(offset):
                count = struct.unpack(order + "H", tiff[offset:offset + 2])[0]
                for k in range(count):
                    e = offset + 2 + 12 * k
                    tag, kind, n = struct.unpack(order + "HHI", tiff[e:e + 8])
                    yield tag, kind, n, tiff[e + 8:e + 12]

            ifd0 = struct.unpack(order + "I", tiff[4:8])[0]
            exif = next((struct.unpack(order + "I", raw)[0] for tag, _, _, raw in entries(ifd0) if tag == 0x8769),
                        None)
            if exif is None:
                return None
            for tag, kind, _, raw in entries(exif):
                if tag == 0xA405 and kind == 3:               # SHORT
                    value = struct.unpack(order + "H", raw[:2])[0]
                    return float(value) if value > 0 else None
        except (KeyError, struct.error, IndexError):
            return None
    return None


def read_photo(path: str | os.PathLike[str]) -> tuple[np.ndarray, dict[str, Any]]:
    """A photo as (h, w, 3) RGB, uint8 or uint16 as stored (grey repeated to three channels, alpha dropped; a CMYK
    JPEG converted by the decoder), row 0 at the top, and info: size (w, h), focal_35mm (EXIF, or None), depth
    (bits per channel), channels (as stored). Raises MimeticError naming the file when it cannot be read, is not an
    image, or is larger than MAX_PIXELS."""
    import cv2

    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise MimeticError(f"{p}: cannot read the photo ({e.strerror or e})") from None
    size = header_size(data)
    if size is not None and size[0] * size[1] > MAX_PIXELS:
        raise MimeticError(f"{p}: the photo is {size[0]} x {size[1]} px, more than the {MAX_PIXELS // 10**6} "
                           f"megapixels Mimetic reads; scale it down first (clicked points scale with it)")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise MimeticError(f"{p}: not an image OpenCV can read (a photo must be JPEG, PNG, TIFF, BMP, WebP or EXR)")
    if img.shape[0] * img.shape[1] > MAX_PIXELS:
        raise MimeticError(f"{p}: the photo is {img.shape[1]} x {img.shape[0]} px, more than the "
                           f"{MAX_PIXELS // 10**6} megapixels Mimetic reads; scale it down first")
    channels = 1 if img.ndim == 2 else img.shape[2]
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = img[:, :, :3]
    elif img.shape[2] != 3:
        raise MimeticError(f"{p}: a {img.shape[2]}-channel image is not a colour photo")
    if img.dtype not in (np.uint8, np.uint16):
        if img.dtype == np.float32:
            # An EXR is linear light: encode it as the other photos are (sRGB) so one pipeline takes them all.
            from ..texture.atlas import linear_to_srgb

            img = linear_to_srgb(np.nan_to_num(img, nan=0.0, posinf=1.0, neginf=0.0))
        else:
            raise MimeticError(f"{p}: pixel type {img.dtype} is not a photo's (8 or 16 bits, or float EXR)")
    rgb = np.ascontiguousarray(img[:, :, ::-1])
    depth = {np.dtype(np.uint8): 8, np.dtype(np.uint16): 16}.get(img.dtype, 32)
    return rgb, {"size": (int(rgb.shape[1]), int(rgb.shape[0])), "focal_35mm": exif_focal_35mm(data),
                 "depth": depth, "channels": channels}


def _number_list(value, n, where):
    if not (isinstance(value, list) and len(value) == n and all(isinstance(x, (int, float)) and
                                                                not isinstance(x, bool) for x in value)):
        raise MimeticError(f"{where}: expected a list of {n} numbers, got {json.dumps(value)[:60]}")
    out = np.array(value, np.float64)
    if not np.isfinite(out).all():
        raise MimeticError(f"{where}: non-finite coordinate")
    return out


def read_photo_points(path: str | os.PathLike[str], landmarks: dict[str, np.ndarray]) -> list[PhotoPoints]:
    """The pairs file (module docstring) with each landmark name resolved through `landmarks` (name -> (3,) m, head
    frame). Raises MimeticError naming the file, the photo and the pair for anything it cannot use."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except OSError as e:
        raise MimeticError(f"{p}: cannot read the pairs file ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise MimeticError(f"{p}: not JSON (line {e.lineno}: {e.msg})") from None
    photos = doc.get("photos") if isinstance(doc, dict) else None
    if not isinstance(photos, list) or not photos:
        raise MimeticError(f"{p}: expected {{\"photos\": [{{\"file\": ..., \"pairs\": [...]}}, ...]}}")
    out = []
    for i, entry in enumerate(photos):
        where = f"{p}: photo {i + 1}"
        if not isinstance(entry, dict) or not isinstance(entry.get("file"), str):
            raise MimeticError(f"{where}: each photo needs a \"file\" name")
        where = f"{p}: {entry['file']}"
        focal = entry.get("focal_35mm")
        if focal is not None and not (isinstance(focal, (int, float)) and 0 < focal < 10000):
            raise MimeticError(f"{where}: focal_35mm must be a positive number of millimetres, got {focal!r}")
        pairs = entry.get("pairs")
        if not isinstance(pairs, list):
            raise MimeticError(f"{where}: \"pairs\" must be a list of {{\"landmark\" or \"point\", \"px\"}}")
        labels, X, x = [], [], []
        for k, pair in enumerate(pairs):
            at = f"{where}, pair {k + 1}"
            if not isinstance(pair, dict) or "px" not in pair or ("landmark" in pair) == ("point" in pair):
                raise MimeticError(f"{at}: a pair is {{\"landmark\": NAME, \"px\": [x, y]}} or "
                                   f"{{\"point\": [x, y, z], \"px\": [x, y]}}")
            if "landmark" in pair:
                name = pair["landmark"]
                if name not in landmarks:
                    known = ", ".join(sorted(landmarks)[:12])
                    raise MimeticError(f"{at}: the head has no landmark '{name}' (it has {known}"
                                       f"{', ...' if len(landmarks) > 12 else ''})")
                labels.append(str(name))
                X.append(np.asarray(landmarks[name], np.float64))
            else:
                labels.append(f"point {k + 1}")
                X.append(_number_list(pair["point"], 3, at))
            x.append(_number_list(pair["px"], 2, at))
        out.append(PhotoPoints(entry["file"], None if focal is None else float(focal), labels,
                               np.array(X).reshape(-1, 3), np.array(x).reshape(-1, 2)))
    names = [q.file for q in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise MimeticError(f"{p}: {', '.join(dup)} listed more than once")
    return out
