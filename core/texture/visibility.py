"""Which vertices of a mesh a photo saw (paper §3.2: a vertex is bound only to a photo that shows it): a z-buffer of
the mesh rasterised in the photo's camera, then per vertex a depth test against it.

The raster runs at `raster_side` pixels on the photo's longer side (the test needs depth, not the photo's full
resolution), with perspective-correct depth: 1/z is linear across a projected triangle, so it is interpolated with
the screen-space barycentrics and inverted. A vertex is seen when it lies in front of the camera and inside the photo,
faces it (its normal toward the camera centre), and is no deeper than the z-buffer at its pixel by more than a
tolerance: a flat allowance plus the depth a surface at that slant can span across two raster pixels.
"""

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..jit import LazyKernels
from .calibration import PhotoCamera

_kernel = LazyKernels(globals())

RASTER_SIDE = 1024
# Flat depth allowance (m) and the raster pixels of slant allowance.
DEPTH_TOLERANCE_M = 0.002
SLANT_PIXELS = 2.0
# The steepest slant the allowance follows (cosine of the angle between the normal and the line of sight).
MIN_COSINE = 0.2


@_kernel
def _zbuffer(uv, z, faces, width, height):
    buf = np.full((height, width), np.inf)
    for k in range(faces.shape[0]):
        a, b, c = faces[k, 0], faces[k, 1], faces[k, 2]
        if z[a] <= 0.0 or z[b] <= 0.0 or z[c] <= 0.0:
            continue
        x0, y0, x1, y1, x2, y2 = uv[a, 0], uv[a, 1], uv[b, 0], uv[b, 1], uv[c, 0], uv[c, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0:
            continue
        lo_x = max(int(np.floor(min(x0, x1, x2))), 0)
        hi_x = min(int(np.ceil(max(x0, x1, x2))), width - 1)
        lo_y = max(int(np.floor(min(y0, y1, y2))), 0)
        hi_y = min(int(np.ceil(max(y0, y1, y2))), height - 1)
        iz0, iz1, iz2 = 1.0 / z[a], 1.0 / z[b], 1.0 / z[c]
        for j in range(lo_y, hi_y + 1):
            py = j + 0.5
            for i in range(lo_x, hi_x + 1):
                px = i + 0.5
                w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
                w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
                w2 = 1.0 - w0 - w1
                if w0 < -1e-9 or w1 < -1e-9 or w2 < -1e-9:
                    continue
                d = 1.0 / (w0 * iz0 + w1 * iz1 + w2 * iz2)
                if d < buf[j, i]:
                    buf[j, i] = d
    return buf


def depth_buffer(vertices: npt.ArrayLike, faces: npt.ArrayLike, camera: PhotoCamera,
                 raster_side: int = RASTER_SIDE) -> tuple[np.ndarray, float]:
    """The z-buffer of the mesh in the photo's camera: ((h, w) float64 depths in m along the optical axis, inf where
    no triangle covers the pixel, and the raster's scale in raster px per photo px)."""
    V = np.asarray(vertices, np.float64)
    F = np.ascontiguousarray(faces, np.int64)
    w, h = camera.image_size
    scale = float(raster_side) / float(max(w, h))
    rw, rh = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    uv, z = camera.project(V)
    _kernel.compile()
    return _zbuffer(np.ascontiguousarray(uv * scale), np.ascontiguousarray(z), F, rw, rh), scale


def visible_vertices(vertices: npt.ArrayLike, faces: npt.ArrayLike, normals: npt.ArrayLike, camera: PhotoCamera,
                     raster_side: int = RASTER_SIDE) -> np.ndarray:
    """(n,) bool: the vertices the photo saw (module docstring). vertices (n, 3) m and normals (n, 3) unit outward,
    head frame; faces (m, 3) int."""
    V = np.asarray(vertices, np.float64)
    N = np.asarray(normals, np.float64)
    if V.shape != N.shape or V.ndim != 2 or V.shape[1] != 3:
        raise MimeticError(f"{camera.name}: vertices {V.shape} and normals {N.shape} must both be (n, 3)")
    buf, scale = depth_buffer(V, faces, camera, raster_side)
    uv, z = camera.project(V)
    w, h = camera.image_size
    to_camera = camera.centre - V
    dist = np.linalg.norm(to_camera, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ij,ij->i", N, to_camera) / dist
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h) & (cos > 0)
    out = np.zeros(len(V), bool)
    idx = np.nonzero(inside)[0]
    if len(idx) == 0:
        return out
    px = np.clip((uv[idx] * scale).astype(np.int64), 0, [buf.shape[1] - 1, buf.shape[0] - 1])
    out[idx] = z[idx] <= buf[px[:, 1], px[:, 0]] + depth_tolerance(z[idx], cos[idx], camera.focal_px * scale)
    return out


def depth_tolerance(z: np.ndarray, cos: np.ndarray, raster_focal_px: float) -> np.ndarray:
    """How much deeper than the z-buffer (m, shape of z) a point at depth z (m) whose surface makes cosine `cos`
    with the line of sight may lie and still count as seen: DEPTH_TOLERANCE_M plus the depth a surface at that slant
    spans over SLANT_PIXELS raster pixels (raster_focal_px: the focal length in raster pixels)."""
    footprint = z / raster_focal_px                        # metres per raster pixel at that depth
    slant = np.sqrt(np.maximum(1.0 - cos ** 2, 0.0)) / np.maximum(cos, MIN_COSINE)
    return DEPTH_TOLERANCE_M + SLANT_PIXELS * footprint * slant
