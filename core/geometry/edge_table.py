"""The 3m directed edges of a triangle mesh grouped by undirected edge with one integer sort (faster and lighter than
sorting edge pairs row-wise), the table the clean-up steps and the hole finder share."""

import numpy as np


def edge_table(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The 3m directed face edges (face f's k-th edge is row k*m + f, running faces[f, k] -> faces[f, (k+1) % 3])
    grouped by undirected edge: (order (3m,) sorting the rows by edge, start (k+1,) of each edge's run in order,
    edge_of (3m,) undirected edge index of each row, forward (3m,) bool: the row runs from the smaller index).
    faces: (m, 3) int64 vertex indices below n_vertices."""
    a = faces[:, [0, 1, 2]].T.ravel()
    b = faces[:, [1, 2, 0]].T.ravel()
    key = np.minimum(a, b) * np.int64(n_vertices) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    head = np.ones(len(ks), bool)
    head[1:] = ks[1:] != ks[:-1]
    start = np.append(np.flatnonzero(head), len(ks))
    edge_of = np.empty(len(ks), np.int64)
    edge_of[order] = np.cumsum(head) - 1
    return order, start, edge_of, a < b


def boundary_edges(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(k, 2) int64 the edges used by exactly one face, directed as that face runs them (a fast check for holes:
    one sort of 3m integer keys). faces: (m, 3) int."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros((0, 2), np.int64)
    order, start, _, _ = edge_table(faces, n_vertices)
    rows = order[start[:-1][np.diff(start) == 1]]
    m = len(faces)
    a = faces[rows % m, rows // m]
    b = faces[rows % m, (rows // m + 1) % 3]
    return np.stack([a, b], axis=1)
