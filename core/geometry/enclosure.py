"""Which points a skin encloses: inside its solid, or in a cavity that is open only through a slit (a scan's mouth
bag behind closed lips, its eye sockets), where teeth, tongue and parts of the skull belong."""

import numpy as np
import numpy.typing as npt

from .mesh import TriMesh
from .proximity import TriangleBvh, build_bvh, ray_hits, winding_numbers


def _fibonacci_directions(n):
    i = np.arange(n) + 0.5
    polar, azimuth = np.arccos(1 - 2 * i / n), np.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], axis=1)


def inside_skin(skin: TriMesh, points: npt.ArrayLike, directions: int = 64,
                bvh: TriangleBvh | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which points lie within the skin: (solid (n,) bool, enclosed (n,) bool).

    solid: generalized winding number > 0.5 (inside the closed surface). enclosed: solid, or no ray in `directions`
    evenly spread directions escapes the skin — inside a cavity of the scan that is open only through a slit, such as
    a game mesh's mouth bag behind closed lips or its eye sockets, where teeth, tongue and parts of the skull belong.
    points: (n, 3) metres, head frame.
    """
    p = np.asarray(points, float).reshape(-1, 3)
    bvh = build_bvh(skin.vertices, skin.faces) if bvh is None else bvh
    solid = winding_numbers(skin.vertices, skin.faces, p, bvh=bvh) > 0.5
    enclosed = solid.copy()
    rest = np.nonzero(~solid)[0]
    if len(rest):
        d = _fibonacci_directions(directions)
        t, _ = ray_hits(skin.vertices, skin.faces, np.repeat(p[rest], len(d), axis=0), np.tile(d, (len(rest), 1)),
                        bvh=bvh)
        enclosed[rest] = np.isfinite(t).reshape(len(rest), len(d)).all(axis=1)
    return solid, enclosed
