"""core.io.photos: photos read as stored (8/16 bit, grey, alpha), sizes and EXIF focal lengths from headers built here
byte by byte, the pairs file, and a clear message for each thing that cannot be used."""

import json
import struct

import cv2
import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.io.photos import exif_focal_35mm, header_size, list_photos, read_photo, read_photo_points


def exif_segment(focal, order="<"):
    """An APP1 Exif segment: TIFF header, IFD0 with one entry (the Exif IFD pointer), the Exif IFD with
    FocalLengthIn35mmFilm (SHORT)."""
    mark = b"II" if order == "<" else b"MM"
    tiff = mark + struct.pack(order + "HI", 42, 8)
    ifd0 = struct.pack(order + "H", 1) + struct.pack(order + "HHII", 0x8769, 4, 1, 8 + 2 + 12 + 4) + b"\0\0\0\0"
    value = struct.pack(order + "H", focal) + b"\0\0"
    exif = struct.pack(order + "H", 2) + struct.pack(order + "HHI", 0x829A, 5, 1) + b"\0\0\0\0" \
        + struct.pack(order + "HHI", 0xA405, 3, 1) + value + b"\0\0\0\0"
    payload = b"Exif\0\0" + tiff + ifd0 + exif
    return b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload


def jpeg(w=64, h=48, focal=None, order="<"):
    ok, buf = cv2.imencode(".jpg", np.full((h, w, 3), 128, np.uint8))
    data = buf.tobytes()
    return data[:2] + exif_segment(focal, order) + data[2:] if focal else data


def test_sizes_and_focal_lengths_come_from_the_headers(tmp_path):
    assert header_size(jpeg(64, 48)) == (64, 48)
    assert header_size(cv2.imencode(".png", np.zeros((7, 9, 3), np.uint8))[1].tobytes()) == (9, 7)
    assert header_size(b"BM not a header") is None
    assert exif_focal_35mm(jpeg(focal=50)) == 50.0
    assert exif_focal_35mm(jpeg(focal=28, order=">")) == 28.0
    assert exif_focal_35mm(jpeg()) is None
    (tmp_path / "a.jpg").write_bytes(jpeg(80, 60, focal=35))
    img, info = read_photo(tmp_path / "a.jpg")
    assert img.shape == (60, 80, 3) and info["focal_35mm"] == 35.0 and info["size"] == (80, 60)


def test_photos_are_read_as_stored(tmp_path):
    deep = np.zeros((5, 6, 3), np.uint16)
    deep[..., 2] = 65535                                   # BGR on disk: red in RGB
    cv2.imwrite(str(tmp_path / "deep.png"), deep)
    img, info = read_photo(tmp_path / "deep.png")
    assert img.dtype == np.uint16 and img[0, 0].tolist() == [65535, 0, 0] and info["depth"] == 16
    cv2.imwrite(str(tmp_path / "grey.png"), np.full((4, 4), 200, np.uint8))
    img, info = read_photo(tmp_path / "grey.png")
    assert img.shape == (4, 4, 3) and (img == 200).all() and info["channels"] == 1
    cv2.imwrite(str(tmp_path / "alpha.png"), np.full((4, 4, 4), 10, np.uint8))
    assert read_photo(tmp_path / "alpha.png")[0].shape == (4, 4, 3)


def test_what_cannot_be_a_photo_is_named(tmp_path):
    (tmp_path / "notes.jpg").write_text("not an image")
    with pytest.raises(MimeticError, match="notes.jpg: not an image OpenCV can read"):
        read_photo(tmp_path / "notes.jpg")
    with pytest.raises(MimeticError, match="missing.jpg: cannot read the photo"):
        read_photo(tmp_path / "missing.jpg")
    # A 20000 x 20000 PNG is refused from its header, before anything is decoded.
    head = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + struct.pack(">II", 20000, 20000) + b"\x08\x02"
    (tmp_path / "huge.png").write_bytes(head + b"\0" * 64)
    with pytest.raises(MimeticError, match="huge.png: the photo is 20000 x 20000 px, more than the 100 megapixels"):
        read_photo(tmp_path / "huge.png")
    with pytest.raises(MimeticError, match="no photos in it"):
        list_photos(_empty(tmp_path))
    with pytest.raises(MimeticError, match="not a folder of photos"):
        list_photos(tmp_path / "nowhere")
    assert [p.name for p in list_photos(tmp_path)] == ["huge.png", "notes.jpg"]


def _empty(tmp_path):
    d = tmp_path / "empty"
    d.mkdir()
    return d


def test_the_pairs_file_resolves_landmarks_and_names_what_is_wrong(tmp_path):
    lm = {"nose_tip": np.array([0.0, -0.1, 0.0]), "chin": np.array([0.0, -0.08, -0.09])}
    good = {"photos": [{"file": "front.jpg", "focal_35mm": 50,
                        "pairs": [{"landmark": "nose_tip", "px": [10, 20]}, {"point": [0.01, -0.05, 0.02],
                                                                             "px": [30.5, 40]}]}]}
    path = tmp_path / "pairs.json"
    path.write_text(json.dumps(good))
    (q,) = read_photo_points(path, lm)
    assert q.file == "front.jpg" and q.focal_35mm == 50 and q.labels == ["nose_tip", "point 2"]
    assert np.allclose(q.points_3d, [[0, -0.1, 0], [0.01, -0.05, 0.02]]) and np.allclose(q.points_2d[1], [30.5, 40])

    def refused(doc, pattern):
        path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
        with pytest.raises(MimeticError, match=pattern):
            read_photo_points(path, lm)

    refused("{\n  \"photos\": [,]\n}", r"pairs.json: not JSON \(line 2")
    refused({"pictures": []}, "expected")
    refused({"photos": [{"pairs": []}]}, "photo 1: each photo needs a \"file\" name")
    refused({"photos": [{"file": "a.jpg", "pairs": [{"landmark": "ear", "px": [1, 2]}]}]},
            "a.jpg, pair 1: the head has no landmark 'ear' \\(it has chin, nose_tip\\)")
    refused({"photos": [{"file": "a.jpg", "pairs": [{"landmark": "chin", "point": [0, 0, 0], "px": [1, 2]}]}]},
            "a.jpg, pair 1: a pair is")
    refused({"photos": [{"file": "a.jpg", "pairs": [{"point": [0, 0], "px": [1, 2]}]}]},
            "a.jpg, pair 1: expected a list of 3 numbers")
    refused({"photos": [{"file": "a.jpg", "focal_35mm": -3, "pairs": []}]}, "a.jpg: focal_35mm must be a positive")
    refused({"photos": [{"file": "a.jpg", "pairs": []}, {"file": "a.jpg", "pairs": []}]}, "a.jpg listed more than once")
