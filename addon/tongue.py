"""The tongue's part of a speech bake (paper §4.1, issue 14 item 2): one shape key per tongue parameter
(core.anatomy.tongue_shapes) on the tongue object, each weighted by its coarticulated curve; the tongue object stays a
child of the mandible, so the keyed shape rides on the jaw's keyed rotation.

The keys are named like the skin's (addon.speech: a temporary prefix while written, the final one once the bake is in
place) and listed in the bake record under "tongue_keys", so removing or re-baking replaces exactly them. A head
without a tongue, or whose tongue mesh no longer matches the head data, gets no tongue keys (a warning says why).

The Live Preview of a line shapes the tongue as well (PreviewTongue): its shape is kinematic (no simulation), so the
main thread sets it from the line's curves at the simulated time of the frame the skin shows.
"""

import numpy as np

from ..core.anatomy import frames as part_frames
from ..core.errors import MimeticError

RECORD_KEYS = "tongue_keys"
RECORD_BASIS = "tongue_basis"


def local_displacements(head, count):
    """name -> (count, 3) float32 displacement at full value in the tongue object's local frame (the jaw's rest frame
    J, metres), or a str saying why there are none."""
    from ..core.anatomy.tongue_shapes import SHAPES, TongueRig

    mesh = head.parts.get("tongue")
    if mesh is None:
        return "the head has no tongue"
    if len(mesh.vertices) != count:
        return (f"the tongue object has {count} vertices, the head data {len(mesh.vertices)}: no tongue keys "
                f"(rebuild the head to animate the tongue)")
    try:
        rig = TongueRig(mesh.vertices, head.tmj_origin, head.tmj_axis)
    except MimeticError as e:
        return str(e)
    J = part_frames.jaw_frame(head.skull_to_head, head.tmj_origin, head.tmj_axis)
    # Skull-frame displacement -> head frame (the affine's linear part) -> the jaw's rest frame (J's inverse).
    L = np.linalg.inv(J)[:3, :3] @ np.asarray(head.skull_to_head, float)[:3, :3]
    return {name: (rig.displacement(name) @ L.T).astype(np.float32) for name in SHAPES}


def write_keys(tongue, head, curves, frames, made, prefix, new_action, add_curve, push_to_track):
    """Shape keys (names prefix + 'tongue ' + parameter) on the `tongue` object, keyed by the curves, with their
    action on an NLA track. Returns (key names, action name or None, made_basis, note or None)."""
    if tongue is None:
        return [], None, False, "the head has no tongue object"
    values = curves.tongue
    if not values:
        return [], None, False, "the curves carry no tongue parameters"
    mesh = tongue.data
    shapes = local_displacements(head, len(mesh.vertices))
    if isinstance(shapes, str):
        return [], None, False, shapes
    made_basis = False
    if mesh.shape_keys is None:
        tongue.shape_key_add(name="Basis", from_mix=False)
        made_basis = True
        made.append(("tongue_basis", tongue))
    key = mesh.shape_keys
    assert key is not None        # the Basis above made it
    ref = key.reference_key
    n = len(mesh.vertices)
    rest = np.empty(3 * n, np.float32)
    ref.points.foreach_get("co", rest)
    action, fcurves, slot = new_action(prefix + "Speech Tongue", 'KEY', key)
    made.append(("action", action.name))
    names = []
    for name, d in shapes.items():
        if name not in values:
            continue            # curves made without that shape (a jaw compensation)
        kb = tongue.shape_key_add(name=prefix + "tongue " + name[len("tongue_"):], from_mix=False)
        made.append(("tongue_key", tongue, kb.name))
        kb.relative_key = ref
        kb.points.foreach_set("co", np.ascontiguousarray(rest + d.ravel(), np.float32))
        kb.value = 0.0
        names.append(kb.name)
        add_curve(fcurves, f'key_blocks["{kb.name}"].value', 0, frames, values[name])
    push_to_track(key, action, slot, frames[0], made)
    return names, action.name, made_basis, None


def remove_key(tongue, name):
    """Remove the key block `name` from the tongue object, if it is there."""
    if tongue is None or tongue.data.shape_keys is None:
        return
    kb = tongue.data.shape_keys.key_blocks.get(name)
    if kb is not None:
        tongue.shape_key_remove(kb)


def remove_keys(tongue, record):
    """Remove a bake's tongue keys (record[RECORD_KEYS]) and, when the bake made it and nothing else is left, the
    Basis."""
    if tongue is None:
        return
    for name in record.get(RECORD_KEYS, []):
        remove_key(tongue, name)
    key = tongue.data.shape_keys
    if record.get(RECORD_BASIS) and key is not None and len(key.key_blocks) == 1:
        tongue.shape_key_clear()


def rename_keys(tongue, record, src, dst, renamed):
    """Rename a bake's tongue keys from prefix src to prefix dst (logged in `renamed` for undo); returns the names."""
    key = tongue.data.shape_keys if tongue is not None else None
    out = []
    for name in record.get(RECORD_KEYS, []):
        kb = key.key_blocks.get(name) if key is not None else None
        if kb is None:
            continue
        renamed.append((kb, kb.name))
        kb.name = dst + name[len(src):]
        out.append(kb.name)
    return out


class PreviewTongue:
    """The tongue during a line's Live Preview (addon.live): positions rest + Σ_k value_k(t) · displacement_k written
    onto the tongue object for the simulated time t of the frame on display, the curves (core.speech.performance.
    SpeechCurves) linearly interpolated. The tongue's shown positions are saved and put back by restore()
    (addon.shown_positions: an earlier bake's keys are muted meanwhile). Build it with preview_tongue()."""

    def __init__(self, tongue, fields, curves):
        from .shown_positions import ShownPositions

        self.tongue = tongue
        self.shown = ShownPositions(tongue.data)
        n = len(tongue.data.vertices)
        self.rest = self.shown.saved.reshape(n, 3).copy()
        values = curves.tongue
        self.names = [k for k in fields if k in values]
        self.fields = np.stack([fields[k] for k in self.names]).astype(np.float32)        # (p, n, 3)
        self.times = np.asarray(curves.times, np.float64)
        self.values = np.stack([np.asarray(values[k], np.float64) for k in self.names])    # (p, frames)
        self.buffer = np.empty((n, 3), np.float32)

    def at(self, t):
        """(p,) the tongue parameters at simulated time t (s), in the order of self.names."""
        return np.array([np.interp(float(t), self.times, v) for v in self.values])

    def apply(self, t):
        w = self.at(t).astype(np.float32)
        np.einsum("p,pnd->nd", w, self.fields, out=self.buffer)
        self.buffer += self.rest
        self.shown.write(self.buffer.ravel())

    def restore(self):
        self.shown.restore()


def preview_tongue(skin, head, curves):
    """A PreviewTongue for the head of `skin` along `curves`, or (None, why) when there is nothing to shape: no
    tongue object, no tongue curves, or a tongue mesh that no longer matches the head data."""
    from .scene import head_objects

    tongue = head_objects(skin).get("TONGUE")
    if tongue is None:
        return None, "the head has no tongue object"
    if not any(np.any(np.asarray(v) != 0) for v in curves.tongue.values()):
        return None, "the line does not move the tongue"
    fields = local_displacements(head, len(tongue.data.vertices))
    if isinstance(fields, str):
        return None, fields
    return PreviewTongue(tongue, fields, curves), None
