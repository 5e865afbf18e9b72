"""Render meshes: a dense mesh (the full scan, or any denser mesh) that the artist sees, driven by the head's skin as
its simulation cage (core.geometry.cage; issue 11 step 5). The skin is simulated; every place that writes the skin's
positions — a pose (addon.pose), the Live Preview (addon.live), a speech bake (addon.speech) — also writes the render
meshes bound to it. In the Live Preview a large render mesh is deformed on a thread of its own (DeformThread, numpy
only), so that the main thread only copies its positions into Blender. A head without render meshes is untouched by
all of this.

What an operator calls (the module keeps no state; everything is on the objects, so it survives save and load):

    bind_render_mesh(skin, dense)      "Bind Render Mesh": dense (a mesh object, active) bound to the head's skin;
                                       parented to it (world transform kept), the cage shown as wire and not rendered.
                                       Returns a report (vertices, cage triangles, rest_max_mm, offsets, seconds).
    unbind_render_mesh(dense)          "Unbind": the binding removed, the dense mesh back at its rest positions.
    render_meshes(skin)                the dense objects bound to the head (for the panel's list).

Storage on the dense object: its mesh holds the binding as point attributes (FACE_ATTRIBUTE INT cage triangle,
BARY_ATTRIBUTE FLOAT_VECTOR barycentric weights, OFFSET_ATTRIBUTE FLOAT offset in metres); the object holds the
skin in the ID property CAGE_PROPERTY and the number of cage triangles it was bound to (CAGE_FACES_PROPERTY, to
tell a binding made stale by a re-meshed skin). The binding is made in the dense object's own frame: the cage's
positions are carried into it by the transform between the two objects, which is fixed once the dense mesh is
parented to the skin. While posed, the dense mesh's rest positions are kept in names.REST_ATTRIBUTE, as the skin's.
"""

import threading
import time

import numpy as np

import bpy

from ..core.errors import MimeticError
from ..core.geometry.cage import CageBinding, bind_to_cage, deform, rest_error
from .names import REST_ATTRIBUTE

CAGE_PROPERTY = "mimetic_cage"
CAGE_FACES_PROPERTY = "mimetic_cage_faces"
FACE_ATTRIBUTE = "mimetic_cage_face"
BARY_ATTRIBUTE = "mimetic_cage_bary"
OFFSET_ATTRIBUTE = "mimetic_cage_offset"


# --- finding ------------------------------------------------------------------------------------------------------

def render_meshes(skin):
    """The mesh objects bound to `skin` as their cage (children of it, or anywhere in the file), by name."""
    return sorted((o for o in bpy.data.objects if o.type == 'MESH' and o.get(CAGE_PROPERTY) == skin),
                  key=lambda o: o.name)


def _cage_faces(skin):
    me = skin.data
    corners = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", corners)
    return corners.reshape(-1, 3)


def _to_dense(skin, dense):
    """(4, 4) float64: skin-local coordinates to the dense object's local coordinates, as the objects stand."""
    S = np.array(skin.matrix_world, float)
    D = np.array(dense.matrix_world, float)
    return np.linalg.solve(D, S)


def _points(mesh):
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.attributes["position"].data.foreach_get("vector", co)
    return co.reshape(-1, 3)


def dense_rest(dense):
    """(d, 3) float32 rest positions of a render mesh, its frame: REST_ATTRIBUTE while posed, else its positions."""
    attr = dense.data.attributes.get(REST_ATTRIBUTE)
    if attr is not None and attr.domain == 'POINT' and attr.data_type == 'FLOAT_VECTOR':
        co = np.empty(3 * len(attr.data), np.float32)
        attr.data.foreach_get("vector", co)
        return co.reshape(-1, 3)
    key = dense.data.shape_keys
    if key is not None:
        co = np.empty(3 * len(dense.data.vertices), np.float32)
        key.reference_key.points.foreach_get("co", co)
        return co.reshape(-1, 3)
    return _points(dense.data)


# --- binding ------------------------------------------------------------------------------------------------------

def bind_render_mesh(skin, dense, hide_cage=True):
    """Bind the mesh object `dense` to the head whose skin is `skin` (see the module doc). Re-binding replaces the
    old binding. The skin must be at rest (no pose, no Live Preview): the binding is made on the rest positions.
    Returns a report: vertices, cage_triangles, rest_max_mm (the binding's own error), offset_max_mm, seconds.
    Raises MimeticError naming the objects when either is not a mesh, the dense mesh is the skin itself or part of
    the head, or the skin is posed."""
    from .scene import head_objects, head_root, rest_skin_positions

    t0 = time.perf_counter()
    if skin is None or head_root(skin) is not skin:
        raise MimeticError(f"object '{getattr(skin, 'name', None)}' is not the skin of a Mimetic head")
    if dense is None or dense.type != 'MESH':
        raise MimeticError(f"object '{getattr(dense, 'name', None)}' is not a mesh: only a mesh can be a render mesh")
    if dense == skin or dense in head_objects(skin).values() or dense.mimetic.role != "NONE":
        raise MimeticError(f"object '{dense.name}' is part of a Mimetic head; a render mesh is a separate mesh")
    if skin.data.attributes.get(REST_ATTRIBUTE) is not None:
        raise MimeticError(f"head '{skin.name}' is posed: reset its pose before binding '{dense.name}' to it")
    if len(dense.data.vertices) == 0:
        raise MimeticError(f"object '{dense.name}' has no vertices to bind")
    if dense.get(CAGE_PROPERTY) is not None:
        unbind_render_mesh(dense)
    faces = _cage_faces(skin)
    cage = rest_skin_positions(skin)
    # Parent first (world transform kept): from then on the dense frame is fixed relative to the skin's.
    if dense.parent != skin:
        world = dense.matrix_world.copy()
        dense.parent = skin
        dense.matrix_parent_inverse = skin.matrix_world.inverted()
        dense.matrix_world = world
        bpy.context.view_layer.update()
    T = _to_dense(skin, dense)
    cage_d = cage @ T[:3, :3].T + T[:3, 3]
    rest = dense_rest(dense).astype(np.float64)
    b = bind_to_cage(rest, cage_d, faces)
    err = rest_error(b, cage_d, faces, rest)
    _store(dense, b)
    dense[CAGE_PROPERTY] = skin
    dense[CAGE_FACES_PROPERTY] = len(faces)
    if hide_cage:
        skin.display_type = 'WIRE'
        skin.hide_render = True
    return {"vertices": len(rest), "cage_triangles": len(faces), "rest_max_mm": float(1e3 * err.max()),
            "offset_max_mm": float(1e3 * np.abs(b.offset).max()), "seconds": time.perf_counter() - t0}


def unbind_render_mesh(dense):
    """Remove the binding from `dense`, putting its rest positions back first; the cage is shown again when no other
    render mesh is bound to it. A mesh that is not bound is left as it is."""
    skin = dense.get(CAGE_PROPERTY)
    restore_render_mesh(dense)
    me = dense.data
    for name in (FACE_ATTRIBUTE, BARY_ATTRIBUTE, OFFSET_ATTRIBUTE):
        attr = me.attributes.get(name)
        if attr is not None:
            me.attributes.remove(attr)
    for key in (CAGE_PROPERTY, CAGE_FACES_PROPERTY):
        if key in dense:
            del dense[key]
    if skin is not None and not render_meshes(skin):
        skin.display_type = 'TEXTURED'
        skin.hide_render = False


def _store(dense, b):
    me = dense.data
    for name, kind, data, values in ((FACE_ATTRIBUTE, 'INT', "value", b.face.astype(np.int32)),
                                     (BARY_ATTRIBUTE, 'FLOAT_VECTOR', "vector", b.barycentric.astype(np.float32)),
                                     (OFFSET_ATTRIBUTE, 'FLOAT', "value", b.offset.astype(np.float32))):
        old = me.attributes.get(name)
        if old is not None:
            me.attributes.remove(old)
        me.attributes.new(name, kind, 'POINT').data.foreach_set(data, values.ravel())


def read_binding(dense, skin=None):
    """The CageBinding stored on `dense` (float64 from its float32 attributes). Raises MimeticError naming the
    object when it is not bound, its attributes are missing or the wrong size, or its skin's topology changed."""
    me = dense.data
    n = len(me.vertices)
    arrays = []
    for name, kind, data, width, dtype in ((FACE_ATTRIBUTE, 'INT', "value", 1, np.int32),
                                           (BARY_ATTRIBUTE, 'FLOAT_VECTOR', "vector", 3, np.float32),
                                           (OFFSET_ATTRIBUTE, 'FLOAT', "value", 1, np.float32)):
        attr = me.attributes.get(name)
        if attr is None or attr.domain != 'POINT' or attr.data_type != kind or len(attr.data) != n:
            raise MimeticError(f"render mesh '{dense.name}': its binding ({name}) is missing or no longer fits the "
                               f"mesh; bind it to the head again")
        a = np.empty(n * width, dtype)
        attr.data.foreach_get(data, a)
        arrays.append(a if width == 1 else a.reshape(n, width))
    skin = skin if skin is not None else dense.get(CAGE_PROPERTY)
    m = len(skin.data.polygons) if skin is not None else 0
    if skin is None or dense.get(CAGE_FACES_PROPERTY) != m or (n and int(arrays[0].max()) >= m):
        raise MimeticError(f"render mesh '{dense.name}': its head's skin changed since it was bound (it had "
                           f"{dense.get(CAGE_FACES_PROPERTY)} triangles, now {m}); bind it again")
    return CageBinding(arrays[0], arrays[1].astype(np.float64), arrays[2].astype(np.float64))


# --- writing ------------------------------------------------------------------------------------------------------

class RenderMeshWriter:
    """One render mesh written from cage positions: the binding read once, the skin-to-dense transform, a float32
    buffer for the positions. `positions(cage)` computes, `write(cage)` also writes them through the position
    attribute (or the reference key, with shape keys muted as the preview's skin). The preview builds one per
    render mesh at its start (PreviewWriters)."""

    def __init__(self, skin, dense):
        self.skin = skin
        self.dense = dense
        self.binding = read_binding(dense, skin)
        self.faces = _cage_faces(skin)
        T = _to_dense(skin, dense)
        self.linear = np.ascontiguousarray(T[:3, :3], np.float32)
        self.shift = np.ascontiguousarray(T[:3, 3], np.float32)
        self.identity = bool(np.allclose(T, np.eye(4), atol=1e-7))
        self.cage = np.empty((len(skin.data.vertices), 3), np.float32)
        self.buffer = np.empty((len(dense.data.vertices), 3), np.float32)
        key = dense.data.shape_keys
        self.key_block = key.reference_key if key is not None else None

    def positions(self, cage, out=None, scratch=None):
        """(d, 3) float32 dense positions, its frame, for cage positions (n, 3) in the skin's frame (metres), into
        `out` (default: self.buffer) with `scratch` (n, 3) float32 for the carried cage (default: self.cage).
        Numpy only (no bpy): the preview's deform thread calls it with buffers of its own."""
        out = self.buffer if out is None else out
        scratch = self.cage if scratch is None else scratch
        if self.identity:
            np.copyto(scratch, cage)
        else:
            np.matmul(np.asarray(cage, np.float32), self.linear.T, out=scratch)
            scratch += self.shift
        return deform(self.binding, scratch, self.faces, out=out)

    def positions64(self, cage):
        """positions() in float64 throughout (bakes, where keys are differences of positions)."""
        T = _to_dense(self.skin, self.dense)
        return deform(self.binding, np.asarray(cage, np.float64) @ T[:3, :3].T + T[:3, 3], self.faces)

    def show(self, positions):
        """Write (d, 3) float32 positions into the mesh Blender shows: the position attribute, or the reference
        key when the mesh has shape keys; then the cheapest update that still refreshes its normals (mesh.update():
        a tag, a few microseconds; update_tag() and a bare foreach_set leave the cached normals stale)."""
        flat = positions.ravel()
        me = self.dense.data
        if self.key_block is not None:
            self.key_block.points.foreach_set("co", flat)
        else:
            me.attributes["position"].data.foreach_set("vector", flat)
        me.update()

    def write(self, cage):
        self.show(self.positions(cage))


class DeformThread:
    """One render mesh deformed off the main thread for the Live Preview: the main thread posts the cage positions
    of a displayed frame (submit) and shows the newest finished result (take); the thread runs
    RenderMeshWriter.positions on numpy arrays only — it never touches bpy.

    Triple buffered (the thread fills `back`, publishes it as `ready`, the main thread swaps `ready` into `front`
    and copies it into Blender), and the inbox holds one frame: a frame posted while an older one still waits
    replaces it (counted in `dropped`), so a loaded machine shows the dense mesh at a lower rate instead of slowing
    the display. When the thread keeps up, the dense mesh shows the frame before the current one (one display
    frame late)."""

    MAX_TIMES = 4096                        # deform times kept for stats

    def __init__(self, writer):
        self.writer = writer
        n, d = len(writer.cage), len(writer.buffer)
        self._cond = threading.Condition()
        self._inbox = np.empty((n, 3), np.float32)
        self._work = np.empty((n, 3), np.float32)
        self._scratch = np.empty((n, 3), np.float32)
        self._back, self._ready, self._front = (np.empty((d, 3), np.float32) for _ in range(3))
        # The caller's tag of the frame in each buffer (PreviewWriters counts its writes): what is shown is known.
        self._inbox_tag = self._work_tag = self._ready_tag = self.shown_tag = self.posted_tag = -1
        self._pending = self._busy = self._fresh = self._stopping = False
        self.error = None
        self.submitted = self.deformed = self.dropped = 0
        self.deform_s = []                  # the thread's deform times, seconds (the first MAX_TIMES)
        self._thread = threading.Thread(target=self._run, name=f"mimetic-deform-{writer.dense.name}", daemon=True)
        self._thread.start()

    def submit(self, cage, tag=-1):
        """Post (n, 3) float32 cage positions, skin frame (copied; the caller may reuse its array), under the
        caller's tag of the frame (shown_tag after the take that shows it)."""
        with self._cond:
            np.copyto(self._inbox, cage)
            self._inbox_tag = self.posted_tag = tag
            if self._pending:
                self.dropped += 1
            self._pending = True
            self.submitted += 1
            self._cond.notify()

    def take(self):
        """The newest finished (d, 3) float32 positions not taken before, or None; valid until the next take."""
        with self._cond:
            if self.error is not None:
                raise MimeticError(f"preview: deforming render mesh '{self.writer.dense.name}' failed: {self.error}")
            if not self._fresh:
                return None
            self._front, self._ready = self._ready, self._front
            self.shown_tag = self._ready_tag
            self._fresh = False
            return self._front

    def flush(self, timeout=5.0):
        """Wait until every posted frame is deformed (True), or timeout seconds (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: self.error is not None or not (self._pending or self._busy), timeout)

    def stop(self, timeout=5.0):
        """End the thread (a frame being deformed is finished first). True when it has ended."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self):
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending or self._stopping)
                if self._stopping:
                    return
                self._work, self._inbox = self._inbox, self._work
                self._work_tag = self._inbox_tag
                self._pending = False
                self._busy = True
            t = time.perf_counter()
            try:
                self.writer.positions(self._work, out=self._back, scratch=self._scratch)
            except Exception as e:          # noqa: BLE001 — reported to the main thread by take()
                with self._cond:
                    self.error = e
                    self._busy = False
                    self._cond.notify_all()
                return
            t = time.perf_counter() - t
            with self._cond:
                self._back, self._ready = self._ready, self._back
                self._ready_tag = self._work_tag
                self._fresh = True
                self._busy = False
                self.deformed += 1
                if len(self.deform_s) < self.MAX_TIMES:
                    self.deform_s.append(t)
                self._cond.notify_all()


def update_render_meshes(skin, cage_positions):
    """Write every render mesh of `skin` from the skin's posed positions (n, 3) metres, skin frame (addon.pose after
    a solve). The first write keeps each dense mesh's rest in REST_ATTRIBUTE; with shape keys the reference key is
    written too (Blender shows keys). Raises MimeticError naming a render mesh whose binding is stale."""
    for dense in render_meshes(skin):
        writer = RenderMeshWriter(skin, dense)
        me = dense.data
        if me.attributes.get(REST_ATTRIBUTE) is None:
            rest = dense_rest(dense)
            me.attributes.new(REST_ATTRIBUTE, 'FLOAT_VECTOR', 'POINT').data.foreach_set("vector", rest.ravel())
        flat = writer.positions(cage_positions).ravel()
        me.attributes["position"].data.foreach_set("vector", flat)
        if writer.key_block is not None:
            writer.key_block.points.foreach_set("co", flat)
        me.update()


def restore_render_mesh(dense):
    """Put a render mesh's rest positions back bit for bit (and into its reference key) and drop REST_ATTRIBUTE."""
    me = dense.data
    attr = me.attributes.get(REST_ATTRIBUTE)
    if attr is None:
        return
    co = np.empty(3 * len(attr.data), np.float32)
    attr.data.foreach_get("vector", co)
    me.attributes["position"].data.foreach_set("vector", co)
    if me.shape_keys is not None:
        me.shape_keys.reference_key.points.foreach_set("co", co)
    me.attributes.remove(me.attributes[REST_ATTRIBUTE])
    me.update()


def restore_render_meshes(skin):
    """restore_render_mesh for every render mesh of `skin` (addon.pose's reset)."""
    for dense in render_meshes(skin):
        restore_render_mesh(dense)


# Render meshes from this many vertices are deformed on a thread of their own in the Live Preview (DeformThread);
# smaller ones cost the main thread well under a millisecond and are written in step with the skin.
THREADED_VERTICES = 50_000


class PreviewWriters:
    """The Live Preview's render meshes: a RenderMeshWriter each, their shown positions saved at the start and put
    back bit for bit by restore(); other shape keys muted while it runs, as the preview does on the skin.

    write(cage) runs on the main thread once per displayed frame. A frame whose cage positions equal the last
    ones is not deformed again (a held key frame, still sliders). Large meshes (>= THREADED_VERTICES, or all with
    threaded=True; none with threaded=False) are deformed by a DeformThread: the main thread then only copies the
    newest finished positions into Blender, one display frame behind the skin while the thread keeps up, at a
    lower rate (reported by stats) when it does not; write() returns how many frames behind, so that the preview
    can show the jaw in step with it."""

    def __init__(self, skin, threaded=None):
        self.writers = [RenderMeshWriter(skin, d) for d in render_meshes(skin)]
        self.saved = []
        self.last = None                    # the cage positions last written or posted, (n, 3) float32
        self.shown = [0] * len(self.writers)
        self.deleted = [False] * len(self.writers)     # render meshes deleted during the preview
        self.writes = 0                     # write() calls: the tag of each frame posted to a thread
        for w in self.writers:
            me = w.dense.data
            co = np.empty(3 * len(me.vertices), np.float32)
            muted = []
            if w.key_block is not None:
                w.key_block.points.foreach_get("co", co)
                for kb in me.shape_keys.key_blocks:
                    if kb != w.key_block:
                        muted.append((kb.name, kb.mute))
                        kb.mute = True
            else:
                me.attributes["position"].data.foreach_get("vector", co)
            self.saved.append((co, muted))
        self.threads = [DeformThread(w) if (threaded if threaded is not None else
                                            len(w.buffer) >= THREADED_VERTICES) else None for w in self.writers]
        # The deform's first call compiles (or loads) its kernel holding the GIL: here, before the display loop,
        # rather than on the thread while the display runs. Its output (of an all-zero cage) is discarded.
        for w, thread in zip(self.writers, self.threads):
            if thread is not None:
                w.positions(np.zeros_like(w.cage))

    def write(self, cage):
        """Show the render meshes for cage positions (n, 3) float32, skin frame (the skin's displayed frame).
        Returns how many write() calls ago the frame the threaded meshes show was posted (0: in step; the most
        behind of them), or None when no mesh is threaded or one has shown no frame yet."""
        self.writes += 1
        if not self.writers:
            return None
        changed = self.last is None or not np.array_equal(self.last, cage)
        if changed:
            if self.last is None:
                self.last = np.empty((len(cage), 3), np.float32)
            np.copyto(self.last, cage)
        for k, (w, thread) in enumerate(zip(self.writers, self.threads)):
            if self.deleted[k]:
                continue
            try:
                if thread is None:
                    if changed:
                        w.write(cage)
                        self.shown[k] += 1
                    continue
                done = thread.take()
                if done is not None:
                    w.show(done)
                    self.shown[k] += 1
            except ReferenceError:
                # The artist deleted the render mesh during the preview: it is left out from here on.
                self._delete(k)
                continue
            if changed:
                thread.submit(cage, self.writes)
        live = [t for t, gone in zip(self.threads, self.deleted) if t is not None and not gone]
        if not live or min(t.shown_tag for t in live) < 0:
            return None
        # A mesh that shows the last frame posted to it is in step (its cage has not moved since).
        return max(0 if t.shown_tag == t.posted_tag else self.writes - t.shown_tag for t in live)

    def _delete(self, k):
        self.deleted[k] = True
        if self.threads[k] is not None:
            self.threads[k].stop()

    def flush(self, timeout=5.0):
        """Wait for the deform threads' posted frames and show them: afterwards every render mesh shows the last
        frame written (tests; the end of a headless run). False when a thread did not finish in timeout seconds."""
        ok = True
        for k, (w, thread) in enumerate(zip(self.writers, self.threads)):
            if thread is None:
                continue
            ok = thread.flush(timeout) and ok
            done = thread.take()
            if done is not None and not self.deleted[k]:
                try:
                    w.show(done)
                    self.shown[k] += 1
                except ReferenceError:
                    self._delete(k)
        return ok

    def stats(self):
        """Figures for the preview's report: render_meshes, dense_vertices (all of them), dense_threaded (how many
        are deformed on a thread), dense_shown (frames copied into Blender, summed over the meshes),
        dense_dropped (posted frames replaced before the thread got to them), dense_deform_ms (the threads'
        median deform time)."""
        threads = [t for t in self.threads if t is not None]
        times = [s for t in threads for s in t.deform_s]
        return {"render_meshes": len(self.writers), "dense_vertices": sum(len(w.buffer) for w in self.writers),
                "dense_threaded": len(threads), "dense_shown": sum(self.shown),
                "dense_dropped": sum(t.dropped for t in threads),
                "dense_deform_ms": 1e3 * float(np.median(times)) if times else None}

    def stop(self):
        """End the deform threads (before restore). True when all have ended."""
        return all([t.stop() for t in self.threads if t is not None])

    def restore(self):
        """End the threads, then put every render mesh back as it was shown at the start; one deleted meanwhile
        is skipped (the others, and the head after them, are still restored)."""
        self.stop()
        for w, (co, muted) in zip(self.writers, self.saved):
            try:
                me = w.dense.data
            except ReferenceError:
                continue            # deleted during the preview
            if w.key_block is not None:
                w.key_block.points.foreach_set("co", co)
                for name, mute in muted:
                    kb = me.shape_keys.key_blocks.get(name)
                    if kb is not None:
                        kb.mute = mute
            else:
                me.attributes["position"].data.foreach_set("vector", co)
            me.update()


# --- speech bakes -------------------------------------------------------------------------------------------------

# A linear mode's key displacement is scaled to this largest motion (metres) to take the deform's derivative.
LINEARISE_M = 1e-4


def bake_render_keys(skin, key_names, fcurves, made, linear=False):
    """Give every render mesh of `skin` the shape keys of the speech bake the skin just got (addon.speech's write,
    under its temporary names): a key per skin key, of the same name, its curve (in `fcurves`, the skin keys') to be
    copied by the caller. The dense mesh's own shape keys are kept; a Basis is added when it has none. A key is
    dense_rest + deform(skin key) − deform(skin reference), so zero weights are the dense rest exactly and a key at
    full value alone is the deformed cage (exact mode: one key per frame). linear (the compressed and muscle modes,
    whose keys are blended with any weights): the animated keys are instead the deform's derivative at the rest along
    the skin key's displacement (a finite difference over LINEARISE_M), so that blends of them follow the deform to
    first order rather than each key's own secant. Every key made is listed in `made` (addon.speech undoes it on a
    failure). Returns the Key datablocks of the render meshes, for the caller's actions."""
    dense_objects = render_meshes(skin)
    if not dense_objects:
        return []
    skin_key = skin.data.shape_keys
    n = len(skin.data.vertices)
    animated = {fc.data_path for fc in fcurves}

    def skin_co(kb):
        co = np.empty(3 * n, np.float32)
        kb.points.foreach_get("co", co)
        return co.reshape(n, 3).astype(np.float64)

    skin_ref = skin_co(skin_key.reference_key)
    out = []
    for dense in dense_objects:
        writer = RenderMeshWriter(skin, dense)
        if dense.data.shape_keys is None:
            basis = dense.shape_key_add(name="Basis", from_mix=False)
            made.append(("render_key", dense.name, basis.name))
        key = dense.data.shape_keys
        ref = key.reference_key
        d = len(dense.data.vertices)
        rest = np.empty(3 * d, np.float32)
        ref.points.foreach_get("co", rest)
        rest = rest.reshape(d, 3).astype(np.float64)
        base = writer.positions64(skin_ref)
        for name in key_names:
            skb = skin_key.key_blocks[name]
            kb = dense.shape_key_add(name=name, from_mix=False)
            made.append(("render_key", dense.name, kb.name))
            kb.relative_key = ref
            kb.slider_min = skb.slider_min
            kb.value = 0.0
            step = skin_co(skb) - skin_ref
            size = float(np.abs(step).max(initial=0.0))
            if linear and f'key_blocks["{name}"].value' in animated and size > LINEARISE_M:
                eps = LINEARISE_M / size
                moved = (writer.positions64(skin_ref + eps * step) - base) / eps
            else:
                moved = writer.positions64(skin_ref + step) - base
            kb.points.foreach_set("co", np.ascontiguousarray(rest + moved, np.float32).ravel())
        out.append(key)
    return out


def remove_render_key(dense_name, key_name):
    """Remove one shape key from a render mesh by names (addon.speech's undo and bake removal); absent: nothing."""
    dense = bpy.data.objects.get(dense_name)
    key = dense.data.shape_keys if dense is not None and dense.type == 'MESH' else None
    kb = key.key_blocks.get(key_name) if key is not None else None
    if kb is not None:
        dense.shape_key_remove(kb)


def remove_render_bake(skin, key_names):
    """Remove the key blocks of a speech bake (the skin's key names) from every render mesh of `skin`."""
    for dense in render_meshes(skin):
        for name in key_names:
            remove_render_key(dense.name, name)


def rename_render_keys(skin, renames):
    """Rename the bake's key blocks on every render mesh as on the skin: renames {temporary: final}."""
    for dense in render_meshes(skin):
        key = dense.data.shape_keys
        if key is None:
            continue
        for old, new in renames.items():
            kb = key.key_blocks.get(old)
            if kb is not None:
                kb.name = new


def render_shape_keys(skin):
    """The Key datablocks of the render meshes of `skin` that have shape keys (addon.speech's NLA targets)."""
    return [d.data.shape_keys for d in render_meshes(skin) if d.data.shape_keys is not None]
