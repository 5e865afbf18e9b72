"""Triangle quality of a mesh as the simulation sees it (paper §3.1: "triangles with similar edge length ... not
too long"): minimum angles, edge lengths, and how dense the mesh is near chosen points (eyes, mouth) against the rest.
"""

from collections.abc import Sequence

import numpy as np

from .mesh import edges_with_counts


def min_angles_deg(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) float64 degrees: the smallest interior angle of each triangle (0 for a degenerate one).

    vertices: (n, 3) float64. faces: (m, 3) int.
    """
    t = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    out = np.full(len(t), 180.0)
    for k in range(3):
        a = t[:, (k + 1) % 3] - t[:, k]
        b = t[:, (k + 2) % 3] - t[:, k]
        na = np.linalg.norm(a, axis=1)
        nb = np.linalg.norm(b, axis=1)
        # atan2 of |a x b| and a.b: accurate for slivers, where arccos of the cosine loses the small angle.
        ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b)))
        ang[(na == 0) | (nb == 0)] = 0.0
        out = np.minimum(out, ang)
    return out


def region_density(vertices: np.ndarray, faces: np.ndarray, centres: np.ndarray, radius: float) -> float:
    """Triangles per unit area within `radius` (metres) of any of `centres` (k, 3) metres, over triangles per unit
    area elsewhere; a ratio (1 = as dense as the rest). nan when either side holds no area."""
    v = np.asarray(vertices, dtype=np.float64)
    t = v[np.asarray(faces, dtype=np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    c = t.mean(axis=1)
    near = np.zeros(len(t), bool)
    for p in np.asarray(centres, dtype=np.float64).reshape(-1, 3):
        near |= np.linalg.norm(c - p, axis=1) <= radius
    a_in, a_out = area[near].sum(), area[~near].sum()
    if a_in <= 0 or a_out <= 0:
        return float("nan")
    return float((near.sum() / a_in) / ((~near).sum() / a_out))


def quality_report(vertices: np.ndarray, faces: np.ndarray, feature_points: Sequence[np.ndarray] | None = None,
                   feature_radius: float = 0.02) -> dict[str, float | int]:
    """What an artist reads about a mesh's triangles: counts, minimum-angle distribution (degrees: min, 5th
    percentile, median), edge lengths (mm: mean, longest; longest / mean), and, with feature_points ((3,) metres
    each, e.g. eye and lip landmarks), the triangle density within feature_radius metres of them over the rest."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    ang = min_angles_deg(v, f)
    edges, _ = edges_with_counts(f)
    length_mm = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1) * 1000.0
    report: dict[str, float | int] = {
        "vertices": int(len(np.unique(f))), "triangles": int(len(f)),
        "min_angle_deg": float(ang.min()), "min_angle_p5_deg": float(np.percentile(ang, 5)),
        "min_angle_median_deg": float(np.median(ang)),
        "mean_edge_mm": float(length_mm.mean()), "longest_edge_mm": float(length_mm.max()),
        "longest_over_mean_edge": float(length_mm.max() / length_mm.mean()),
    }
    if feature_points is not None and len(feature_points):
        report["feature_density_ratio"] = region_density(v, f, np.stack(feature_points), feature_radius)
    return report


def deformation_damage(rest: np.ndarray, posed: np.ndarray, faces: np.ndarray, collapse_deg: float = 5.0,
                       sound_deg: float = 15.0) -> dict[str, int | float]:
    """What a pose did to the triangles: inverted (the face normal turned more than 90 degrees from its rest
    direction: a fold) and collapsed (the minimum angle fell under collapse_deg where it was above sound_deg at
    rest: a spike or a slit), with the worst minimum angle among the faces that were sound.

    rest, posed: (n, 3) float64 metres, the same vertices before and after. faces: (m, 3) int.
    Returns a dict: inverted, collapsed (counts), worst_sound_min_angle_deg.
    """
    r = np.asarray(rest, dtype=np.float64)
    p = np.asarray(posed, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)

    def normals(v):
        t = v[f]
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    n0, n1 = normals(r), normals(p)
    inverted = np.einsum("ij,ij->i", n0, n1) < 0
    a0, a1 = min_angles_deg(r, f), min_angles_deg(p, f)
    sound = a0 > sound_deg
    return {"inverted": int(inverted.sum()), "collapsed": int((sound & (a1 < collapse_deg)).sum()),
            "worst_sound_min_angle_deg": float(a1[sound].min()) if sound.any() else float("nan")}
