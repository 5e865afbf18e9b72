"""Mesh clean-up on plain arrays (paper §3.1: the scan is cleaned before it is decimated): duplicate vertices merged,
degenerate faces and unreferenced vertices removed, connected components labelled and the largest kept, non-manifold
edges and bow-tie vertices repaired, face orientation made consistent and outward, holes filled (core.geometry.holes)
and noise smoothed (core.geometry.denoise). `clean_mesh` runs the chain and reports every step.

Every step is vectorised numpy or a numba kernel and works on (m, 3) faces in O(m log m); memory peaks at a few
hundred bytes per face, so MAX_FACES bounds what clean_mesh accepts.
"""

import time
from typing import Any

import numpy as np

from ..errors import MimeticError
from ..jit import LazyKernels
from .denoise import taubin_smooth
from .edge_table import edge_table
from .holes import fill_holes

# Faces whose doubled area is below DEGENERATE_AREA x the squared bounding-box diagonal are degenerate (slivers that
# carry no surface; their normals are noise).
DEGENERATE_AREA = 1e-14
# Above this many faces clean_mesh refuses: its tables (sorted edge keys, corner labels) peak at ~600 bytes per face
# (measured: 10 M faces, 5.8 GB peak, 85-96 s on 2 cores shared with other jobs), so 12 M faces is ~7 GB, the most
# a desktop can be asked for. Decimate such a scan in its scanner software first.
MAX_FACES = 12_000_000

_kernel = LazyKernels(globals())


def merge_duplicate_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge vertices with identical coordinates. Returns (vertices (k, 3), faces (m, 3) remapped, merged count).

    The kept vertices are the first occurrence of each position, in the file's order (indices stay recognisable).
    """
    vertices = np.asarray(vertices)
    if len(vertices) == 0:
        return vertices, np.asarray(faces), 0
    # A lexicographic sort of the three columns (stable, so each run of equal positions starts with its first
    # occurrence) is several times faster than np.unique(axis=0) on millions of rows.
    order = np.lexsort(vertices.T[::-1])
    s = vertices[order]
    new = np.ones(len(s), bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    group = np.cumsum(new) - 1
    first = order[new]                                   # the first occurrence of each position
    rank_of_group = np.empty(len(first), np.int64)
    rank_of_group[np.argsort(first, kind="stable")] = np.arange(len(first))
    index = np.empty(len(vertices), np.int64)
    index[order] = rank_of_group[group]
    return vertices[np.sort(first)], index[faces], len(vertices) - len(first)


@_kernel
def _union_find_kernel(a, b, n):
    """Union-find with path halving; every root is the smallest node of its set (a union hangs the larger root
    under the smaller), so the labels are canonical."""
    parent = np.arange(n)
    for i in range(a.shape[0]):
        x, y = a[i], b[i]
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        while parent[y] != y:
            parent[y] = parent[parent[y]]
            y = parent[y]
        if x < y:
            parent[y] = x
        elif y < x:
            parent[x] = y
    for i in range(n):
        parent[i] = parent[parent[i]]           # parents have smaller indices, so one pass in order reaches roots
    return parent


def _label_links(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """(n,) int64 label per node of the graph with links a[i] - b[i]: the smallest node index of its component."""
    _kernel.compile()
    return _union_find_kernel(np.ascontiguousarray(a, dtype=np.int64), np.ascontiguousarray(b, dtype=np.int64),
                              int(n))


def connected_components(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(n_vertices,) int64 component label per vertex (vertices linked by face edges share a label)."""
    faces = np.asarray(faces, dtype=np.int64)
    return _label_links(np.concatenate([faces[:, 0], faces[:, 1]]), np.concatenate([faces[:, 1], faces[:, 2]]),
                        n_vertices)


def remove_degenerate_faces(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, int]:
    """Faces that repeat a vertex or have (near) zero area removed.

    vertices: (n, 3) float64, any length unit. faces: (m, 3) int. Zero area means a doubled area below
    DEGENERATE_AREA x the squared bounding-box diagonal. Returns (faces (k, 3) int64, removed count).
    """
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return faces, 0
    diag2 = float(np.sum(np.ptp(vertices, axis=0) ** 2))
    p0 = vertices[faces[:, 0]]
    area2 = np.sum(np.cross(vertices[faces[:, 1]] - p0, vertices[faces[:, 2]] - p0) ** 2, axis=1)
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    degenerate = repeated | (area2 <= (2 * DEGENERATE_AREA * diag2) ** 2)
    return faces[~degenerate], int(degenerate.sum())


def drop_unreferenced_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices no face uses removed. vertices: (n, 3); faces: (m, 3) int.

    Returns (vertices (k, 3), faces (m, 3) int64 remapped, kept (k,) int64: the old index of each kept vertex).
    """
    faces = np.asarray(faces, dtype=np.int64)
    used = np.zeros(len(vertices), bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return vertices[used], remap[faces], np.flatnonzero(used)


def face_components(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Connected components of the faces (linked through shared vertices).

    faces: (m, 3) int. Returns (label (m,) int64 in 0..c-1, ordered by decreasing face count; counts (c,) int64).
    """
    if len(faces) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    vertex_label = connected_components(faces, n_vertices)
    ids, face_label, counts = np.unique(vertex_label[faces[:, 0]], return_inverse=True, return_counts=True)
    order = np.argsort(-counts, kind="stable")
    rank = np.empty(len(ids), np.int64)
    rank[order] = np.arange(len(ids))
    return rank[face_label.ravel()], counts[order]


def keep_largest_component(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, list[int]]:
    """Only the connected component with the most faces kept (drops loose bits: hair strands, scanner debris).

    faces: (m, 3) int. Returns (faces (k, 3) int64, the face counts of the removed components, largest first).
    """
    faces = np.asarray(faces, dtype=np.int64)
    label, counts = face_components(faces, n_vertices)
    if len(counts) <= 1:
        return faces, []
    return faces[label == 0], [int(c) for c in counts[1:]]


def repair_nonmanifold_edges(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, int]:
    """Faces removed until every edge has at most two, removing as few as possible.

    At an edge with more than two faces, the two kept are the ones best attached to the rest of the surface: fewest
    boundary and non-manifold edges of their own (a fin or a dangling flap has them), and preferably running the edge
    in opposite directions (a consistently oriented pair). faces: (m, 3) int.
    Returns (faces (k, 3) int64, removed count).
    """
    faces = np.asarray(faces, dtype=np.int64)
    m = len(faces)
    if m == 0:
        return faces, 0
    order, start, edge_of, forward = edge_table(faces, n_vertices)
    count = np.diff(start)
    if not np.any(count > 2):
        return faces, 0
    row_count = count[edge_of].reshape(3, m)
    badness = ((row_count == 1) | (row_count > 2)).sum(axis=0)
    remove = np.zeros(m, bool)
    for e in np.flatnonzero(count > 2):
        rows = order[start[e]:start[e + 1]]
        rows = rows[~remove[rows % m]]
        if len(rows) <= 2:
            continue
        f = rows % m
        best, best_score = None, None
        for i in range(len(rows)):
            for j in range(i + 1, len(rows)):
                score = (badness[f[i]] + badness[f[j]], forward[rows[i]] == forward[rows[j]])
                if best_score is None or score < best_score:
                    best, best_score = (i, j), score
        assert best is not None
        drop = np.ones(len(rows), bool)
        drop[list(best)] = False
        remove[f[drop]] = True
    return faces[~remove], int(remove.sum())


def split_nonmanifold_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Bow-tie vertices (where separate fans of faces meet at one vertex) split: one copy of the vertex per fan.

    Needs every edge to have at most two faces (run repair_nonmanifold_edges first). vertices: (n, 3);
    faces: (m, 3) int. Returns (vertices (n + s, 3) with the copies appended, faces (m, 3) int64, s the copies made).
    """
    faces = np.asarray(faces, dtype=np.int64)
    m, n = len(faces), len(vertices)
    if m == 0:
        return vertices, faces, 0
    # Corners (face f, slot k) = node k*m + f. Two corners of one vertex are in one fan when their faces share an
    # edge through that vertex.
    order, start, _, _ = edge_table(faces, n)
    count = np.diff(start)
    if np.any(count > 2):
        raise MimeticError("split_nonmanifold_vertices needs every edge to have at most two faces")
    pair = start[:-1][count == 2]
    r1, r2 = order[pair], order[pair + 1]               # the two rows (directed edges) of each interior edge
    f1, k1, f2, k2 = r1 % m, r1 // m, r2 % m, r2 // m
    corner_vertex = faces.T.ravel()                      # node k*m + f -> its vertex
    # Row k of a face starts at its corner k and ends at corner (k+1) % 3; match the two faces' corners by vertex.
    s1, e1 = k1 * m + f1, ((k1 + 1) % 3) * m + f1
    s2, e2 = k2 * m + f2, ((k2 + 1) % 3) * m + f2
    same = corner_vertex[s1] == corner_vertex[s2]
    a = np.concatenate([s1, e1])
    b = np.concatenate([np.where(same, s2, e2), np.where(same, e2, s2)])
    label = _label_links(a, b, 3 * m)
    # Each vertex keeps its index for the fan with the smallest label; every further fan gets a new vertex.
    fans, fan_of = np.unique(label, return_inverse=True)
    fan_vertex = corner_vertex[fans]
    first = np.ones(len(fans), bool)
    by_vertex = np.argsort(fan_vertex, kind="stable")
    first[by_vertex[1:]] = fan_vertex[by_vertex[1:]] != fan_vertex[by_vertex[:-1]]
    extra = np.flatnonzero(~first)
    new_index = fan_vertex.copy()
    new_index[extra] = n + np.arange(len(extra))
    faces_out = new_index[fan_of.ravel()].reshape(3, m).T
    return np.concatenate([vertices, vertices[fan_vertex[extra]]]), np.ascontiguousarray(faces_out), len(extra)


@_kernel
def _orient_kernel(m, nbr_start, nbr_face, nbr_flip):
    """Breadth-first walk over faces: flip[f] such that neighbours run shared edges in opposite directions.
    Returns (flip (m,) int8, component (m,) int64, conflicts: edges that cannot agree, a non-orientable surface)."""
    flip = np.full(m, -1, np.int8)
    comp = np.full(m, -1, np.int64)
    queue = np.empty(m, np.int64)
    conflicts = 0
    c = 0
    for seed in range(m):
        if flip[seed] >= 0:
            continue
        flip[seed] = 0
        comp[seed] = c
        head, tail = 0, 1
        queue[0] = seed
        while head < tail:
            f = queue[head]
            head += 1
            for i in range(nbr_start[f], nbr_start[f + 1]):
                g = nbr_face[i]
                want = flip[f] ^ nbr_flip[i]
                if flip[g] < 0:
                    flip[g] = want
                    comp[g] = c
                    queue[tail] = g
                    tail += 1
                elif flip[g] != want:
                    conflicts += 1
        c += 1
    return flip, comp, conflicts // 2


def orient_faces(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, dict[str, int]]:
    """Face orientation made consistent (neighbours run their shared edge in opposite directions) by a breadth-first
    walk over the faces, then outward: a closed component with negative signed volume is turned inside out, an open
    one keeps the orientation most of its faces had.

    vertices: (n, 3) float64. faces: (m, 3) int, every edge with at most two faces. Returns (faces (m, 3) int64,
    {"flipped_faces", "inverted_components" (closed ones turned outward), "orientation_conflicts" (edges left
    inconsistent: the surface is non-orientable, a Moebius band)}).
    """
    _kernel.compile()
    faces = np.asarray(faces, dtype=np.int64)
    m = len(faces)
    stats = {"flipped_faces": 0, "inverted_components": 0, "orientation_conflicts": 0}
    if m == 0:
        return faces, stats
    order, start, _, forward = edge_table(faces, len(vertices))
    count = np.diff(start)
    if np.any(count > 2):
        raise MimeticError("orient_faces needs every edge to have at most two faces")
    pair = start[:-1][count == 2]
    r1, r2 = order[pair], order[pair + 1]
    fa, fb = r1 % m, r2 % m
    # The same direction along the shared edge means one of the two faces must flip relative to the other.
    rel = (forward[r1] == forward[r2]).astype(np.int8)
    src = np.concatenate([fa, fb])
    dst = np.concatenate([fb, fa])
    rel2 = np.concatenate([rel, rel])
    by = np.argsort(src, kind="stable")
    nbr_start = np.zeros(m + 1, np.int64)
    np.cumsum(np.bincount(src, minlength=m), out=nbr_start[1:])
    flip, comp, conflicts = _orient_kernel(m, nbr_start, dst[by], rel2[by])
    flip = flip.astype(bool)
    n_comp = int(comp.max()) + 1
    # Per component: keep the majority's orientation, then turn closed components outward (signed volume > 0).
    flipped_share = np.bincount(comp, weights=flip, minlength=n_comp) / np.bincount(comp, minlength=n_comp)
    flip ^= (flipped_share > 0.5)[comp]
    oriented = np.where(flip[:, None], faces[:, ::-1], faces)
    boundary_rows = order[start[:-1][count == 1]]
    open_comp = np.zeros(n_comp, bool)
    open_comp[comp[boundary_rows % m]] = True
    tri = vertices[oriented]
    centre = vertices[faces.ravel()].mean(axis=0)
    vol6 = np.einsum("ij,ij->i", tri[:, 0] - centre, np.cross(tri[:, 1] - centre, tri[:, 2] - centre))
    volume = np.bincount(comp, weights=vol6, minlength=n_comp)
    invert = (~open_comp) & (volume < 0)
    flip ^= invert[comp]
    stats.update(flipped_faces=int(flip.sum()), inverted_components=int(invert.sum()),
                 orientation_conflicts=int(conflicts))
    return np.where(flip[:, None], faces[:, ::-1], faces), stats


def _validate(vertices, faces, name):
    try:
        v = np.array(vertices, dtype=np.float64)
        f = np.array(faces, dtype=np.int64)
    except (TypeError, ValueError) as exc:
        raise MimeticError(f"{name}: vertices and faces must be numeric arrays ({exc})") from exc
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise MimeticError(f"{name}: the mesh has no vertices (got an array of shape {v.shape}, need (n, 3))")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise MimeticError(f"{name}: the mesh has no triangles (got faces of shape {f.shape}, need (m, 3))")
    if len(f) > MAX_FACES:
        raise MimeticError(f"{name}: {len(f):,} triangles is more than clean-up handles ({MAX_FACES:,}, about 7 GB "
                           f"of memory); decimate the scan in its scanner software first")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise MimeticError(f"{name}: {int(bad.sum())} vertices are not finite numbers (NaN or infinity), the first "
                           f"is vertex {int(np.argmax(bad))}")
    if f.min() < 0 or f.max() >= len(v):
        raise MimeticError(f"{name}: a face refers to a vertex that does not exist")
    return v, f


def clean_mesh(vertices: np.ndarray, faces: np.ndarray, *, merge: bool = True, largest_component: bool = True,
               repair: bool = True, orient: bool = True, fill_holes_max_mm: float = 25.0, denoise_mm: float = 0.0,
               name: str = "mesh") -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """The clean-up chain of a scan (paper §3.1), each step optional and reported.

    vertices: (n, 3) float64, metres. faces: (m, 3) int. Steps in order: merge (exactly duplicated vertices);
    degenerate faces removed (always); repair (faces removed so that every edge has at most two, then bow-tie
    vertices split); largest_component (the others reported by face count); orient (consistent, outward for closed
    parts); holes whose perimeter is below fill_holes_max_mm (mm) filled and faired (core.geometry.holes; 0 fills
    none; longer loops such as a neck cut or the mouth and eye openings are kept and reported); denoise_mm > 0:
    Taubin smoothing with about that mean displacement (core.geometry.denoise); unreferenced vertices dropped.
    The steps merge, degenerate faces, components and unreferenced vertices do not depend on the length unit.
    Returns (vertices (k, 3) float64 metres, faces (l, 3) int64, report): report["steps"] lists per step its name,
    vertices/faces before and after, seconds and what it did; the top level sums up merged_vertices,
    degenerate_faces, nonmanifold_faces_removed, split_vertices, components, removed_component_faces (list),
    flipped_faces, holes_filled, holes_kept, unreferenced_vertices and seconds.
    Raises MimeticError (naming `name`) for an empty mesh, non-finite vertices, bad indices, more than MAX_FACES
    triangles, or a mesh with nothing left after the clean-up.
    """

    t_all = time.perf_counter()
    v, f = _validate(vertices, faces, name)
    steps: list[dict[str, Any]] = []
    report: dict[str, Any] = {"steps": steps, "vertices_in": len(v), "faces_in": len(f)}

    def step(label, fn):
        nonlocal v, f
        t = time.perf_counter()
        before = (len(v), len(f))
        v, f, info = fn()
        steps.append({"step": label, "vertices_before": before[0], "faces_before": before[1],
                      "vertices_after": len(v), "faces_after": len(f), "seconds": time.perf_counter() - t, **info})
        if len(f) == 0:
            raise MimeticError(f"{name}: no triangles are left after the step '{label}' of the clean-up")

    if merge:
        def _merge():
            v2, f2, k = merge_duplicate_vertices(v, f)
            return v2, f2, {"merged_vertices": k}
        step("merge duplicate vertices", _merge)

    def _degenerate():
        f2, k = remove_degenerate_faces(v, f)
        if len(f2) == 0:
            raise MimeticError(f"{name}: every face is degenerate (zero area)")
        return v, f2, {"degenerate_faces": k}
    step("remove degenerate faces", _degenerate)

    def _unreferenced():
        v2, f2, kept = drop_unreferenced_vertices(v, f)
        return v2, f2, {"unreferenced_vertices": len(v) - len(kept)}

    if repair:
        def _edges():
            f2, k = repair_nonmanifold_edges(f, len(v))
            return v, f2, {"nonmanifold_faces_removed": k}
        step("repair non-manifold edges", _edges)

        def _bowties():
            v2, f2, k = split_nonmanifold_vertices(v, f)
            return v2, f2, {"split_vertices": k}
        step("drop unreferenced vertices", _unreferenced)
        step("split bow-tie vertices", _bowties)

    if largest_component:
        def _largest():
            f2, removed = keep_largest_component(f, len(v))
            return v, f2, {"components": len(removed) + 1, "removed_component_faces": removed}
        step("keep largest component", _largest)

    step("drop unreferenced vertices", _unreferenced)

    if orient:
        def _orient():
            f2, info = orient_faces(v, f)
            return v, f2, info
        step("orient faces", _orient)

    if fill_holes_max_mm > 0:
        if not repair:
            raise MimeticError(f"{name}: filling holes needs the non-manifold repair (repair=True)")

        def _holes():
            v2, f2, info = fill_holes(v, f, max_perimeter=fill_holes_max_mm / 1000.0)
            return v2, f2, info
        step("fill holes", _holes)

    if denoise_mm > 0:
        def _denoise():
            v2, info = taubin_smooth(v, f, amount_mm=denoise_mm)
            return v2, f, info
        step("denoise", _denoise)

    def total(key):
        return sum(s.get(key, 0) for s in steps)

    report.update(merged_vertices=total("merged_vertices"), degenerate_faces=total("degenerate_faces"),
                  nonmanifold_faces_removed=total("nonmanifold_faces_removed"),
                  split_vertices=total("split_vertices"), unreferenced_vertices=total("unreferenced_vertices"),
                  flipped_faces=total("flipped_faces"),
                  components=next((s["components"] for s in steps if "components" in s), None),
                  removed_component_faces=next((s["removed_component_faces"] for s in steps
                                                if "removed_component_faces" in s), []),
                  holes_filled=total("holes_filled"), holes_kept=total("holes_kept"),
                  vertices=len(v), faces=len(f), seconds=time.perf_counter() - t_all)
    return v, f, report


def cut_faces(faces: np.ndarray, remove: np.ndarray, name: str = "mesh") -> np.ndarray:
    """Faces (m, 3) int without those flagged in `remove` (m,) bool, and then without the faces that would leave
    pinched (bow-tie) boundary vertices or dangling ears, until the cut's rim is clean. Returns the kept faces (k, 3).
    Raises MimeticError naming `name` when no clean rim is reached."""
    f = faces[~remove]
    for _ in range(20):
        directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        key = np.sort(directed, axis=1)
        _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        bnd = (cnt[inv.ravel()] == 1).reshape(3, -1).T          # (m, 3) boundary flags per face edge
        starts = np.bincount(directed[cnt[inv.ravel()] == 1][:, 0], minlength=f.max() + 1)
        pinched = np.nonzero(starts > 1)[0]
        bad = bnd.sum(axis=1) >= 2
        if len(pinched):
            bad |= np.isin(f, pinched).any(axis=1)
        if not bad.any():
            return f
        f = f[~bad]
    raise MimeticError(f"{name}: the openings could not be cut cleanly (pinched boundary)")
