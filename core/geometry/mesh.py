"""Triangle meshes as plain arrays, and their topology: edges, boundary loops, manifoldness."""

from dataclasses import dataclass, field

import numpy as np

from ..errors import MimeticError


@dataclass
class TriMesh:
    """A triangle mesh.

    vertices: (n, 3) float64, metres. faces: (m, 3) int32 vertex indices, counter-clockwise seen from outside.
    uv: optional (m, 3, 2) float32 per-corner texture coordinates. name: for messages.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "mesh"
    uv: np.ndarray | None = None
    attributes: dict = field(default_factory=dict)

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise MimeticError(f"{self.name}: vertices must be (n, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise MimeticError(f"{self.name}: faces must be (m, 3) triangles, got {self.faces.shape}")
        if len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise MimeticError(f"{self.name}: a face refers to a vertex that does not exist")

    def copy(self, vertices: np.ndarray | None = None, name: str | None = None) -> "TriMesh":
        return TriMesh(self.vertices.copy() if vertices is None else vertices, self.faces.copy(),
                       name or self.name, None if self.uv is None else self.uv.copy(), dict(self.attributes))


def face_normals(vertices: np.ndarray, faces: np.ndarray, normalize: bool = True) -> np.ndarray:
    """(m, 3) face normals (unit when normalize; else twice the area vector)."""
    v = vertices[faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    if normalize:
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return n


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) area-weighted unit vertex normals."""
    fn = face_normals(vertices, faces, normalize=False)
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def edges_with_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges (k, 2) sorted per row, and how many faces use each (k,)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e.sort(axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq, counts


def vertex_rings(n: int, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The vertices' edge neighbours as CSR: ptr (n + 1,) int64 and nbr (2k,) int64, vertex i's neighbours being
    nbr[ptr[i]:ptr[i + 1]]. edges: (k, 2) int, each undirected edge once (edges_with_counts)."""
    e = np.asarray(edges, np.int64).reshape(-1, 2)
    both = np.concatenate([e, e[:, ::-1]])
    both = both[np.argsort(both[:, 0], kind="stable")]
    return np.searchsorted(both[:, 0], np.arange(n + 1)).astype(np.int64), both[:, 1].copy()


def edge_lengths(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(k,) lengths of the unique edges, metres."""
    e, _ = edges_with_counts(faces)
    return np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """The boundary as closed loops of vertex indices, each oriented as the faces see it.

    Raises MimeticError when the boundary is not a set of simple loops (a vertex with two boundary fans).
    """
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(directed, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    bnd = directed[counts[inv.ravel()] == 1]
    nxt = {}
    for a, b in bnd:
        if a in nxt:
            raise MimeticError(f"boundary vertex {a} starts two boundary edges (pinched boundary)")
        nxt[int(a)] = int(b)
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            if v not in nxt:
                raise MimeticError(f"boundary is open at vertex {v}")
            v = nxt[v]
        if v != start:
            raise MimeticError(f"boundary loop through vertex {v} is not simple")
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def manifold_problems(faces: np.ndarray, n_vertices: int) -> list[str]:
    """A list of plain-language problems that stop the mesh from being an oriented 2-manifold (empty if none).

    Checks: every edge has one or two faces; interior edges are used in opposite directions (consistent orientation);
    every vertex's faces form a single fan (no bow-tie vertices); no unreferenced vertex; no degenerate index triple.
    """
    problems = []
    if np.any((faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])):
        problems.append("a face repeats a vertex")
    e, counts = edges_with_counts(faces)
    if np.any(counts > 2):
        problems.append(f"{int(np.sum(counts > 2))} edges shared by more than two faces")
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    _, dcounts = np.unique(directed, axis=0, return_counts=True)
    if np.any(dcounts > 1):
        problems.append(f"{int(np.sum(dcounts > 1))} directed edges repeat (inconsistent orientation)")
    used = np.zeros(n_vertices, bool)
    used[faces.ravel()] = True
    if not used.all():
        problems.append(f"{int((~used).sum())} vertices belong to no face")
    # One fan per vertex: the faces around a vertex, linked through shared edges, are connected.
    around = [[] for _ in range(n_vertices)]
    for fi, f in enumerate(faces):
        for k in range(3):
            around[f[k]].append(fi)
    bowties = 0
    for v, fl in enumerate(around):
        if len(fl) < 2:
            continue
        # Each face around v contributes the two other vertices as a link edge; the link must be connected.
        parent = {}

        def find(x):
            while parent.setdefault(x, x) != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        for fi in fl:
            a, b = [int(x) for x in faces[fi] if x != v]
            parent[find(a)] = find(b)
        if len({find(x) for x in parent}) > 1:
            bowties += 1
    if bowties:
        problems.append(f"{bowties} vertices where separate fans of faces meet (bow-tie vertices)")
    return problems


def euler_characteristic(n_vertices: int, faces: np.ndarray) -> int:
    e, _ = edges_with_counts(faces)
    return n_vertices - len(e) + len(faces)
