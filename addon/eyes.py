"""Eyes and mouth parts animated in Blender (paper §4.1): gaze toward a target Empty with seeded saccades, the lids
following the gaze, the pupil size and the teeth and tongue brightness through their materials.

The channels (all ordinary animatable Blender data):
- gaze: each eye object's `rotation_euler` (XYZ; zero is straight ahead, addon.scene), computed by core.anatomy.gaze
  toward `skin.mimetic.eyes.gaze_target` (an Empty), saccades (core.speech.saccades) added when asked;
- lids: the skin's shape keys LID_KEY_PREFIX + pitch (the lids at that gaze pitch, core.anatomy.eyelids), weighted by
  the eyes' pitch (tent weights between the knots, the rest pose at 0);
- pupil: `skin.mimetic.eyes.pupil_mm`, which a driver copies into the eye material's PUPIL_NODE; the material re-maps
  the iris texture radially (core.anatomy.shading.pupil_uv_radius) instead of drawing it again per frame;
- brightness: the teeth and tongue materials' MOUTH_NODE is driven by the mandible's opening channel
  (rotation_euler.x) and turned into a factor by a Map Range node (smoothstep: core.anatomy.shading.mouth_brightness),
  so it follows whatever moves the jaw: a pose, the Live Preview, the speech bake's keys; the eyes' APERTURE_NODE is
  driven by `skin.mimetic.eyes.aperture` (1 - the blink, keyed by the bake, set by the preview) and darkens the eye
  the same way (core.anatomy.shading.eye_brightness).

Lazy: none of this exists on a head until asked (`ensure_shading`, a gaze target set); a head without a gaze target
computes no gaze, keys no eye and has no lid keys.
"""

import numpy as np

from ..core.errors import MimeticError
from . import compat

PUPIL_NODE = "Mimetic Pupil"
MOUTH_NODE = "Mimetic Mouth Opening"
BRIGHTNESS_NODE = "Mimetic Brightness"
APERTURE_NODE = "Mimetic Lid Aperture"
EYE_BRIGHTNESS_NODE = "Mimetic Eye Brightness"
LID_KEY_PREFIX = "Mimetic lids gaze "
# Gaze pitches (degrees) of the lid keys: the vertical range of core.anatomy.gaze.GazeLimits in 7.5° steps. The keys
# blend linearly between knots while the lids turn about the eye centre and saturate (core.anatomy.eyelids); on the
# generic head the blend errs by at most 0.06 mm over -45..30° (0.24 mm with 15° steps), which the bake reports.
LID_KNOTS_DEG = (-45.0, -37.5, -30.0, -22.5, -15.0, -7.5, 7.5, 15.0, 22.5, 30.0)
EYE_ROLES = {"L": "EYE_L", "R": "EYE_R"}


# --- the target -------------------------------------------------------------------------------------------------

def gaze_target(skin):
    """The skin's gaze target object, or None (no gaze). Raises MimeticError when the target is part of the head
    itself (the eyes cannot look at their own head)."""
    from .scene import head_root

    target = skin.mimetic.eyes.gaze_target
    if target is None:
        return None
    if head_root(target) == skin:
        raise MimeticError(f"gaze target '{target.name}' is part of head '{skin.name}': choose an Empty outside "
                           f"the head")
    return target


def eye_objects(skin):
    """Side -> eye object of the head (a side without an eye is missing)."""
    from .scene import head_objects

    objs = head_objects(skin)
    return {s: objs[r] for s, r in EYE_ROLES.items() if r in objs}


def eye_centres(skin):
    """Side -> (3,) float64 eye centre, head frame (metres), from the head data (addon.scene.rest_frames)."""
    from .scene import rest_frames

    p = skin.mimetic
    centres = {item.name: np.array(item.co, float) for item in p.eye_centers}
    frames = rest_frames(np.array(p.skull_to_head, float).reshape(4, 4), np.array(p.tmj_origin, float),
                         np.array(p.tmj_axis, float), centres)
    return {s: frames[r][:3, 3].copy() for s, r in EYE_ROLES.items() if r in frames}


def parent_world(skin):
    """(4, 4) float64: the skin's world matrix without its own channels (parent world times parent inverse)."""
    if skin.parent is None:
        return np.eye(4)
    return np.array(skin.parent.matrix_world, float) @ np.array(skin.matrix_parent_inverse, float)


class GazeRig:
    """The gaze of one head toward its target: the eyes, their centres, optional saccades and lids. Built once
    (preview session, bake); `at` computes, `apply` writes. Raises MimeticError when the head has no eyes or the
    target is the head itself."""

    def __init__(self, skin, saccades=None, seed=None, eyelids=None):
        from ..core.speech.saccades import SaccadeParams

        self.skin = skin
        self.target = gaze_target(skin)
        if self.target is None:
            raise MimeticError(f"head '{skin.name}' has no gaze target (set one in the Eyes panel)")
        settings = skin.mimetic.eyes
        self.eyes = eye_objects(skin)
        if not self.eyes:
            raise MimeticError(f"head '{skin.name}' has no eyes to turn toward '{self.target.name}'")
        centres = eye_centres(skin)
        self.centres = {s: centres[s] for s in self.eyes}
        use = settings.saccades if saccades is None else saccades
        self.saccades = SaccadeParams() if use else None
        self.seed = int(settings.saccade_seed if seed is None else seed)
        self.eyelids = eyelids
        self._events = None
        self._horizon = 0.0

    def offsets(self, times):
        """(T, 2) float64 saccadic offsets (rad) at times (T,) s, or None without saccades. The events are drawn
        once and extended as time goes on (a preview calls this every frame)."""
        if self.saccades is None:
            return None
        t = np.asarray(times, float)
        if self._events is None or t.max() > self._horizon:
            self._horizon = max(60.0, 2.0 * float(t.max()))
            self._events = self.saccades.events(self._horizon, self.seed)
        return self.saccades.evaluate(self._events, t)

    def at(self, times, targets_head):
        """Side -> core.anatomy.gaze.Gaze at times (T,) s toward targets (T, 3) m in the head frame."""
        from ..core.anatomy.gaze import gaze_at

        offsets = self.offsets(times)
        return {s: gaze_at(c, targets_head, offsets=offsets, name=f"the {s} eye of '{self.skin.name}'")
                for s, c in self.centres.items()}

    def target_world(self):
        """(3,) float64 the target's world position now."""
        return np.array(self.target.matrix_world.translation, float)

    def to_head(self, world_points, skin_worlds):
        """(T, 3) head-frame points of world points (T, 3) under the skin's world matrices (T, 4, 4) or (4, 4)."""
        p = np.asarray(world_points, float).reshape(-1, 3)
        W = np.asarray(skin_worlds, float)
        inv = np.linalg.inv(W)
        if inv.ndim == 2:
            return p @ inv[:3, :3].T + inv[:3, 3]
        return np.einsum("tij,tj->ti", inv[:, :3, :3], p) + inv[:, :3, 3]

    def apply(self, gazes, i=0):
        """Write sample i of each side's gaze onto its eye's rotation channels."""
        for s, g in gazes.items():
            eye = self.eyes[s]
            eye.rotation_mode = 'XYZ'
            eye.rotation_euler = [float(x) for x in g.euler()[i]]

    def pitch(self, gazes):
        """(T,) float64 the eyes' mean pitch (rad): the lid keys' input."""
        return np.mean([g.pitch for g in gazes.values()], axis=0)


def aim_eyes(skin):
    """Turn the eyes toward the target now (no saccades): returns the note ("" when the target is in range)."""
    rig = GazeRig(skin, saccades=False)
    world = parent_world(skin) @ np.array(skin.matrix_basis, float)
    gazes = rig.at(np.zeros(1), rig.to_head(rig.target_world(), world))
    rig.apply(gazes)
    return "; ".join(g.note for g in gazes.values() if g.note)


def target_is_animated(target):
    """True when the target (or a parent) has animation data or constraints: its position must be read per frame."""
    obj = target
    while obj is not None:
        if obj.animation_data is not None or len(obj.constraints):
            return True
        obj = obj.parent
    return False


def target_path(target, frames, scene):
    """(T, 3) float64 world positions of the target at scene frames (T,): read once when it is still, else per
    frame (the scene's frame is put back)."""
    if not target_is_animated(target):
        return np.repeat(np.array(target.matrix_world.translation, float)[None], len(frames), axis=0)
    current = scene.frame_current, scene.frame_subframe
    out = np.empty((len(frames), 3))
    try:
        for i, f in enumerate(frames):
            scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))
            out[i] = target.matrix_world.translation
    finally:
        scene.frame_set(current[0], subframe=current[1])
    return out


# --- lids -------------------------------------------------------------------------------------------------------

def lid_weights(pitch):
    """(T, k) float64 weights of the lid keys (LID_KNOTS_DEG) for the eyes' pitch (T,) rad: tent functions with the
    rest pose as the knot at 0, so the keys blend to the piecewise-linear interpolation of the lids between knots."""
    knots = np.radians(np.array(sorted((*LID_KNOTS_DEG, 0.0))))
    p = np.clip(np.asarray(pitch, float), knots[0], knots[-1])
    w = np.zeros((len(p), len(knots)))
    j = np.clip(np.searchsorted(knots, p, side="right") - 1, 0, len(knots) - 2)
    u = (p - knots[j]) / (knots[j + 1] - knots[j])
    rows = np.arange(len(p))
    w[rows, j] += 1.0 - u
    w[rows, j + 1] += u
    zero = int(np.flatnonzero(knots == 0.0)[0])
    return np.delete(w, zero, axis=1)


def lid_key_displacements(eyelids, rest):
    """(k, n, 3) float64 displacement of the skin (head frame, metres) at each LID_KNOTS_DEG pitch, both eyes."""
    return np.stack([eyelids.displace(rest, 0.0, 0.0, np.radians(d), np.radians(d)) - rest for d in LID_KNOTS_DEG])


# --- materials --------------------------------------------------------------------------------------------------

def _driver(socket, target, path):
    """A driver copying `target`'s property `path` (an object's data path) into socket.default_value; no Python
    expression (drivers of type AVERAGE run without script auto-execution)."""
    socket.driver_remove("default_value")
    fc = socket.driver_add("default_value")
    d = fc.driver
    d.type = 'AVERAGE'
    var = d.variables.new()
    var.name = "value"
    var.type = 'SINGLE_PROP'
    var.targets[0].id_type = 'OBJECT'
    var.targets[0].id = target
    var.targets[0].data_path = path
    return fc


def _bsdf(tree):
    bsdf = next((n for n in tree.nodes if n.type == 'BSDF_PRINCIPLED'), None)
    if bsdf is None:
        raise MimeticError(f"material '{tree.id_data.name}' has no Principled BSDF to shade")
    return bsdf


def _darkening(mat, value_name, ramp_name, from_max, dark):
    """A Value node (named value_name) whose value darkens the material: Base Color x Map Range(value: 0..from_max
    -> dark..1, smoothstep). Idempotent: an existing chain is returned as it is. Returns the Value node."""
    tree = compat.material_node_tree(mat)
    nodes, links = tree.nodes, tree.links
    value = nodes.get(value_name)
    if value is not None:
        return value
    bsdf = _bsdf(tree)
    base = bsdf.inputs["Base Color"]
    if base.is_linked:
        source = base.links[0].from_socket
    else:
        colour = nodes.new("ShaderNodeRGB")
        colour.name = colour.label = f"Mimetic Base Colour ({value_name})"
        colour.outputs[0].default_value = tuple(base.default_value)
        colour.location = (bsdf.location[0] - 440, bsdf.location[1] + 60)
        source = colour.outputs[0]
    value = nodes.new("ShaderNodeValue")
    value.name = value.label = value_name
    ramp = nodes.new("ShaderNodeMapRange")
    ramp.name = ramp.label = ramp_name
    ramp.interpolation_type = 'SMOOTHSTEP'
    ramp.clamp = True
    ramp.inputs["From Min"].default_value = 0.0
    ramp.inputs["From Max"].default_value = from_max
    ramp.inputs["To Min"].default_value = dark
    ramp.inputs["To Max"].default_value = 1.0
    scale = nodes.new("ShaderNodeVectorMath")
    scale.name = f"Mimetic Darken ({value_name})"
    scale.operation = 'SCALE'
    links.new(value.outputs[0], ramp.inputs["Value"])
    links.new(source, scale.inputs[0])
    links.new(ramp.outputs["Result"], scale.inputs["Scale"])
    links.new(scale.outputs["Vector"], base)
    x, y = bsdf.location
    for k, n in enumerate((scale, ramp, value)):
        n.location = (x - 220 * (k + 1), y + 260)
    return value


def _mouth_material(mat, mandible):
    """Teeth / tongue: Base Color x brightness(mandible opening). Idempotent: an existing MOUTH_NODE is re-driven."""
    from ..core.anatomy.shading import MOUTH_DARK, MOUTH_OPEN_RAD

    opening = _darkening(mat, MOUTH_NODE, BRIGHTNESS_NODE, MOUTH_OPEN_RAD, MOUTH_DARK)
    _driver(opening.outputs[0], mandible, "rotation_euler[0]")
    return opening


def _eye_material(mat, skin):
    """Eye: the pupil (_pupil_material), then Base Color x brightness(lid aperture, skin.mimetic.eyes.aperture)."""
    from ..core.anatomy.shading import EYE_DARK

    pupil = _pupil_material(mat, skin)
    aperture = _darkening(mat, APERTURE_NODE, EYE_BRIGHTNESS_NODE, 1.0, EYE_DARK)
    _driver(aperture.outputs[0], skin, "mimetic.eyes.aperture")
    return pupil


def _pupil_material(mat, skin):
    """Eye: the iris image read through the radial pupil map, its diameter driven by skin.mimetic.eyes.pupil_mm."""
    from ..core.anatomy.eyes import IRIS_DIAMETER
    from ..core.anatomy.reference import EYE_RADIUS
    from ..core.anatomy.shading import TEXTURE_PUPIL_MM

    tree = compat.material_node_tree(mat)
    nodes, links = tree.nodes, tree.links
    pupil = nodes.get(PUPIL_NODE)
    if pupil is None:
        image = next((n for n in nodes if n.type == 'TEX_IMAGE'), None)
        if image is None:
            raise MimeticError(f"eye material '{mat.name}' has no iris image node to re-map for the pupil")
        mm_per_uv = 2.0 * EYE_RADIUS * 1e3
        p0, limbus = TEXTURE_PUPIL_MM / 2 / mm_per_uv, IRIS_DIAMETER / 2 * 1e3 / mm_per_uv

        def node(kind, **settings):
            n = nodes.new(kind)
            for k, v in settings.items():
                setattr(n, k, v)
            return n

        def math(op, a, b):
            n = node("ShaderNodeMath", operation=op)
            for i, x in enumerate((a, b)):
                if isinstance(x, (int, float)):
                    n.inputs[i].default_value = x
                else:
                    links.new(x, n.inputs[i])
            return n.outputs[0]

        def piece(value, f_min, f_max, t_max):
            m = node("ShaderNodeMapRange", clamp=True)
            for name, x in (("Value", value), ("From Min", f_min), ("From Max", f_max)):
                if isinstance(x, (int, float)):
                    m.inputs[name].default_value = x
                else:
                    links.new(x, m.inputs[name])
            m.inputs["To Min"].default_value = 0.0
            m.inputs["To Max"].default_value = t_max
            return m.outputs["Result"]

        # core.anatomy.shading.pupil_uv_radius as three clamped pieces, in UV units about (0.5, 0.5).
        pupil = node("ShaderNodeValue", name=PUPIL_NODE, label=PUPIL_NODE)
        coords = node("ShaderNodeTexCoord")
        centred = node("ShaderNodeVectorMath", operation='SUBTRACT')
        links.new(coords.outputs["UV"], centred.inputs[0])
        centred.inputs[1].default_value = (0.5, 0.5, 0.0)
        rho = node("ShaderNodeVectorMath", operation='LENGTH')
        links.new(centred.outputs["Vector"], rho.inputs[0])
        r = rho.outputs["Value"]
        p = math('MULTIPLY', pupil.outputs[0], 0.5 / mm_per_uv)
        inner = piece(r, 0.0, p, p0)
        iris = piece(r, p, limbus, limbus - p0)
        outer = math('MAXIMUM', math('SUBTRACT', r, limbus), 0.0)
        looked_up = math('ADD', math('ADD', inner, iris), outer)
        factor = math('DIVIDE', looked_up, math('MAXIMUM', r, 1e-6))
        scaled = node("ShaderNodeVectorMath", operation='SCALE')
        links.new(centred.outputs["Vector"], scaled.inputs[0])
        links.new(factor, scaled.inputs["Scale"])
        uv = node("ShaderNodeVectorMath", operation='ADD')
        links.new(scaled.outputs["Vector"], uv.inputs[0])
        uv.inputs[1].default_value = (0.5, 0.5, 0.0)
        links.new(uv.outputs["Vector"], image.inputs["Vector"])
        x, y = image.location
        pupil.location = (x - 900, y - 200)
        coords.location = (x - 900, y + 100)
    _driver(pupil.outputs[0], skin, "mimetic.eyes.pupil_mm")
    return pupil


def ensure_shading(skin):
    """Give the head's eye, teeth and tongue materials their Mimetic nodes and drivers (idempotent). Returns the
    list of materials changed; a head without eyes or mouth parts has nothing to change."""
    from .scene import head_objects

    objs = head_objects(skin)
    done = []
    seen = set()
    mandible = objs.get("MANDIBLE")
    for role in ("TEETH_UPPER", "TEETH_LOWER", "TONGUE"):
        obj = objs.get(role)
        if obj is None or mandible is None:
            continue
        for mat in obj.data.materials:
            if mat is not None and mat.name not in seen:
                seen.add(mat.name)
                _mouth_material(mat, mandible)
                done.append(mat)
    for role in EYE_ROLES.values():
        obj = objs.get(role)
        if obj is None:
            continue
        for mat in obj.data.materials:
            if mat is not None and mat.name not in seen:
                seen.add(mat.name)
                _eye_material(mat, skin)
                done.append(mat)
    return done


def pupil_changed(pg, context):
    """The pupil or the lid aperture changed: make sure the eye material reads them (the first change builds the
    nodes)."""
    from .scene import head_root

    skin = head_root(pg.id_data)
    if skin is None:
        return
    objs = eye_objects(skin)
    mats = [m for o in objs.values() for m in o.data.materials if m is not None]
    if any(PUPIL_NODE not in compat.material_node_tree(m).nodes or APERTURE_NODE not in
           compat.material_node_tree(m).nodes for m in mats):
        try:
            ensure_shading(skin)
        except MimeticError as e:
            skin.mimetic.eyes.note = str(e)


def target_changed(pg, context):
    """A new gaze target: set up the materials and aim the eyes at it (an update callback cannot report: a problem
    is kept in skin.mimetic.eyes.note)."""
    from .scene import head_root

    skin = head_root(pg.id_data)
    if skin is None:
        return
    settings = skin.mimetic.eyes
    try:
        if settings.gaze_target is None:
            settings.note = ""
            return
        ensure_shading(skin)
        view_layer = getattr(context, "view_layer", None)
        if view_layer is not None:
            view_layer.update()              # a target just made or moved from Python: its world matrix
        settings.note = aim_eyes(skin)
    except MimeticError as e:
        settings.note = str(e)
