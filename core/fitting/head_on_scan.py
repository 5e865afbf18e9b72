"""A Head on a scanned skin (paper §4.3): the reference skull placed by landmarks, the generic head's parts carried
on it, landmarks bound to the scan's surface, and which parts the skin encloses."""

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from ..anatomy.generic_head import jaw_weights
from ..anatomy.head import Head, Landmark
from ..geometry.barycentric import barycentric
from ..geometry.enclosure import inside_skin
from ..geometry.mesh import TriMesh
from ..geometry.proximity import TriangleBvh, build_bvh, closest_points
from .affine import place_reference_skull
from .skull_refinement import contain_parts, refine_affine, seat_eyes, skull_depths


def bind_to_surface(skin: TriMesh, points: Mapping[str, np.ndarray],
                    bvh: TriangleBvh | None = None) -> tuple[dict[str, Landmark], dict[str, float]]:
    """Landmarks on the skin nearest to points: name -> (3,) metres. Returns (name -> core.anatomy.head.Landmark,
    name -> distance to the skin in metres)."""
    names = list(points)
    if not names:
        return {}, {}
    q, dist, face = closest_points(skin.vertices, skin.faces, np.array([points[k] for k in names]), bvh=bvh)
    marks, off = {}, {}
    for k, qi, di, fi in zip(names, q, dist, face):
        marks[k] = Landmark(int(fi), barycentric(skin.vertices[skin.faces[fi]], qi))
        off[k] = float(di)
    return marks, off


def fit_head_to_scan(skin: TriMesh, picked: Mapping[str, npt.ArrayLike], generic: Head,
                     weights: Mapping[str, float] | None = None, name: str | None = None,
                     timings: dict[str, float] | None = None, refine: bool = True) -> tuple[Head, dict[str, Any]]:
    """A Head on the scanned skin: the reference skull placed by the picked landmarks, the generic head's parts
    carried on it (paper §4.3).

    skin: TriMesh, head frame, metres (core.io.scan.load_scan). picked: name -> (3,) metres, head frame; names
    matching the generic head's skin landmarks (at least 4). generic: the generic Head whose skull, parts, eyes and
    landmarks are carried (read-only: what it gives is copied). weights: optional name -> weight.
    The skull_to_head affine is fitted to the generic head's landmarks (core.fitting.affine); cranium, mandible,
    teeth, tongue and eyes are the generic head's, in the skull frame. Landmarks: the picked ones bound to the skin
    where they were picked; the generic head's other landmarks carried by the affine and bound to the nearest skin
    point. jaw_weights: core.anatomy.generic_head.jaw_weights of the skin mapped into the skull frame.
    Returns (head, report) with report: fit (place_reference_skull's), picked and transferred landmark names, their
    distances to the skin (off_surface_mm), parts_inside (per part: solid and enclosed fractions of its vertices,
    see inside_skin). timings: optional dict, given fit_s, bind_s and inside_s.
    refine: after the landmark affine, the refinement of core.fitting.skull_refinement (ICP against the skin with
    tissue-depth offsets, the skull pushed inside the skin by a smooth warp, the eyes seated behind the lids); its
    report under "refinement" (and refine_s in timings). False: the paper's landmark affine alone.
    """
    timings = {} if timings is None else timings
    t = time.perf_counter()
    reference = generic.landmark_positions()
    A, fit = place_reference_skull(skin, picked, reference, weights or None)
    timings["fit_s"] = time.perf_counter() - t

    t = time.perf_counter()
    bvh = build_bvh(skin.vertices, skin.faces)
    refinement: dict[str, Any] = {}
    if refine:
        names = fit["names"]
        A, refinement["icp"] = refine_affine(skin, A, generic, skull_depths(generic),
                                             np.array([reference[k] for k in names]),
                                             np.array([np.asarray(picked[k], float) for k in names]), bvh=bvh)
    transferred = {k: p @ A[:3, :3].T + A[:3, 3] for k, p in reference.items() if k not in picked}
    defined = {**{k: np.asarray(p, float).copy() for k, p in picked.items()}, **transferred}
    landmarks, off = bind_to_surface(skin, defined, bvh=bvh)
    head = Head(name=name or skin.name, skin=skin, skull_to_head=A,
                parts={k: m.copy() for k, m in generic.parts.items()},
                eye_mesh=None if generic.eye_mesh is None else generic.eye_mesh.copy(),
                eye_centers={k: np.array(c, float) for k, c in generic.eye_centers.items()},
                eye_colour=generic.eye_colour, landmarks=landmarks,
                bone_landmarks={k: np.array(p, float) for k, p in generic.bone_landmarks.items()},
                tmj_origin=np.array(generic.tmj_origin, float), tmj_axis=np.array(generic.tmj_axis, float),
                defined_landmarks=defined)
    if refine:
        refinement["containment"] = contain_parts(skin, head, bvh=bvh)
        refinement["eyes"] = seat_eyes(skin, head)
        timings["refine_s"] = time.perf_counter() - t
        t = time.perf_counter()
    head.jaw_weights = jaw_weights(head.to_skull(skin.vertices))
    timings["bind_s"] = time.perf_counter() - t
    t = time.perf_counter()
    inside = {}
    # The containment has just tested the bone where it now is: only the other parts are tested here.
    known = refinement["containment"].pop("inside") if refine else {}
    for role, part in head.parts.items():
        solid, enclosed = known[role] if role in known else inside_skin(skin, head.to_head(part.vertices), bvh=bvh)
        inside[role] = {"solid": float(solid.mean()), "enclosed": float(enclosed.mean())}
    timings["inside_s"] = time.perf_counter() - t
    report = dict(fit=fit, picked=sorted(picked), transferred=sorted(transferred),
                  off_surface_mm={k: d * 1000.0 for k, d in off.items()}, parts_inside=inside)
    if refine:
        report["refinement"] = refinement
    return head, report
