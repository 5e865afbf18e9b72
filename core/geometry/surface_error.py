"""How far one surface is from another, measured on dense area-uniform samples (paper §3.1: "1–2 mm distance error
from the point of the original mesh to the surface of the new mesh").

The error of an approximation (a decimated cage, a cleaned or denoised scan) is one-sided: every point of the
original surface to its closest point on the new one. Vertices alone under-sample it (a long thin triangle of the
original can pass far from the new surface between its corners), so the original is sampled uniformly by area, its
vertices added, and the closest points found exactly (core.geometry.proximity.closest_points).
"""

from typing import NamedTuple

import numpy as np

from ..errors import MimeticError
from ..jit import LazyKernels
from .proximity import TriangleBvh, build_bvh, closest_points

# Samples per square millimetre of the original surface by default: a 0.5 mm spacing, finer than the 1-2 mm the
# paper tolerates, so a bound checked on them misses at most what a 0.5 mm patch can hide.
DEFAULT_SAMPLES_PER_MM2 = 4.0
# No more than this many area samples unless asked (a 268k-triangle head at 4/mm^2 is ~0.7 M; a 10 M-triangle scan
# would be tens of millions); vertices are always added on top.
DEFAULT_MAX_SAMPLES = 2_000_000


_kernel = LazyKernels(globals())


@_kernel
def _place_samples(V, F, cdf, u, r, points, which):
    """Sample i on the face whose cumulative area cdf (m,) first exceeds u[i] (u sorted ascending, so one walk
    along cdf finds them all, in face order), at the point with unit-square coordinates r[i] folded into the
    triangle."""
    f = 0
    m = F.shape[0]
    for i in range(u.shape[0]):
        while f < m - 1 and cdf[f] <= u[i]:
            f += 1
        s = r[i, 0]
        t = r[i, 1]
        if s + t > 1.0:
            s = 1.0 - s
            t = 1.0 - t
        a, b, c = F[f, 0], F[f, 1], F[f, 2]
        for k in range(3):
            points[i, k] = V[a, k] + s * (V[b, k] - V[a, k]) + t * (V[c, k] - V[a, k])
        which[i] = f


class SurfaceError(NamedTuple):
    """One-sided distances from samples of a reference surface to an approximating one.

    distances: (q,) float64 metres, one per sample. max_mm, mean_mm, rms_mm, p99_mm: float, millimetres.
    samples: int. worst: (3,) float64 metres, the sample farthest from the approximation.
    """

    distances: np.ndarray
    max_mm: float
    mean_mm: float
    rms_mm: float
    p99_mm: float
    samples: int
    worst: np.ndarray

    def as_dict(self) -> dict[str, float | int]:
        return {"max_error_mm": self.max_mm, "mean_error_mm": self.mean_mm, "rms_error_mm": self.rms_mm,
                "p99_error_mm": self.p99_mm, "error_samples": self.samples}


def sample_surface(vertices: np.ndarray, faces: np.ndarray, per_mm2: float = DEFAULT_SAMPLES_PER_MM2,
                   max_samples: int = DEFAULT_MAX_SAMPLES, seed: int = 0,
                   include_vertices: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Points spread uniformly by area over a triangle mesh.

    vertices: (n, 3) float64 metres. faces: (m, 3) int. per_mm2: samples per square millimetre (capped so that no
    more than max_samples are drawn). seed: the generator's seed (same seed, same points). include_vertices: add
    every vertex that a face uses.
    Returns points (q, 3) float64 metres and face (q,) int64, the face each point lies on.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        raise MimeticError("cannot sample a surface with no faces")
    e1 = v[f[:, 1]] - v[f[:, 0]]
    e2 = v[f[:, 2]] - v[f[:, 0]]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    total_mm2 = float(area.sum()) * 1e6
    count = int(min(max_samples, max(1, round(total_mm2 * per_mm2))))
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area)
    # Inverse-CDF sampling of the face by area; uniform in a triangle by folding the unit square's upper half
    # back onto the lower one.
    u = np.sort(rng.random(count)) * cdf[-1]
    r = rng.random((count, 2))
    points = np.empty((count, 3))
    which = np.empty(count, np.int64)
    _kernel.compile()
    _place_samples(v, f, cdf, u, r, points, which)
    if include_vertices:
        used = np.flatnonzero(np.bincount(f.ravel(), minlength=len(v)))
        # Each vertex belongs to some face; any of them will do for the label.
        first_face = np.empty(len(v), np.int64)
        first_face[f.ravel()[::-1]] = np.repeat(np.arange(len(f)), 3)[::-1]
        points = np.concatenate([points, v[used]])
        which = np.concatenate([which, first_face[used]])
    return points, which.astype(np.int64)


def distance_to_surface(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                        bvh: TriangleBvh | None = None) -> SurfaceError:
    """One-sided distances from `points` (q, 3) float64 metres to the mesh (vertices (n, 3) metres, faces (m, 3)).

    bvh: optional, from core.geometry.proximity.build_bvh(vertices, faces), to reuse.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        raise MimeticError("no sample points to measure the distance from")
    if len(faces) == 0:
        raise MimeticError("the approximating mesh has no faces")
    bvh = bvh if bvh is not None else build_bvh(vertices, faces)
    _, d, _ = closest_points(vertices, faces, p, bvh=bvh)
    mm = d * 1000.0
    worst = int(np.argmax(mm))
    return SurfaceError(d, float(mm[worst]), float(mm.mean()), float(np.sqrt(np.mean(mm * mm))),
                        float(np.percentile(mm, 99)), len(p), p[worst].copy())


def surface_error(reference_vertices: np.ndarray, reference_faces: np.ndarray, vertices: np.ndarray,
                  faces: np.ndarray, per_mm2: float = DEFAULT_SAMPLES_PER_MM2,
                  max_samples: int = DEFAULT_MAX_SAMPLES, seed: int = 0) -> SurfaceError:
    """The one-sided error of an approximation: area-uniform samples of the reference (plus its vertices), each to
    its closest point on the approximation. All positions float64 metres; faces (m, 3) int."""
    points, _ = sample_surface(reference_vertices, reference_faces, per_mm2, max_samples, seed)
    return distance_to_surface(points, vertices, faces)
