"""Point pairs clicked on photos in Blender's Image Editor (issue 13 item 1): a numbered, editable, deletable list
per photo, stored on the head's skin (`mimetic.photos`), and the same pairs as the pairs file (core.io.photos).

The pick tool's logic is `PhotoPairPicker`, a plain class the modal operator (operators.photo_pairs) drives and tests
drive directly (background Blender runs no modal operators). It asks for the head's landmarks in PAIR_ORDER (the
ones a photo usually shows, spread in depth), skipping those already paired on the photo; a click sets the asked one
and moves on; selecting a pair's name asks for it again (to redo it); removing deletes it.

Pixels: the Image Editor's view coordinates are the image's UV (0..1, v up); a pair stores the pixel as the pairs
file does, x right and y down from the image's top-left corner (`view_to_pixel`).
"""

import json
import os

import numpy as np

import bpy

from ..core.errors import MimeticError

# The order the picker asks for landmarks: the face's corners and tips first, then the sides.
PAIR_ORDER = ("eye_inner_L", "eye_inner_R", "eye_outer_L", "eye_outer_R", "nose_tip", "subnasale", "nasion",
              "lip_corner_L", "lip_corner_R", "upper_lip", "lower_lip", "chin", "menton", "glabella", "forehead",
              "zygion_L", "zygion_R", "tragus_L", "tragus_R", "gonion_L", "gonion_R", "supraorbital_L",
              "supraorbital_R", "infraorbital_L", "infraorbital_R", "rhinion", "mid_philtrum", "mentolabial")


def view_to_pixel(image, view):
    """The pixel (x right, y down from the top-left corner) of Image Editor view coordinates (u, v: 0..1, v up)."""
    w, h = image.size
    return float(view[0]) * w, (1.0 - float(view[1])) * h


def photo_entry(skin, image, create=True):
    """The skin's entry (MIMETIC_PG_photo) for `image`; a new one when create and there is none, else None."""
    for entry in skin.mimetic.photos:
        if entry.image == image:
            return entry
    if not create:
        return None
    entry = skin.mimetic.photos.add()
    entry.name = image.name
    entry.image = image
    return entry


class PhotoPairPicker:
    """The pairs of one photo of a head: what is asked next, set, redo, delete (module doc)."""

    def __init__(self, skin, image):
        from .scene import head_root, read_head

        if skin is None or head_root(skin) is not skin:
            raise MimeticError(f"object '{getattr(skin, 'name', None)}' is not the skin of a Mimetic head")
        if image is None or image.size[0] == 0 or image.size[1] == 0:
            raise MimeticError("no photo to pick pairs on: open a photo in the Image Editor")
        self.skin = skin
        self.image = image
        self.names = [k for k in PAIR_ORDER if k in read_head(skin).landmarks] or sorted(read_head(skin).landmarks)
        self.entry = photo_entry(skin, image)
        if not self.entry.asked:
            self.entry.asked = self._next() or ""

    def _next(self):
        done = {p.name for p in self.entry.pairs}
        return next((k for k in self.names if k not in done), None)

    @property
    def current(self):
        """The landmark the next pick sets (None: every one is paired)."""
        return self.entry.asked or None

    def pick(self, px):
        """Set the asked landmark's pair at pixel px (x right, y down). Returns (name, index) or None when nothing
        is asked or the pixel lies outside the photo."""
        name = self.current
        w, h = self.image.size
        if name is None or not (0 <= px[0] <= w and 0 <= px[1] <= h):
            return None
        pair = next((p for p in self.entry.pairs if p.name == name), None)
        if pair is None:
            pair = self.entry.pairs.add()
            pair.name = name
        pair.px = (float(px[0]), float(px[1]))
        self.entry.asked = self._next() or ""
        return name, list(self.entry.pairs).index(pair)

    def select(self, name):
        """Ask for `name` next (to redo its pair, or to add one the order skipped)."""
        if name not in self.names:
            raise MimeticError(f"head '{self.skin.name}' has no landmark '{name}'")
        self.entry.asked = name

    def remove(self, name):
        """Delete the pair of `name`; it is asked for next. Returns whether there was one."""
        for i, p in enumerate(self.entry.pairs):
            if p.name == name:
                self.entry.pairs.remove(i)
                self.entry.asked = name
                return True
        return False


def _image_path(image):
    path = bpy.path.abspath(image.filepath) if image.filepath else ""
    if not path or not os.path.isfile(path):
        raise MimeticError(f"photo '{image.name}' has no file on disk (it is packed or generated); the bake reads "
                           f"the photo files: save it, or load it from a file")
    return os.path.normpath(path)


def pairs_document(skin):
    """The skin's stored pairs as a pairs-file document (core.io.photos), photos by file name, and file name ->
    path. Raises MimeticError when the head has no pairs or a photo has no file."""
    photos, paths = [], {}
    for entry in skin.mimetic.photos:
        if entry.image is None or not len(entry.pairs):
            continue
        path = _image_path(entry.image)
        name = os.path.basename(path)
        if name in paths and paths[name] != path:
            raise MimeticError(f"two photos of head '{skin.name}' share the file name {name}; rename one")
        paths[name] = path
        doc = {"file": name, "pairs": [{"landmark": p.name, "px": [float(p.px[0]), float(p.px[1])]}
                                       for p in entry.pairs]}
        if entry.focal_35mm > 0:
            doc["focal_35mm"] = float(entry.focal_35mm)
        photos.append(doc)
    if not photos:
        raise MimeticError(f"head '{skin.name}' has no pairs clicked on photos (open a photo in the Image Editor and "
                           f"pick pairs, or give a pairs file)")
    return {"photos": photos}, paths


def export_pairs(skin, path):
    """Write the stored pairs as a pairs file (JSON) at path. Returns the number of pairs written."""
    doc, _ = pairs_document(skin)
    with open(path, "w") as f:
        json.dump(doc, f, indent=2)
    return sum(len(p["pairs"]) for p in doc["photos"])


def import_pairs(skin, path, folder=None):
    """Read a pairs file into the head's stored pairs: each photo is loaded from `folder` (default: the file's
    folder) and its pairs replace the stored ones. Landmarks are checked against the head. Returns the number of
    pairs read."""
    from ..core.io.photos import read_photo_points
    from .scene import read_head

    points = read_photo_points(path, read_head(skin).landmark_positions())
    folder = folder or os.path.dirname(os.path.abspath(path))
    for q in points:
        if any(name.startswith("point ") for name in q.labels):
            raise MimeticError(f"{path}: {q.file}: pairs on head-frame points cannot be stored on the head (only "
                               f"landmark pairs are); bake from the file instead")
    images = []
    for q in points:
        file = os.path.join(folder, q.file)
        if not os.path.isfile(file):
            raise MimeticError(f"{path}: photo '{q.file}' is not in {folder}")
        images.append(bpy.data.images.load(file, check_existing=True))
    count = 0
    for q, image in zip(points, images):
        entry = photo_entry(skin, image)
        entry.pairs.clear()
        for name, px in zip(q.labels, q.points_2d):
            pair = entry.pairs.add()
            pair.name = name
            pair.px = tuple(np.asarray(px, float))
            count += 1
        entry.focal_35mm = q.focal_35mm or 0.0
        entry.asked = ""
    return count
