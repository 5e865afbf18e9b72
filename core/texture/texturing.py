"""A head textured from photos of the person (paper §3.2, issue 13): each photo's camera from its point pairs
(core.texture.calibration), refined by the photos' agreement with each other (core.texture.refinement), the UV
layout (the mesh's own, or a new unwrap), and one atlas baked from all the photos (core.texture.atlas); and the
re-bake of the stored cameras onto an edited mesh (after decimation, fitting or any edit of the head), with no new
clicks.
"""

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..geometry.mesh import vertex_normals
from .atlas import DEFAULT_RESOLUTION, Atlas, bake_atlas, photo_linear
from .calibration import PhotoCamera, PhotoPoints, calibrate_photo, focal_from_35mm
from .refinement import refine_cameras
from .visibility import visible_vertices

# The share of the front of the head (its surface facing -Y, the face's side) the photos must see between them.
MIN_FRONT_SEEN = 0.2
# The largest mesh without UVs that is unwrapped here (core.geometry.uv_layout takes ~1 s per 17k triangles, but minutes
# on a 268k-triangle scan).
UNWRAP_MAX_TRIANGLES = 60_000


@dataclass
class Texturing:
    """atlas: the bake (core.texture.atlas.Atlas). uv: (m, 3, 2) float64, the layout it was baked on (the mesh's
    own, or the unwrap made for it). cameras: the photos' cameras, in the photos' order. report: per_photo
    calibration (pairs, inliers, rejected pair labels, rms_px, focal_px, seconds), uv_source, the bake's report, and
    seconds split by stage."""

    atlas: Atlas
    uv: np.ndarray
    cameras: list[PhotoCamera]
    report: dict[str, Any]


def calibrate_photos(points: list[PhotoPoints], infos: dict[str, dict[str, Any]]) -> tuple[list[PhotoCamera],
                                                                                          list[dict[str, Any]]]:
    """One camera per photo of `points` (core.texture.calibration.PhotoPoints, as core.io.photos reads them), in
    that order. infos: file -> read_photo's info (size, focal_35mm from EXIF); a pairs file's focal_35mm overrides
    EXIF. Returns the cameras and a report per photo. Raises MimeticError naming the photo (and the pair) when a
    photo is missing or cannot be calibrated."""
    cameras, report = [], []
    for q in points:
        if q.file not in infos:
            raise MimeticError(f"{q.file}: the pairs name this photo but it is not among the photos given "
                               f"({', '.join(sorted(infos)) or 'none'})")
        info = infos[q.file]
        size = tuple(int(v) for v in info["size"])
        focal_35 = q.focal_35mm if q.focal_35mm is not None else info.get("focal_35mm")
        cam = calibrate_photo(q.points_3d, q.points_2d, (size[0], size[1]), name=q.file,
                              focal_px=None if focal_35 is None else focal_from_35mm(focal_35, (size[0], size[1])))
        cameras.append(cam)
        report.append({"photo": q.file, "pairs": len(q.labels), "inliers": int(cam.inliers.sum()),
                       "rejected": [q.labels[i] for i in np.flatnonzero(~cam.inliers)],
                       "residuals_px": {q.labels[i]: float(r) for i, r in enumerate(cam.residuals_px)},
                       "rms_px": cam.rms_px, "focal_px": cam.focal_px, "focal_from": "EXIF" if focal_35 is not None
                       and q.focal_35mm is None else ("pairs file" if q.focal_35mm is not None else "searched"),
                       "seconds": cam.seconds})
    return cameras, report


def front_seen(vertices: np.ndarray, faces: np.ndarray, cameras: list[PhotoCamera]) -> float:
    """The share (0..1, by vertex count) of the front of the head - vertices whose normals face -Y by more than 45
    degrees - that at least one of the cameras sees (core.texture.visibility)."""
    N = vertex_normals(vertices, faces)
    front = N[:, 1] < -np.sqrt(0.5)
    if not front.any():
        return 0.0
    seen = np.zeros(len(vertices), bool)
    for cam in cameras:
        seen |= visible_vertices(vertices, faces, N, cam)
    return float(seen[front].mean())


def texture_from_photos(vertices: npt.ArrayLike, faces: npt.ArrayLike, uv: npt.ArrayLike | None,
                        photos: dict[str, np.ndarray], infos: dict[str, dict[str, Any]], points: list[PhotoPoints],
                        resolution: int = DEFAULT_RESOLUTION, refine: bool = True, **bake_options: Any) -> Texturing:
    """Calibrate the photos from their pairs, refine the cameras by photo-consistency (refine, core.texture.
    refinement) and bake them onto the mesh (module docstring).

    vertices: (n, 3) float64 m, head frame (the frame the pairs' 3-D points are in). faces: (m, 3) int. uv: (m, 3,
    2) per corner, or None to unwrap the mesh (core.geometry.uv_layout). photos: file -> (h, w, 3) image (read_photo);
    infos: file -> read_photo's info. points: the pairs (read_photo_points); a photo without pairs is not used (the
    report says so). bake_options: core.texture.atlas.bake_atlas's. Raises MimeticError (naming the photo or the
    pair) when a photo cannot be calibrated, or when the photos do not show the front of the head."""
    t0 = time.perf_counter()
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    cameras, calibration = calibrate_photos(points, infos)
    t_cal = time.perf_counter() - t0
    used = [photos[q.file] for q in points]
    refinement: dict[str, Any] = {"per_photo": [], "seconds": 0.0, "done": False}
    if refine and len(cameras) > 1:
        cameras, refinement = refine_cameras(V, F, [photo_linear(img, q.file) for img, q in zip(used, points)],
                                             cameras, points)
        refinement["done"] = True
    texturing = rebake(V, F, uv, used, cameras, resolution, **bake_options)
    unused = sorted(set(photos) - {q.file for q in points})
    texturing.report.update(calibration=calibration, calibration_s=t_cal, refinement=refinement,
                            unused_photos=unused, seconds=time.perf_counter() - t0)
    return texturing


def rebake(vertices: npt.ArrayLike, faces: npt.ArrayLike, uv: npt.ArrayLike | None, photos: list[np.ndarray],
           cameras: list[PhotoCamera], resolution: int = DEFAULT_RESOLUTION, **bake_options: Any) -> Texturing:
    """Bake photos through known cameras (calibrated earlier, stored with the head) onto a mesh - the head after an
    edit, with no new clicks. Arguments as texture_from_photos (photos in the cameras' order)."""
    t0 = time.perf_counter()
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise MimeticError(f"texture: the mesh must be (n, 3) vertices and (m, 3) faces, got {V.shape} and {F.shape}")
    seen = front_seen(V, F, cameras)
    if seen < MIN_FRONT_SEEN:
        raise MimeticError(f"the photos ({', '.join(c.name for c in cameras)}) show {100 * seen:.0f}% of the front "
                           f"of the head; at least {100 * MIN_FRONT_SEEN:.0f}% must be seen (add a frontal photo, or "
                           f"check that its pairs are on the right points)")
    t_uv = time.perf_counter()
    uv_source = "the mesh's own"
    if uv is None:
        from ..geometry.uv_layout import unwrap

        if len(F) > UNWRAP_MAX_TRIANGLES:
            raise MimeticError(f"the mesh has no UV layout and {len(F)} triangles: Mimetic unwraps heads of up to "
                               f"{UNWRAP_MAX_TRIANGLES} (a dense scan takes minutes); give it a layout first "
                               f"(Blender: UV > Smart UV Project) or bake onto the decimated head")
        layout = unwrap(V, F, resolution=int(resolution))
        UV = layout.uv
        uv_source = f"unwrapped ({layout.report.get('charts', '?')} charts)"
    else:
        UV = np.asarray(uv, np.float64)
    t_uv = time.perf_counter() - t_uv
    atlas = bake_atlas(V, F, UV, photos, cameras, resolution, **bake_options)
    report = {"uv_source": uv_source, "uv_s": t_uv, "front_seen": seen, "bake": atlas.report,
              "seconds": time.perf_counter() - t0}
    return Texturing(atlas, UV, cameras, report)
