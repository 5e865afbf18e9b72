"""Landmarks on a mesh object in Blender: stored in `Object.mimetic.landmarks` (a skin triangle and barycentric
weights per name, addon.properties.MIMETIC_PG_landmark), picked by ray, mirrored across the midline, and read from or
written to landmark JSON in the fixture format (core.io.scan.read_landmark_points) with positions in the object's own
local coordinates.

Triangles are the mesh's loop triangles (for a triangle mesh, such as a Mimetic head's skin, triangle i is polygon
i), positions its own vertex coordinates — the mesh data, not the evaluated one: a landmark is bound to the surface
the artist edits. On a head's skin the rest positions are used (addon.scene.rest_skin_positions), as read_head does.

The pick tool's logic is `LandmarkPicker`, a plain class the modal operator (operators.landmarks) drives and tests
drive directly (background Blender runs no modal operators). The name it asks for next is kept on the object as
the custom property PICK_PROPERTY, so the panel can show it and undo restores it.
"""

import numpy as np

from ..core.errors import MimeticError
from ..core.fitting import landmarks as core_landmarks
from ..core.geometry.barycentric import barycentric
from ..core.geometry.mesh import TriMesh
from ..core.geometry.proximity import closest_points, ray_hits

PICK_PROPERTY = "mimetic_pick"


def object_surface(obj):
    """(vertices (n, 3) float64, triangles (m, 3) int64) of a mesh object's data in its local coordinates (a head's
    skin at rest). Raises MimeticError naming the object when it is not a mesh or has no faces."""
    if obj is None:
        raise MimeticError("no active object: select the mesh the landmarks are on")
    if obj.type != 'MESH':
        raise MimeticError(f"object '{obj.name}' is a {obj.type.lower()}, not a mesh: landmarks lie on a surface")
    me = obj.data
    me.calc_loop_triangles()
    n, m = len(me.vertices), len(me.loop_triangles)
    if n == 0 or m == 0:
        raise MimeticError(f"object '{obj.name}' has no faces: landmarks lie on a surface")
    tri = np.empty(3 * m, np.int32)
    me.loop_triangles.foreach_get("vertices", tri)
    if obj.mimetic.role == "SKIN":
        from .scene import rest_skin_positions

        v = rest_skin_positions(obj)
    else:
        co = np.empty(3 * n, np.float32)
        me.vertices.foreach_get("co", co)
        v = co.reshape(-1, 3).astype(np.float64)
    return v, tri.reshape(-1, 3).astype(np.int64)


def landmark_points(obj, surface=None):
    """name -> (3,) float64 local position of every landmark stored on `obj` (its triangle's corners weighted by its
    barycentric weights). Raises MimeticError naming the landmark when its triangle no longer exists."""
    v, f = object_surface(obj) if surface is None else surface
    out = {}
    for item in obj.mimetic.landmarks:
        if not 0 <= item.face < len(f):
            raise MimeticError(f"object '{obj.name}': landmark '{item.name}' is on triangle {item.face}, the mesh now "
                               f"has {len(f)} — pick it again")
        out[item.name] = np.asarray(item.bary, float) @ v[f[item.face]]
    return out


def set_landmark(obj, name, face, bary):
    """Store (or replace) landmark `name` on `obj`: triangle `face`, barycentric weights `bary` (3,)."""
    item = obj.mimetic.landmarks.get(name)
    if item is None:
        item = obj.mimetic.landmarks.add()
        item.name = name
    item.face = int(face)
    item.bary = [float(x) for x in bary]


def clear_landmark(obj, name):
    """Remove landmark `name` from `obj` (nothing when it has none). Returns whether one was removed."""
    k = obj.mimetic.landmarks.find(name)
    if k < 0:
        return False
    obj.mimetic.landmarks.remove(k)
    return True


def _snap(surface, points):
    """Bind local points (k, 3) to the surface: (faces (k,), bary (k, 3), distances (k,), local units)."""
    v, f = surface
    q, dist, face = closest_points(v, f, points)
    bary = np.array([barycentric(v[f[fi]], qi) for qi, fi in zip(q, face)]).reshape(-1, 3)
    return face, bary, dist


def unit_factor(obj, v):
    """Local units -> metres for the checks: 1 on a head's skin (head frame), else from the mesh's size
    (core.io.scan.choose_units on its largest extent, the way scans are read)."""
    if obj.mimetic.role == "SKIN":
        return 1.0
    from ..core.io.scan import choose_units

    factor, _, _ = choose_units(float(np.ptp(v, axis=0).max()), "auto", obj.name)
    return factor


def check_object_landmarks(obj, points, source, surface=None):
    """core.fitting.landmarks.check_landmarks on local positions of `obj` (name -> (3,)): in metres by the object's
    unit (see unit_factor); the axes are checked only on a head's skin, whose local frame is the head frame.
    Returns the check's report."""
    v, f = object_surface(obj) if surface is None else surface
    k = unit_factor(obj, v)
    return core_landmarks.check_landmarks({n: np.asarray(p, float) * k for n, p in points.items()}, source,
                                          TriMesh(v * k, f, obj.name), check_axes=obj.mimetic.role == "SKIN")


def import_landmarks(obj, path):
    """Read a landmark JSON file (positions in `obj`'s local coordinates) onto `obj`: checked (names, count, spread,
    sides, units, on the surface), each bound to its nearest surface point, replacing landmarks of the same names
    (others stay). All-or-nothing: a bad file changes nothing. Returns (names, check report)."""
    from ..core.io.scan import read_landmark_points

    points, _, _ = read_landmark_points(path)
    surface = object_surface(obj)
    report = check_object_landmarks(obj, points, str(path), surface)
    names = list(points)
    face, bary, _ = _snap(surface, np.array([points[k] for k in names]))
    for k, fi, b in zip(names, face, bary):
        set_landmark(obj, k, fi, b)
    return names, report


def export_landmarks(obj, path):
    """Write `obj`'s landmarks to `path` in the fixture format, positions in its local coordinates (the units are
    the object's, not written: a reader takes the scan's). Raises MimeticError when it has none."""
    from ..core.io.scan import write_landmark_points

    points = landmark_points(obj)
    if not points:
        raise MimeticError(f"object '{obj.name}' has no landmarks to export")
    order = [k for k in core_landmarks.PICK_ORDER if k in points] + sorted(set(points) - set(
        core_landmarks.PICK_ORDER))
    write_landmark_points(path, {k: points[k] for k in order},
                          extra={"object": obj.name, "axes": f"the local coordinates of the Blender object "
                                                             f"'{obj.name}'"})
    return order


def midline(obj, points):
    """The mirror plane (point (3,), unit normal (3,)) in `obj`'s local coordinates: a head's skin is symmetric
    about its local x = 0; otherwise the plane of its landmarks (core.fitting.landmarks.midline_plane, local +X as
    the normal until a left/right pair is set)."""
    if obj.mimetic.role == "SKIN":
        return np.zeros(3), np.array([1.0, 0.0, 0.0])
    return core_landmarks.midline_plane(points)


class LandmarkPicker:
    """The pick tool on one mesh object: asks for the names of `names` in turn (default
    core.fitting.landmarks.PICK_ORDER), stores a ray's hit on the surface under the current name, and moves on to
    the next name not yet set. `current` is the name asked for (None when all are set)."""

    def __init__(self, obj, names=core_landmarks.PICK_ORDER):
        self.obj = obj
        self.names = tuple(names)
        self.surface = object_surface(obj)
        if obj.get(PICK_PROPERTY) not in self.names:
            self._ask(self._next_unset(None))

    @property
    def current(self):
        """The name the next pick sets, kept on the object (the panel or another picker may change it)."""
        stored = self.obj.get(PICK_PROPERTY)
        return stored if stored in self.names else None

    def is_set(self, name):
        return name in self.obj.mimetic.landmarks

    def _next_unset(self, after):
        start = self.names.index(after) + 1 if after in self.names else 0
        for k in self.names[start:] + self.names[:start]:
            if not self.is_set(k):
                return k
        return None

    def _ask(self, name):
        self.obj[PICK_PROPERTY] = name or ""

    def select(self, name):
        """Ask for `name` next (to redo it). Raises MimeticError for a name not in the set."""
        if name not in self.names:
            raise MimeticError(f"'{name}' is not a landmark of the pick set ({', '.join(self.names)})")
        self._ask(name)

    def pick(self, origin, direction):
        """Cast a ray (origin (3,), direction (3,), world space) at the object; on a hit store it under the current
        name and ask for the next unset one. Returns (name, local point (3,)) or None when the ray misses or every
        name is set."""
        if self.current is None:
            # All were set when last asked; one may have been cleared since.
            self._ask(self._next_unset(None))
            if self.current is None:
                return None
        W = np.array(self.obj.matrix_world, float)
        inv = np.linalg.inv(W)
        o = inv[:3, :3] @ np.asarray(origin, float) + inv[:3, 3]
        d = inv[:3, :3] @ np.asarray(direction, float)
        v, f = self.surface
        t, face = ray_hits(v, f, o[None], d[None])
        if not np.isfinite(t[0]):
            return None
        p = o + t[0] * d
        name = self.current
        set_landmark(self.obj, name, face[0], barycentric(v[f[face[0]]], p))
        self._ask(self._next_unset(name))
        return name, p

    def mirror(self, side="L"):
        """Copy the landmarks of `side` ("L" or "R") to the other side: each reflected across the midline (midline)
        and bound to the nearest surface point. Returns the names written."""
        if side not in ("L", "R"):
            raise MimeticError(f"mirror side must be 'L' or 'R', got {side!r}")
        points = landmark_points(self.obj, self.surface)
        sources = [k for k in points if k.endswith(f"_{side}") and core_landmarks.mirror_name(k)]
        if not sources:
            raise MimeticError(f"object '{self.obj.name}': no _{side} landmark is set, nothing to mirror")
        plane = midline(self.obj, points)
        targets = [core_landmarks.mirror_name(k) for k in sources]
        face, bary, _ = _snap(self.surface, core_landmarks.reflect(np.array([points[k] for k in sources]), plane))
        for k, fi, b in zip(targets, face, bary):
            set_landmark(self.obj, k, fi, b)
        if self.current in targets:
            self._ask(self._next_unset(self.current))
        return targets
