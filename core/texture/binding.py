"""Each vertex bound to the photo that shows it best, and the vertices no photo saw bound by region growing (paper
§3.2).

Seen vertices: the score of a photo for a vertex is the texel density it gives the surface there, cos(theta) * f / z
(px per metre of surface: the focal length over the depth, foreshortened by the angle theta between the normal and
the line of sight); each vertex takes the best-scoring photo among those that saw it (core.texture.visibility).

Unseen vertices (inside and behind the ears, inside the lips), as the paper does: for an unbound vertex v the region
R_v grows over v's topological neighbourhood, ring by ring, until it holds bound vertices; v takes the photo most of
those are bound to, and its photo coordinates are interpolated from theirs (weighted by inverse edge distance). A tie
is broken by the remaining valid bindings of R_v (the photos that saw its vertices besides the one they took), then by
a seeded random choice among the most frequent. Interpolated coordinates that fall outside the photo move the vertex
to the next most frequent photo of R_v; if none works it stays unbound (-1).
"""

from collections import Counter
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..geometry.mesh import edges_with_counts, vertex_rings
from .calibration import PhotoCamera
from .visibility import visible_vertices

# The most rings R_v grows before a vertex is left unbound.
MAX_RINGS = 64


@dataclass
class Binding:
    """photo: (n,) int64, the photo each vertex is bound to (-1: none). uv: (n, 2) float64 px in that photo (nan where
    unbound). score: (n, p) float64, each photo's score for each vertex (0 where it did not see it). grown: (n,) bool,
    the vertices bound by region growing. report: vertices, seen, grown, unbound, ties (regions whose two most frequent
photos were level), per_photo [{photo: name, vertices: count}] in the cameras' order."""

    photo: np.ndarray
    uv: np.ndarray
    score: np.ndarray
    grown: np.ndarray
    report: dict


def bind_vertices(vertices: npt.ArrayLike, faces: npt.ArrayLike, normals: npt.ArrayLike,
                  cameras: list[PhotoCamera], seen: list[np.ndarray] | None = None, seed: int = 0) -> Binding:
    """Bind every vertex (n, 3) m, with its unit normal (n, 3), of the mesh (faces (m, 3)) to a photo (module
    docstring). cameras: the photos' cameras. seen: optional per photo (n,) bool (default: visible_vertices).
    seed: for the last tie-break."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    N = np.asarray(normals, np.float64)
    n, p = len(V), len(cameras)
    if p == 0:
        raise MimeticError("texture binding needs at least one photo")
    if seen is None:
        seen = [visible_vertices(V, F, N, c) for c in cameras]
    score = np.zeros((n, p))
    uv_all = np.full((p, n, 2), np.nan)
    for k, (cam, s) in enumerate(zip(cameras, seen)):
        uv, z = cam.project(V)
        uv_all[k] = uv
        to_cam = cam.centre - V
        cos = np.einsum("ij,ij->i", N, to_cam) / np.linalg.norm(to_cam, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            score[:, k] = np.where(np.asarray(s, bool) & (z > 0), np.maximum(cos, 0.0) * cam.focal_px / z, 0.0)
    photo = np.where(score.max(axis=1) > 0, np.argmax(score, axis=1), -1)
    uv = np.full((n, 2), np.nan)
    bound = photo >= 0
    uv[bound] = uv_all[photo[bound], np.nonzero(bound)[0]]
    ptr, nbr = vertex_rings(n, edges_with_counts(F)[0])
    valid = score > 0
    rng = np.random.default_rng(seed)
    grown = np.zeros(n, bool)
    ties = 0
    original = bound.copy()
    used = set(np.unique(F).tolist())
    for v in np.nonzero(~bound)[0]:
        if v not in used:
            continue
        # R_v: grow ring by ring until it holds bound vertices (the originally bound: grown ones do not seed others).
        dist = {int(v): 0.0}
        frontier = [int(v)]
        region: list[int] = []
        for _ in range(MAX_RINGS):
            nxt = []
            for a in frontier:
                for b in nbr[ptr[a]:ptr[a + 1]]:
                    b = int(b)
                    d = dist[a] + float(np.linalg.norm(V[a] - V[b]))
                    if b not in dist:
                        dist[b] = d
                        nxt.append(b)
                    elif d < dist[b]:
                        dist[b] = d
            region = [b for b in nxt if original[b]]
            if region:
                break
            frontier = nxt
            if not frontier:
                break
        if not region:
            continue
        counts = Counter(int(photo[b]) for b in region)
        order = _ranked(counts, region, valid, rng)
        if len(order) > 1 and counts[order[0]] == counts[order[1]]:
            ties += 1
        for k in order:
            members = [b for b in region if photo[b] == k]
            w = np.array([1.0 / max(dist[b], 1e-9) for b in members])
            guess = (w[:, None] * uv_all[k, members]).sum(axis=0) / w.sum()
            W, H = cameras[k].image_size
            if 0 <= guess[0] < W and 0 <= guess[1] < H:
                photo[v], uv[v], grown[v] = k, guess, True
                break
    per_photo = [{"photo": cameras[k].name, "vertices": int((photo == k).sum())} for k in range(p)]
    report = {"vertices": n, "seen": int(original.sum()), "grown": int(grown.sum()),
              "unbound": int(((photo < 0) & np.isin(np.arange(n), list(used))).sum()), "ties": ties,
              "per_photo": per_photo}
    return Binding(photo=photo, uv=uv, score=score, grown=grown, report=report)


def _ranked(counts, region, valid, rng):
    """Photos of R_v, most frequent first; ties broken by the region's other valid bindings, then at random."""
    top = max(counts.values())
    ranked = sorted(counts, key=lambda k: -counts[k])
    best = [k for k in ranked if counts[k] == top]
    if len(best) > 1:
        extra = {k: int(valid[region, k].sum()) for k in best}
        most = max(extra.values())
        best = [k for k in best if extra[k] == most]
        if len(best) > 1:
            best = [best[int(rng.integers(len(best)))]]
    return best + [k for k in ranked if k not in best]
