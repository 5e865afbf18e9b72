"""The named landmark set of a Mimetic head, and the checks a set must pass before a skull is fitted to it (paper
§4.3: "the reference skull is matched to the skin mesh using affine transformations" from corresponding points).

The names are the generic head's skin landmarks (core.anatomy.generic_head.skin_landmark_points); the fifteen that
the hand-picked fixtures use (tests/fixtures/landmarks) are the ones an artist is asked for, in PICK_ORDER. `_L` and
`_R` are the subject's left and right (+X of the head frame is the subject's left). Positions are metres in the head
frame (+Z up, -Y forward) unless a function says otherwise.

check_landmarks catches what a user can get wrong: too few points, points on one line or plane, two names on one
spot, names nobody knows, a point off the mesh, left and right swapped (a mirrored set), and axes or units that
contradict the face the landmarks describe (the eyes must be above the mouth, the nose in front of the ears, the eyes
some 60 mm apart).
"""

import difflib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..geometry.mesh import TriMesh
from ..geometry.proximity import TriangleBvh, closest_points
from .affine import FLAT_RATIO


@dataclass(frozen=True)
class LandmarkDefinition:
    """A named skin landmark: `name`, its anthropometric `definition` (how to find it on a face), and `mirror`, the
    name of its partner on the other side ("" on the midline)."""

    name: str
    definition: str
    mirror: str = ""


_SIDED = {
    "eye_inner": "inner corner of the eye (endocanthion): the medial end of the palpebral fissure; with the eye "
                 "closed, the medial end of the lid crease",
    "eye_outer": "outer corner of the eye (exocanthion): the lateral end of the palpebral fissure; with the eye "
                 "closed, the lateral end of the lid crease",
    "lip_corner": "corner of the mouth (cheilion): the lateral end of the mouth line between the lips",
    "gonion": "angle of the jaw: a lateral surface point (seen from the side) where the lower border of the "
              "mandible turns up into the ramus",
    "tragus": "the tragus: the bump at the front of the ear's lower concha, a lateral surface point",
    "supraorbital": "above the eye, on the upper rim of the orbit, in front of the supraorbital bone landmark",
    "infraorbital": "below the eye, on the lower rim of the orbit, in front of the infraorbital bone landmark",
    "zygion": "the most lateral point of the cheekbone (zygomatic arch)",
}
_MIDLINE = {
    "nose_tip": "tip of the nose (pronasale): the most anterior point of the nose on the midline profile",
    "subnasale": "where the columella meets the upper lip: the deepest point of the midline profile behind the "
                 "chord from the nose tip to the upper lip",
    "upper_lip": "the most anterior point of the upper lip on the midline (labrale superius), above the stomion",
    "lower_lip": "the most anterior point of the lower lip on the midline (labrale inferius), below the stomion",
    "chin": "the most anterior point of the chin (soft-tissue pogonion) below the mentolabial fold",
    "forehead": "the forehead on the midline, in front of the frontal eminence (metopion)",
    "glabella": "the most prominent point between the eyebrows, in front of the bony glabella",
    "nasion": "the deepest point of the nasal bridge between the eyes, in front of the bony nasion",
    "rhinion": "the skin over the lower end of the nasal bones on the nasal ridge",
    "mid_philtrum": "the middle of the philtrum, between subnasale and the upper lip",
    "mentolabial": "the deepest point of the fold between the lower lip and the chin",
    "menton": "the lowest point of the chin, beneath the mandible",
}


def _definitions():
    out = {}
    for stem, text in _SIDED.items():
        for side, other, where in (("L", "R", "subject's left"), ("R", "L", "subject's right")):
            out[f"{stem}_{side}"] = LandmarkDefinition(f"{stem}_{side}", f"{text} ({where})", f"{stem}_{other}")
    for name, text in _MIDLINE.items():
        out[name] = LandmarkDefinition(name, text)
    return out


DEFINITIONS: dict[str, LandmarkDefinition] = _definitions()
# The landmarks an artist picks, in the order the pick tool asks for them: the fixture files' fifteen (eye corners,
# nose, lips, chin, jaw angles and ears: spread in all three directions, so the affine is well conditioned).
PICK_ORDER: tuple[str, ...] = ("eye_inner_L", "eye_inner_R", "eye_outer_L", "eye_outer_R", "nose_tip", "subnasale",
                               "upper_lip", "lower_lip", "lip_corner_L", "lip_corner_R", "chin", "gonion_L",
                               "gonion_R", "tragus_L", "tragus_R")
# An affine map has 12 unknowns: 4 points in general position fix it.
MIN_LANDMARKS = 4
# Two names closer than this are the same point clicked twice (the closest real pair, the lips, is ~10 mm apart).
DUPLICATE_MM = 1.0
# Picked points lie on the surface (ray cast); farther than this from it, a point is not on this mesh.
MAX_OFF_SURFACE_MM = 5.0
# Distance between the eye centres (midpoints of the corners): adults 55-72 mm; a range wide enough for any face,
# narrow enough that a unit factor of 10 falls outside it.
EYE_DISTANCE_MM = (40.0, 90.0)
# The face's up and forward in the landmarks may differ this much from the mesh's before the axes count as wrong
# (a tilted or turned scan is fine; a quarter turn is not).
MAX_AXIS_ANGLE_DEG = 45.0

_EYES = ("eye_inner_L", "eye_outer_L", "eye_inner_R", "eye_outer_R")
_MOUTH = ("upper_lip", "lower_lip", "lip_corner_L", "lip_corner_R", "chin")
_FRONT = ("nose_tip", "subnasale", "upper_lip")
_BACK = (("tragus_L", "tragus_R"), ("gonion_L", "gonion_R"), _EYES)


def mirror_name(name: str) -> str | None:
    """The partner of a sided landmark name (`tragus_L` -> `tragus_R`), or None for a midline or unknown name."""
    d = DEFINITIONS.get(name)
    return (d.mirror or None) if d is not None else None


def _mean(points, names):
    have = [np.asarray(points[k], float) for k in names if k in points]
    return np.mean(have, axis=0) if have else None


@dataclass(frozen=True)
class LandmarkFrame:
    """The face's own axes, read from its landmarks: `up` (mouth to eyes), `forward` (from the ears or eyes toward
    the nose, made perpendicular to up), `left` = up x forward (the subject's left in a right-handed frame); unit
    (3,) vectors in the landmarks' coordinates. `eye_distance` (metres, or None): between the eye centres."""

    up: np.ndarray
    forward: np.ndarray
    left: np.ndarray
    eye_distance: float | None


def landmark_frame(points: Mapping[str, npt.ArrayLike]) -> LandmarkFrame | None:
    """The face's axes from named points (name -> (3,), any units and axes), or None when the points do not say
    (an eye corner, a mouth point and a nose point are needed). None of the axes depends on which side is called
    L: up and forward come from midpoints and midline points, so a mirrored set shows as a flipped `left`."""
    eyes, mouth, front = _mean(points, _EYES), _mean(points, _MOUTH), _mean(points, _FRONT[:1])
    if front is None:
        front = _mean(points, _FRONT)
    if eyes is None or mouth is None or front is None:
        return None
    up = eyes - mouth
    if np.linalg.norm(up) == 0:
        return None
    up = up / np.linalg.norm(up)
    forward = None
    for group in _BACK:
        back = _mean(points, group)
        if back is None:
            continue
        f = front - back
        f = f - (f @ up) * up
        if np.linalg.norm(f) > 1e-9 * max(np.linalg.norm(front - back), 1e-300):
            forward = f / np.linalg.norm(f)
            break
    if forward is None:
        return None
    left = np.cross(up, forward)
    dist = None
    if all(k in points for k in _EYES):
        cl, cr = _mean(points, _EYES[:2]), _mean(points, _EYES[2:])
        assert cl is not None and cr is not None
        dist = float(np.linalg.norm(cl - cr))
    return LandmarkFrame(up, forward, left, dist)


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))))


def _axis_name(v):
    k = int(np.argmax(np.abs(v)))
    return f"{'+' if v[k] > 0 else '-'}{'xyz'[k]}"


def check_names(names: list[str] | tuple[str, ...], source: str) -> None:
    """Raise MimeticError naming `source` and every name that is not a known landmark (with the nearest known
    name as a suggestion)."""
    unknown = [k for k in names if k not in DEFINITIONS]
    if unknown:
        hints = []
        for k in unknown:
            close = difflib.get_close_matches(str(k), list(DEFINITIONS), n=1)
            hints.append(f"'{k}'" + (f" (did you mean '{close[0]}'?)" if close else ""))
        others = sorted(set(DEFINITIONS) - set(PICK_ORDER))
        raise MimeticError(f"{source}: unknown landmark name{'s' if len(unknown) > 1 else ''} {', '.join(hints)}; "
                           f"known: {', '.join(PICK_ORDER)} and {', '.join(others)}")


def check_landmarks(points: Mapping[str, npt.ArrayLike], source: str, mesh: TriMesh | None = None,
                    file_to_head: npt.ArrayLike | None = None, max_off_surface_mm: float = MAX_OFF_SURFACE_MM,
                    bvh: TriangleBvh | None = None, check_axes: bool = True) -> dict[str, Any]:
    """Check a landmark set before a fit; raise MimeticError naming `source` (a file or object) and the landmarks
    at fault, or return what was measured.

    points: name -> (3,) float64, metres, head frame (+Z up, -Y forward, +X the subject's left), as the scan's
    reading put them (core.io.scan.read_landmarks). mesh: the skin they were picked on (head frame, metres), for
    the off-surface check. file_to_head: (4, 4), the scan's (core.io.scan.load_scan's report), to name the file's
    own axes in messages. check_axes: False for points in a frame of unknown orientation (an object's own
    coordinates, scaled to metres): the axes check is skipped, the rest holds in any frame.
    The checks, in order: known names; finite (3,) positions; at least MIN_LANDMARKS; no two within DUPLICATE_MM;
    not collinear, not coplanar (the affine would be undetermined, core.fitting.affine); left and right on their
    sides (a mirrored set: every L/R pair measured along the face's own left, landmark_frame);
    the eyes EYE_DISTANCE_MM apart (units); the face's up and forward within MAX_AXIS_ANGLE_DEG of the head
    frame's +Z and -Y (axes); every point within max_off_surface_mm of the mesh.
    Returns a dict: names (sorted), eye_distance_mm, up and forward (head frame, unit), up_angle_deg,
    forward_angle_deg, pairs_checked, off_surface_mm (name -> mm, with a mesh), skipped (checks the points could
    not make, and why).
    """
    names = sorted(points)
    check_names(names, source)
    P = {}
    for k in names:
        q = np.asarray(points[k], dtype=float)
        if q.shape != (3,) or not np.isfinite(q).all():
            raise MimeticError(f"{source}: landmark '{k}' is not three finite numbers: {points[k]!r}")
        P[k] = q
    if len(P) < MIN_LANDMARKS:
        raise MimeticError(f"{source}: {len(P)} landmark{'s' if len(P) != 1 else ''} ({', '.join(names) or 'none'});"
                           f" a skull fit needs at least {MIN_LANDMARKS} (an affine map has 12 unknowns), e.g. "
                           f"{', '.join(PICK_ORDER[:5])}")
    X = np.array([P[k] for k in names])
    d = np.linalg.norm(X[:, None] - X[None], axis=2)
    i, j = np.nonzero(np.triu(d < DUPLICATE_MM * 1e-3, 1))
    if len(i):
        pairs = ", ".join(f"'{names[a]}' and '{names[b]}' ({d[a, b] * 1000:.2f} mm)" for a, b in zip(i, j))
        raise MimeticError(f"{source}: landmarks on the same spot: {pairs} — one of each pair was placed twice")
    s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    spread = f"spread {s[0] * 1000:.1f}, {s[1] * 1000:.2f}, {s[2] * 1000:.3f} mm"
    if s[1] <= FLAT_RATIO * s[0]:
        raise MimeticError(f"{source}: the landmarks {', '.join(names)} lie on one line ({spread}); the skull's "
                           f"rotation about it is undetermined — add landmarks off that line")
    if s[2] <= FLAT_RATIO * s[0]:
        raise MimeticError(f"{source}: the landmarks {', '.join(names)} lie in one plane ({spread}); the affine fit "
                           f"is undetermined across it — add a landmark off the plane (a tragus or gonion)")

    report: dict[str, Any] = {"names": names, "skipped": {}, "pairs_checked": 0}
    frame = landmark_frame(P)
    if frame is None:
        report["skipped"]["frame"] = ("the landmarks do not give the face's axes (needs an eye corner, a mouth "
                                      "point and nose_tip or subnasale or upper_lip, and ears, jaw angles or eyes)")
    else:
        wrong = []
        for k in sorted(P):
            other = mirror_name(k)
            if k.endswith("_L") and other in P:
                report["pairs_checked"] += 1
                if (P[k] - P[other]) @ frame.left < 0:
                    wrong.append(f"{k}/{other}")
        if wrong and 2 * len(wrong) >= report["pairs_checked"]:
            raise MimeticError(f"{source}: the landmark set is mirrored: {', '.join(wrong)} lie on the wrong sides "
                               f"(_L is the subject's left: with the face toward you, on your right) — left and "
                               f"right are swapped, or the scan is mirrored")
        if wrong:
            raise MimeticError(f"{source}: {', '.join(wrong)} lie on the wrong sides of the face (_L is the "
                               f"subject's left) — swap them")
        report.update(up=frame.up.tolist(), forward=frame.forward.tolist())
        if frame.eye_distance is None:
            report["skipped"]["units"] = "needs all four eye corners"
        else:
            mm = frame.eye_distance * 1000.0
            report["eye_distance_mm"] = mm
            lo, hi = EYE_DISTANCE_MM
            if not lo <= mm <= hi:
                factor = 10.0 ** round(float(np.log10(mm / 62.0)))
                hint = (f" — the units are probably off by {factor:g}x (mm read as m, or m as mm)"
                        if factor != 1 else " — the eye corners are misplaced")
                raise MimeticError(f"{source}: the eyes are {mm:.4g} mm apart (centre to centre; a face's are "
                                   f"{lo:g}-{hi:g} mm){hint}")
        up_angle, fwd_angle = _angle_deg(frame.up, np.array([0.0, 0.0, 1.0])), _angle_deg(frame.forward,
                                                                                        np.array([0.0, -1.0, 0.0]))
        report.update(up_angle_deg=up_angle, forward_angle_deg=fwd_angle)
        if not check_axes:
            report["skipped"]["axes"] = "not asked for (the points' frame is not the head frame)"
        elif max(up_angle, fwd_angle) > MAX_AXIS_ANGLE_DEG:
            said = ""
            if file_to_head is not None:
                L = np.asarray(file_to_head, float)[:3, :3]
                L = L / np.cbrt(abs(np.linalg.det(L)))
                inv = np.linalg.inv(L)
                said = (f"; in the file's axes the landmarks say up is {_axis_name(inv @ frame.up)} and forward "
                        f"{_axis_name(inv @ frame.forward)}")
            raise MimeticError(f"{source}: the axes contradict the landmarks: their face's up (mouth to eyes) is "
                               f"{up_angle:.0f} deg from the mesh's up and its forward (toward the nose) "
                               f"{fwd_angle:.0f} deg from the mesh's forward (the face points "
                               f"{_direction_word(frame)}){said} — give the scan's up and forward axes")
    if mesh is not None:
        _, dist, _ = closest_points(mesh.vertices, mesh.faces, X, bvh=bvh)
        off = {k: float(e * 1000.0) for k, e in zip(names, dist)}
        report["off_surface_mm"] = off
        far = [f"'{k}' ({e:.1f} mm)" for k, e in off.items() if e > max_off_surface_mm]
        if far:
            raise MimeticError(f"{source}: landmark{'s' if len(far) > 1 else ''} off the mesh '{mesh.name}': "
                               f"{', '.join(far)} from its surface (allowed {max_off_surface_mm:g} mm) — picked on "
                               f"another mesh, or in other coordinates or units?")
    return report


def _direction_word(frame):
    """Where the face looks, in words of the head frame (for messages)."""
    words = {"+x": "to its left (+X)", "-x": "to its right (-X)", "+y": "backward (+Y)", "-y": "forward (-Y)",
             "+z": "up (+Z)", "-z": "down (-Z)"}
    return words[_axis_name(frame.forward)]


def midline_plane(points: Mapping[str, npt.ArrayLike],
                  default_normal: npt.ArrayLike = (1.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """The face's mirror plane from its landmarks: (a point on it (3,), unit normal (3,) toward the subject's left).

    points: name -> (3,), any units. The normal is the mean direction from _R to _L over the complete pairs (or
    `default_normal` without one: the head frame's +X); the plane passes through the mean of the pairs' midpoints
    and the midline landmarks (or the mean of all points when there are none of either).
    """
    P = {k: np.asarray(v, float) for k, v in points.items()}
    dirs, on = [], []
    for k, p in P.items():
        other = mirror_name(k)
        if k.endswith("_L") and other in P:
            v = p - P[other]
            if np.linalg.norm(v) > 0:
                dirs.append(v / np.linalg.norm(v))
            on.append(0.5 * (p + P[other]))
        elif k in DEFINITIONS and not DEFINITIONS[k].mirror:
            on.append(p)
    n = np.mean(dirs, axis=0) if dirs else np.asarray(default_normal, float)
    if np.linalg.norm(n) == 0:
        n = np.asarray(default_normal, float)
    n = n / np.linalg.norm(n)
    if on:
        c = np.mean(on, axis=0)
    elif P:
        c = np.mean(list(P.values()), axis=0)
    else:
        c = np.zeros(3)
    return c, n


def reflect(points: npt.ArrayLike, plane: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """points (n, 3) or (3,) reflected across plane = (point (3,), unit normal (3,)); same shape and units."""
    c, n = (np.asarray(a, float) for a in plane)
    p = np.asarray(points, float)
    return p - 2.0 * ((p - c) @ n)[..., None] * n
