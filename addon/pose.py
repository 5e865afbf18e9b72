"""Posing a head in Blender: the pose properties (each muscle's contraction and protrusion, the jaw on the skin) go
through the engine's static solve (paper §5.3: the skin's equilibrium for fixed parameters) into the skin's vertex
positions, and the jaw into the mandible's transform, which carries the lower teeth and the tongue.

The scan is never lost: the first pose copies the rest positions into the skin's REST_ATTRIBUTE, every pose is solved
from them, and Reset Pose (or a pose with everything at zero) writes them back bit for bit and drops the attribute.
Only vertex positions change; topology, UVs, groups and every other attribute are untouched. Render meshes bound
to the skin (addon.cage) are posed and reset with it.

The engine (the fitted drive, the skin network, the factorisations behind the static solve) is built once per head
and kept while the head's rest skin, skull and muscles are unchanged (a signature of them is compared on every pose),
so dragging a slider costs one static solve.
"""

import hashlib
import time

import numpy as np

from ..core.errors import MimeticError
from ..core.sim.engine import CONTACT_KEYS
from . import cage
from .names import REST_ATTRIBUTE
from .scene import head_objects, read_head, rest_skin_positions
from .suspend import batch

_cache = {}        # skin session_uid -> (signature, engine, drive, mset, head)
CACHE_HEADS = 2    # engines kept (each holds its skin network and factorisations)


# --- the pose properties ------------------------------------------------------------------------------------------

# The engine's contacts (core.sim.engine.CONTACT_KEYS), posed like muscles: each a property of the head of that name.
CONTACTS = CONTACT_KEYS


def pose_of(skin):
    """(muscle parameters {name: value} without the zeros — the contacts of CONTACTS among them —, jaw rotation
    (radians), jaw translation (metres)) as the head's properties hold them."""
    from .muscles import muscle_objects

    params = {k: float(getattr(skin.mimetic, k)) for k in CONTACTS if getattr(skin.mimetic, k) != 0.0}
    for obj in muscle_objects(skin):
        pg = obj.mimetic.muscle
        if pg.contraction != 0.0:
            params[pg.name] = float(pg.contraction)
        if pg.kind == "sphincter" and pg.protrusion != 0.0:
            params[pg.name + ".protrusion"] = float(pg.protrusion)
    return params, float(skin.mimetic.jaw_rotation), float(skin.mimetic.jaw_translation)


def set_pose(skin, params=None, jaw_rotation=0.0, jaw_translation=0.0):
    """Set the head's pose properties (every muscle not in params to zero) without posing. params: parameter name ->
    value ('<muscle>' contraction, '<sphincter>.protrusion', a contact of CONTACTS). Raises MimeticError for an
    unknown name."""
    from .muscles import muscle_objects

    params = dict(params or {})
    with batch():
        known = set(CONTACTS)
        for k in CONTACTS:
            setattr(skin.mimetic, k, params.get(k, 0.0))
        for obj in muscle_objects(skin):
            pg = obj.mimetic.muscle
            known.add(pg.name)
            pg.contraction = params.get(pg.name, 0.0)
            if pg.kind == "sphincter":
                known.add(pg.name + ".protrusion")
                pg.protrusion = params.get(pg.name + ".protrusion", 0.0)
        unknown = sorted(set(params) - known)
        if unknown:
            raise MimeticError(f"head '{skin.name}': unknown muscle parameter '{unknown[0]}' (known: "
                               f"{', '.join(sorted(known))})")
        skin.mimetic.jaw_rotation = jaw_rotation
        skin.mimetic.jaw_translation = jaw_translation


# --- rest and posed positions -------------------------------------------------------------------------------------

def is_posed(skin):
    return skin.data.attributes.get(REST_ATTRIBUTE) is not None


def _write_positions(mesh, positions):
    mesh.attributes["position"].data.foreach_set("vector", np.ascontiguousarray(positions, np.float32).ravel())
    mesh.update()


def _keep_rest(skin):
    """Copy the rest positions into REST_ATTRIBUTE unless they are there already (the skin is posed)."""
    mesh = skin.data
    if mesh.attributes.get(REST_ATTRIBUTE) is not None:
        return
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.attributes["position"].data.foreach_get("vector", co)
    attr = mesh.attributes.new(REST_ATTRIBUTE, 'FLOAT_VECTOR', 'POINT')
    attr.data.foreach_set("vector", co)


def _set_jaw(skin, rotation, translation):
    """Mandible channels for core.anatomy.jaw's pose: rotation about its local X (the TMJ axis; opening positive) and
    the slide along the skull's forward axis, expressed in the mandible's rest frame (core.anatomy.frames.jaw_frame),
    where the channels act. Exact for a skull affine without shear; with shear no rigid transform is (the engine's
    skin is still)."""
    from ..core.anatomy.frames import jaw_frame
    from ..core.anatomy.jaw import FORWARD

    jaw = head_objects(skin).get("MANDIBLE")
    if jaw is None:
        return
    p = skin.mimetic
    A = np.array(p.skull_to_head, float).reshape(4, 4)
    J = jaw_frame(A, np.array(p.tmj_origin, float), np.array(p.tmj_axis, float))
    jaw.rotation_mode = 'XYZ'
    jaw.rotation_euler = (rotation, 0.0, 0.0)
    jaw.location = np.linalg.solve(J[:3, :3], A[:3, :3] @ (translation * FORWARD)) if translation else (0, 0, 0)


def reset_pose(skin):
    """Restore the rest skin exactly, the mandible to rest and the muscle displays to rest; the pose properties are
    set to zero. A head at rest is left as it is."""
    from .muscles import muscle_objects, read_muscles, update_ellipsoids

    mesh = skin.data
    attr = mesh.attributes.get(REST_ATTRIBUTE)
    if attr is not None:
        co = np.empty(3 * len(attr.data), np.float32)
        attr.data.foreach_get("vector", co)
        mesh.attributes["position"].data.foreach_set("vector", co)
        mesh.attributes.remove(mesh.attributes[REST_ATTRIBUTE])
        mesh.update()
    cage.restore_render_meshes(skin)
    _set_jaw(skin, 0.0, 0.0)
    if muscle_objects(skin):
        set_pose(skin, {})
        try:
            update_ellipsoids(skin, read_muscles(skin))
        except MimeticError:
            pass       # a broken muscle edit must not stop the skin from being restored; posing reports it


# --- the engine ---------------------------------------------------------------------------------------------------

def _signature(skin, rest, mset):
    """A digest of what the engine is built from: rest skin, topology, skull affine and parts, muscles."""
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(rest, np.float32).tobytes())
    me = skin.data
    corners = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", corners)
    h.update(corners.tobytes())
    h.update(np.array(skin.mimetic.skull_to_head, np.float64).tobytes())
    for role, obj in sorted(head_objects(skin).items()):
        if obj.type == 'MESH':
            h.update(f"{role}:{len(obj.data.vertices)}".encode())
    for m in mset.muscles:
        h.update(repr((m.name, m.kind, m.width, m.thickness, m.depth, m.max_contraction, m.origin_bone, m.follows,
                       m.max_protrusion, m.protrusion_gradient)).encode())
        for f in m.fibres:
            h.update(np.ascontiguousarray(f).tobytes())
        for v in (m.axis_origin, m.axis_direction):
            if v is not None:
                h.update(np.ascontiguousarray(v, np.float64).tobytes())
    for c in mset.connections:
        h.update(repr(c).encode())
    group = skin.vertex_groups.get("mimetic_jaw")
    h.update(str(group.index if group else -1).encode())
    return h.hexdigest()


def engine_for(skin, timings=None, mset=None):
    """(engine, drive, mset, head) for the head, built or reused. The muscle set is read from its curves (the artist's
    edits), already in the head frame: it is linked to the skin, not fitted again."""
    from .muscles import read_muscles

    t = time.perf_counter()
    mset = read_muscles(skin) if mset is None else mset
    rest = rest_skin_positions(skin)
    key = skin.session_uid
    sig = _signature(skin, rest, mset)
    if timings is not None:
        timings["read_s"] = time.perf_counter() - t
    cached = _cache.get(key)
    if cached is not None and cached[0] == sig:
        return cached[1:]
    t = time.perf_counter()
    from ..core.fitting.muscles import link_skin
    from ..core.sim.engine import Engine
    from ..core.sim.muscle_drive import MuscleDrive
    from ..core.sim.pose import JawDrive

    head = read_head(skin)
    drive = MuscleDrive(mset, link_skin(mset, head), head)
    engine = Engine(head, JawDrive(drive))
    while len(_cache) >= CACHE_HEADS:
        _cache.pop(next(iter(_cache)))
    _cache[key] = (sig, engine, drive, mset, head)
    if timings is not None:
        timings["build_engine_s"] = time.perf_counter() - t
    return engine, drive, mset, head


def forget(skin=None):
    """Drop the cached engine of `skin` (all heads: None), e.g. after its muscles were rebuilt."""
    if skin is None:
        _cache.clear()
    else:
        _cache.pop(skin.session_uid, None)


def apply_pose(skin, params=None, jaw_rotation=None, jaw_translation=None):
    """Pose the head: the skin through the static solve, the mandible by its channels, the muscle displays posed.
    Arguments default to the head's pose properties. Everything at zero restores the rest exactly. Returns seconds
    per stage (read_s, build_engine_s when it was built, solve_s, write_s, total_s)."""
    from ..core.anatomy.muscles import pose_muscles
    from ..core.sim.pose import mandible_transform, solve
    from .muscles import read_muscles, update_ellipsoids

    t0 = time.perf_counter()
    p, rot, trans = pose_of(skin)
    params = p if params is None else {k: float(v) for k, v in params.items() if v != 0.0}
    rot = rot if jaw_rotation is None else float(jaw_rotation)
    trans = trans if jaw_translation is None else float(jaw_translation)
    timings = {}
    mset = read_muscles(skin)       # validates the muscles even for the rest pose: Pose reports a bad edit
    if not params and rot == 0.0 and trans == 0.0:
        # The neutral pose is the rest, exactly (a solve would land within its tolerance of it).
        reset_pose(skin)
        timings["total_s"] = time.perf_counter() - t0
        return timings
    if skin.data.shape_keys is not None:
        # With shape keys Blender shows the key blocks, not the vertex positions this would write.
        raise MimeticError(f"head '{skin.name}': its skin has shape keys, which hide a pose written into the vertex "
                           f"positions; pose a copy of the head without them")
    engine, drive, mset, head = engine_for(skin, timings, mset)
    t = time.perf_counter()
    x = solve(engine, head, params, rot, trans)
    timings["solve_s"] = time.perf_counter() - t
    t = time.perf_counter()
    _keep_rest(skin)
    _write_positions(skin.data, x)
    cage.update_render_meshes(skin, x)
    _set_jaw(skin, rot, trans)
    mandible = mandible_transform(head, rot, trans)
    update_ellipsoids(skin, mset, pose_muscles(mset, params, mandible=mandible))
    timings["write_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t0
    return timings
