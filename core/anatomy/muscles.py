"""Facial muscles (paper §4.2, §5.1): fibres of piecewise-linear control polygons with an ellipsoid per segment.

A linear fibre contracts toward its origin on the bone; a sphincter contracts toward a central axis and protrudes
along it (lips can be tucked in), with a protrusion gradient across its fibres; fibres straighten under tension;
contracted ellipsoids bulge at constant volume; merged muscles are resolved by weighted averages and connection
springs. All arrays are metres; rest geometry lives in the reference skull frame until `fit_to_head` places it in a
head's frame.

The default set (core/data/muscles.toml) has the twelve lower-face muscles: zygomaticus major, levator labii
superioris, buccinator, depressor anguli oris, depressor labii inferioris (left and right) and the orbicularis oris
as two sphincters, upper and lower lip.

pose_muscles poses a set once; MusclePlan lays a set out flat and poses it for parameter set after parameter set at
a small fixed cost (speech drives the face with new parameters every frame), with the same results.
"""

import os
import tomllib
from collections import deque
from collections.abc import Container, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError

DEFAULT_MUSCLES = Path(__file__).parents[1] / "data" / "muscles.toml"
KINDS = ("linear", "sphincter")
BONES = ("cranium", "mandible")

# A lip tucks in (negative protrusion) at most this share of its max_protrusion: the teeth are right behind it. With
# the sphincters' 18 mm (forward: a rounded /uw/ needs it) a full tuck of 18 mm pushed five lip nodes of the Lee
# Perry-Smith scan into its teeth that the walls could not settle; 9 mm back is the tuck of before.
TUCK_SHARE = 0.5


@dataclass
class Muscle:
    """One muscle. fibres: list of (m_i, 3) float64 control polygons, metres (linear: point 0 is the origin on the
    bone; sphincter: fibres ordered inner to outer). width, thickness: ellipsoid semi-axes across the fibre, metres.
    depth: metres beneath the skin after fitting. max_contraction: fraction of length (linear) or of the distance to
    the axis (sphincter) lost at c = 1. Sphincters: axis_origin (3,), axis_direction (3,) unit toward the front,
    max_protrusion metres, protrusion_gradient (inner, outer) factors."""

    name: str
    kind: str
    fibres: list
    width: float
    thickness: float
    depth: float
    max_contraction: float
    origin_bone: str | None = None
    follows: str | None = None
    axis_origin: np.ndarray | None = None
    axis_direction: np.ndarray | None = None
    max_protrusion: float = 0.0
    protrusion_gradient: tuple = (1.0, 0.0)

    def protrusion_factors(self) -> np.ndarray:
        """(n_fibres,) protrusion share of each fibre: inner takes the full value, outer little, linear between."""
        n = len(self.fibres)
        inner, outer = self.protrusion_gradient
        return np.linspace(inner, outer, n) if n > 1 else np.array([inner])


@dataclass(frozen=True)
class Connection:
    """Two control points joined (muscle name, fibre index, point index). merge: averaged positions (paper §5.1)."""

    a: tuple
    b: tuple
    merge: bool = False
    stiffness: float = 1.0


@dataclass
class MuscleSet:
    muscles: list
    connections: list = field(default_factory=list)

    def by_name(self) -> dict[str, Muscle]:
        return {m.name: m for m in self.muscles}

    def parameter_names(self) -> list[str]:
        """Names of the animation parameters: each muscle's contraction, and `<sphincter>.protrusion`."""
        out = []
        for m in self.muscles:
            out.append(m.name)
            if m.kind == "sphincter":
                out.append(m.name + ".protrusion")
        return out


# --- the data file ------------------------------------------------------------------------------------------------

def _need(entry: Mapping[str, Any], key: str, where: str, kind: type = float, positive: bool = False,
          default: float | None = None) -> Any:
    if key not in entry:
        if default is not None:
            return default
        raise MimeticError(f"{where}: missing field '{key}'")
    v = entry[key]
    if kind is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise MimeticError(f"{where}: field '{key}' must be a number, got {v!r}")
        if positive and v <= 0:
            raise MimeticError(f"{where}: field '{key}' must be positive, got {v!r}")
        return float(v)
    if kind is str and not isinstance(v, str):
        raise MimeticError(f"{where}: field '{key}' must be text, got {v!r}")
    return v


def _vec(v, where, key):
    a = np.asarray(v, dtype=float) if isinstance(v, list) else None
    if a is None or a.shape != (3,) or not np.all(np.isfinite(a)):
        raise MimeticError(f"{where}: field '{key}' must be three numbers [x, y, z] (mm), got {v!r}")
    return a


def _mirror_name(name):
    if name.endswith("_L"):
        return name[:-2] + "_R"
    raise MimeticError(f"muscle '{name}': mirror = true needs a name ending in _L")


def load_muscle_set(path: str | os.PathLike[str] | None = None) -> MuscleSet:
    """Read and validate a muscle data file (TOML, millimetres, skull frame). Errors name the file, the muscle and
    the field. Returns a MuscleSet in metres, with mirrored twins generated."""
    path = Path(path) if path is not None else DEFAULT_MUSCLES
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MimeticError(f"{path}: muscle file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise MimeticError(f"{path}: not a valid TOML muscle file ({e})") from None
    entries = data.get("muscle")
    if not isinstance(entries, list) or not entries:
        raise MimeticError(f"{path}: no [[muscle]] entries")
    muscles, mirrored = [], set()
    for i, e in enumerate(entries):
        name = e.get("name")
        if not isinstance(name, str) or not name:
            raise MimeticError(f"{path}: muscle #{i + 1} has no name")
        where = f"{path.name}: muscle '{name}'"
        kind = _need(e, "kind", where, str)
        if kind not in KINDS:
            raise MimeticError(f"{where}: field 'kind' must be one of {', '.join(KINDS)}, got {kind!r}")
        fibres_raw = e.get("fibres")
        if not isinstance(fibres_raw, list) or not fibres_raw:
            raise MimeticError(f"{where}: field 'fibres' must be a list of control polygons")
        fibres = []
        for j, f in enumerate(fibres_raw):
            pts = np.asarray(f, dtype=float) if isinstance(f, list) else None
            if pts is None or pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2 or not np.isfinite(pts).all():
                raise MimeticError(f"{where}: fibre {j} must be a list of at least two [x, y, z] points (mm)")
            if np.any(np.linalg.norm(np.diff(pts, axis=0), axis=1) < 1e-3):
                raise MimeticError(f"{where}: fibre {j} has two coincident control points")
            fibres.append(pts * 1e-3)
        m = Muscle(name=name, kind=kind, fibres=fibres,
                   width=_need(e, "width_mm", where, positive=True) * 1e-3,
                   thickness=_need(e, "thickness_mm", where, positive=True) * 1e-3,
                   depth=_need(e, "depth_mm", where, positive=True) * 1e-3,
                   max_contraction=_need(e, "max_contraction", where, positive=True),
                   follows=e.get("follows"))
        if not m.max_contraction < 1.0:
            raise MimeticError(f"{where}: field 'max_contraction' must be below 1, got {m.max_contraction}")
        if m.follows not in (None, "mandible"):
            raise MimeticError(f"{where}: field 'follows' must be \"mandible\" if given, got {m.follows!r}")
        if kind == "linear":
            m.origin_bone = _need(e, "origin_bone", where, str)
            if m.origin_bone not in BONES:
                raise MimeticError(f"{where}: field 'origin_bone' must be one of {', '.join(BONES)}")
        else:
            m.axis_origin = _vec(e.get("axis_origin"), where, "axis_origin") * 1e-3
            d = _vec(e.get("axis_direction"), where, "axis_direction")
            if np.linalg.norm(d) < 1e-9:
                raise MimeticError(f"{where}: field 'axis_direction' must not be zero")
            m.axis_direction = d / np.linalg.norm(d)
            m.max_protrusion = _need(e, "max_protrusion_mm", where, positive=True) * 1e-3
            g = e.get("protrusion_gradient", [1.0, 0.0])
            if not (isinstance(g, list) and len(g) == 2 and all(isinstance(x, (int, float)) for x in g)):
                raise MimeticError(f"{where}: field 'protrusion_gradient' must be [inner, outer]")
            m.protrusion_gradient = (float(g[0]), float(g[1]))
        muscles.append(m)
        if e.get("mirror", False):
            twin = replace(m, name=_mirror_name(name), fibres=[f * [-1.0, 1.0, 1.0] for f in fibres])
            muscles.append(twin)
            mirrored.add(name)
    names = [m.name for m in muscles]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise MimeticError(f"{path.name}: muscle names repeat: {', '.join(sorted(dup))}")
    byname = {m.name: m for m in muscles}
    connections = []
    for i, c in enumerate(data.get("connection", [])):
        where = f"{path.name}: connection #{i + 1}"
        a = _parse_ref(c.get("a"), byname, where, "a")
        b = _parse_ref(c.get("b"), byname, where, "b")
        k = _need(c, "stiffness", where, positive=True, default=1.0)
        conn = Connection(a, b, bool(c.get("merge", False)), k)
        connections.append(conn)
        if c.get("mirror", False):
            connections.append(Connection(_mirror_ref(a, byname), _mirror_ref(b, byname), conn.merge, k))
    return MuscleSet(muscles, connections)


def _parse_ref(text, byname, where, key):
    parts = text.split(":") if isinstance(text, str) else []
    if len(parts) != 3:
        raise MimeticError(f"{where}: field '{key}' must read muscle:fibre:point, got {text!r}")
    name, fi, pi = parts
    if name not in byname:
        raise MimeticError(f"{where}: field '{key}' names an unknown muscle '{name}'")
    try:
        fi, pi = int(fi), int(pi)
        fib = byname[name].fibres[fi]
        pi = range(len(fib))[pi]
    except (ValueError, IndexError):
        raise MimeticError(f"{where}: field '{key}': no fibre/point {text!r} in '{name}'") from None
    return (name, fi, pi)


def _mirror_ref(ref, byname):
    name, fi, pi = ref
    target = _mirror_name(name) if name.endswith("_L") else name
    p = byname[name].fibres[fi][pi] * [-1.0, 1.0, 1.0]
    fib = byname[target].fibres[fi]
    return (target, fi, int(np.argmin(np.linalg.norm(fib - p, axis=1))))


# --- one fibre's geometry -----------------------------------------------------------------------------------------

def arc_lengths(poly: np.ndarray) -> np.ndarray:
    """(m,) cumulative arc length along a polygon (m, 3), metres."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])


def point_at(poly: np.ndarray, s: npt.ArrayLike) -> np.ndarray:
    """Points (k, 3) at arc lengths s (k,) along poly (clamped to its ends)."""
    cum = arc_lengths(poly)
    s = np.clip(np.asarray(s, float), 0.0, cum[-1])
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(poly) - 2)
    t = (s - cum[i]) / np.maximum(cum[i + 1] - cum[i], 1e-30)
    return poly[i] + t[:, None] * (poly[i + 1] - poly[i])


def contract_linear(poly: np.ndarray, c: float, max_contraction: float) -> np.ndarray:
    """Contracted control polygon of a linear fibre (paper §5.1, Figure 5 top): every control point slides along the
    relaxed polygon toward the origin (point 0), keeping its share of the arc: s -> (1 - max_contraction·c)·s."""
    s = arc_lengths(poly)
    return point_at(poly, (1.0 - max_contraction * np.clip(c, 0.0, 1.0)) * s)


def _rotation_between(u, v):
    """(3, 3) minimal rotation taking unit u to unit v (Rodrigues)."""
    w = np.cross(u, v)
    s, cth = np.linalg.norm(w), float(u @ v)
    if s < 1e-12:
        if cth > 0:
            return np.eye(3)
        a = np.cross(u, [1.0, 0, 0]) if abs(u[0]) < 0.9 else np.cross(u, [0, 1.0, 0])
        a /= np.linalg.norm(a)
        return 2 * np.outer(a, a) - np.eye(3)
    k = w / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - cth) * K @ K


def straighten(shape: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The fibre between new end points a and b (paper §5.1, straightening).

    shape (m, 3) is the fibre's own polygon (its relaxed or contracted form). Up to its own chord length the shape
    is carried along rigidly (rotation and uniform scale onto a-b); once the end points are as far apart as the
    polygon is long it lies straight on a-b; in between the two are blended linearly by the chord length."""
    L = arc_lengths(shape)[-1]
    chord0 = shape[-1] - shape[0]
    d0 = np.linalg.norm(chord0)
    ab = b - a
    d = np.linalg.norm(ab)
    if d < 1e-12:
        return np.repeat(a[None], len(shape), axis=0)
    R = _rotation_between(chord0 / d0, ab / d)
    carried = a + (shape - shape[0]) @ R.T * (d / d0)
    straight = a + np.outer(arc_lengths(shape) / L, ab)
    if d <= d0:
        return carried
    alpha = min((d - d0) / max(L - d0, 1e-12), 1.0)
    return (1 - alpha) * carried + alpha * straight


def contract_sphincter(poly: np.ndarray, c: float, protrusion: float, muscle: Muscle,
                       fibre_factor: float) -> np.ndarray:
    """Contracted sphincter fibre (paper §5.1, central axis): the part of each point orthogonal to the axis shrinks
    by max_contraction·c; the point moves along the axis by protrusion·max_protrusion·fibre_factor (protrusion in
    [-1, 1]: negative tucks the lips in, by at most TUCK_SHARE of max_protrusion)."""
    # Every sphincter has its axis (load_muscle_set sets both, fit_to_head carries them).
    o, u = cast(np.ndarray, muscle.axis_origin), cast(np.ndarray, muscle.axis_direction)
    rel = poly - o
    along = rel @ u
    radial = rel - along[:, None] * u
    shrink = 1.0 - muscle.max_contraction * np.clip(c, 0.0, 1.0)
    shift = _travel(np.clip(protrusion, -1.0, 1.0)) * muscle.max_protrusion * fibre_factor
    return o + (along + shift)[:, None] * u + shrink * radial


def _travel(protrusion):
    """The share of max_protrusion a protrusion in [-1, 1] moves along the axis: itself forward, TUCK_SHARE of it
    back."""
    return np.where(protrusion < 0.0, TUCK_SHARE * protrusion, protrusion)


def segment_ellipsoids(rest: np.ndarray, current: np.ndarray, width: float,
                       thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """Ellipsoids along a fibre's segments (paper §5.1): centres (m-1, 3), semi-axes (m-1, 3) = (half length, width,
    thickness), metres. Bulging: a segment shortened from l to l' thickens by sqrt(l / l') in both cross axes, so
    its volume (4/3)π·a·b·c stays exactly that of the relaxed segment."""
    l0 = np.linalg.norm(np.diff(rest, axis=0), axis=1)
    l1 = np.maximum(np.linalg.norm(np.diff(current, axis=0), axis=1), 1e-9)
    g = np.sqrt(l0 / l1)
    radii = np.stack([0.5 * l1, width * g, thickness * g], axis=1)
    return 0.5 * (current[1:] + current[:-1]), radii


# --- a posed set --------------------------------------------------------------------------------------------------

def connection_diameter(connections: Iterable[Connection]) -> int:
    """Largest number of hops between two control points of the connection graph (paper §5.1: the iteration count)."""
    adj = {}
    for c in connections:
        adj.setdefault(c.a, set()).add(c.b)
        adj.setdefault(c.b, set()).add(c.a)
    best = 0
    for start in adj:
        dist = {start: 0}
        q = deque([start])
        while q:
            x = q.popleft()
            for y in adj[x]:
                if y not in dist:
                    dist[y] = dist[x] + 1
                    q.append(y)
        best = max(best, max(dist.values()))
    return best


def relax_connections(points: Mapping[tuple, np.ndarray], connections: Iterable[Connection],
                      rest: Mapping[int, float], pinned: Container[tuple], iterations: int, step: float = 1.0,
                      mobility: Mapping[tuple, float] | None = None) -> dict[tuple, np.ndarray]:
    """Distribute the distortion of connection springs (paper §5.1): each iteration computes every spring's
    correction toward its rest length from the same positions (Jacobi), shares it between the two ends by their
    mobility, and moves each point by the mean of its corrections. Simultaneous updates keep mirror-symmetric
    inputs mirror-symmetric, whatever the order of the connections.

    points: dict key -> (3,) (a modified copy is returned); rest: dict connection index -> rest length (metres);
    pinned: set of keys that do not move; mobility: optional dict key -> relative ease of moving (default 1)."""
    p = {k: v.copy() for k, v in points.items()}
    for _ in range(iterations):
        moves = {}
        for i, c in enumerate(connections):
            d = p[c.b] - p[c.a]
            L = np.linalg.norm(d)
            if L < 1e-15:
                continue
            fa, fb = c.a not in pinned, c.b not in pinned
            if not (fa or fb):
                continue
            ma = (1.0 if mobility is None else mobility.get(c.a, 1.0)) if fa else 0.0
            mb = (1.0 if mobility is None else mobility.get(c.b, 1.0)) if fb else 0.0
            corr = step * c.stiffness / (1.0 + c.stiffness) * 2.0 * (L - rest[i]) * d / L
            if fa:
                moves.setdefault(c.a, []).append(ma / (ma + mb) * corr)
            if fb:
                moves.setdefault(c.b, []).append(-mb / (ma + mb) * corr)
        for k, m in moves.items():
            p[k] = p[k] + np.mean(m, axis=0)
    return p


@dataclass
class PosedMuscles:
    """Control polygons after contraction and constraint resolution: name -> list of (m_i, 3) arrays, metres."""

    fibres: dict
    ellipsoids: dict  # name -> list of (centres (m-1, 3), radii (m-1, 3))


def pose_muscles(mset: MuscleSet, params: Mapping[str, float], rest: Mapping[str, Sequence[np.ndarray]] | None = None,
                 mandible: npt.ArrayLike | None = None) -> PosedMuscles:
    """Contract every muscle for params (name -> c in [0, 1]; '<sphincter>.protrusion' -> [-1, 1]) and resolve the
    merged regions. rest: optional name -> list of fibres to use instead of the set's (e.g. fitted ones).
    mandible: optional (4, 4) transform applied first to muscles that follow the mandible. Returns PosedMuscles.

    The steps, per fibre (paper §5.1): contract_linear or contract_sphincter; merged points take the weighted
    average of their individually contracted positions, the more active muscle weighing more (a floor of 0.1 keeps
    two relaxed muscles at the plain average); the connection springs are relaxed as relax_connections does, a
    relaxed muscle giving way to an active one (mobility 1 / (0.1 + activation)), linear origins pinned, for
    connection_diameter iterations; a linear fibre with a connection point is straightened between its end points
    and a sphincter spreads a moved point's displacement to its neighbours. MusclePlan does it for the whole set at
    once; build one to pose the same set repeatedly."""
    plan = MusclePlan(mset, rest)
    frame = plan.frame(mandible)
    return plan.unpack(plan.pose(params, frame), frame)


# --- the whole set at once ----------------------------------------------------------------------------------------

_YZX, _ZXY = np.array([1, 2, 0]), np.array([2, 0, 1])
# k @ _SKEW, reshaped to (3, 3), is the cross-product matrix of k (k × x = K x).
_SKEW = np.zeros((3, 9))
_SKEW[2, 1], _SKEW[1, 2], _SKEW[2, 3], _SKEW[0, 5], _SKEW[1, 6], _SKEW[0, 7] = -1.0, 1.0, 1.0, -1.0, -1.0, 1.0


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k, 3) row-wise cross products of a and b (k, 3); np.cross costs more to set up than this on small arrays."""
    return a.take(_YZX, 1) * b.take(_ZXY, 1) - a.take(_ZXY, 1) * b.take(_YZX, 1)


def skew_matrices(k: np.ndarray) -> np.ndarray:
    """(n, 3, 3) cross-product matrices of the rows of k (n, 3)."""
    return (k @ _SKEW).reshape(-1, 3, 3)


def rotations_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(k, 3, 3) minimal rotations taking unit rows u (k, 3) to unit rows v (k, 3): `_rotation_between` row by row."""
    w = cross_rows(u, v)
    s2 = np.einsum("ij,ij->i", w, w)
    cth = np.einsum("ij,ij->i", u, v)
    small = s2 < 1e-24
    R = rodrigues(w, s2, cth, np.where(small, 1.0, s2))
    if small.any():
        R[small] = np.eye(3)
        for i in np.nonzero(small & (cth <= 0))[0]:
            R[i] = _rotation_between(u[i], v[i])
    return R


def rodrigues(w: np.ndarray, s2: np.ndarray, cth: np.ndarray, s2_floor: np.ndarray) -> np.ndarray:
    """Rodrigues' I + sin·K + (1 - cos)·K² about k = w / |w| (sin = |w|), written with w itself as
    cos·I + [w]× + (1 - cos) / |w|²·w wᵀ (the same matrix; fewer operations). s2_floor: |w|² kept away from 0."""
    return (cth[:, None, None] * np.eye(3) + skew_matrices(w)
            + ((1 - cth) / s2_floor)[:, None, None] * (w[:, :, None] * w[:, None, :]))


@dataclass(frozen=True)
class MuscleFrame:
    """What every pose of a MusclePlan shares for one mandible transform: everything that depends on the rest
    pose and the jaw alone. base (n, 3): the rest control points with the mandible-borne ones moved by the jaw,
    metres; cumulative (n,) arc length of each point along its fibre; segment_length (s,); for each point heading a
    segment, step (n, 3) to the next point and span (n,) the arc length between (floored as point_at does); for the
    linear points their arc length and their fibre's (linear_cumulative, linear_length (n_lin,)) and linear_search
    (n_lin, m_max) their fibre's arc lengths padded with +inf; for the sphincter points their axis (origin,
    direction (n_sph, 3)), the point's distance along it (n_sph,) and its radial part (n_sph, 3); spring_rest (c,)
    the rest lengths of the connection springs, metres."""

    base: np.ndarray
    cumulative: np.ndarray
    segment_length: np.ndarray
    step: np.ndarray
    span: np.ndarray
    linear_cumulative: np.ndarray
    linear_length: np.ndarray
    linear_search: np.ndarray
    axis_origin: np.ndarray
    axis_direction: np.ndarray
    along: np.ndarray
    radial: np.ndarray
    spring_rest: np.ndarray


class MusclePlan:
    """A muscle set laid out flat, to pose it for many parameter sets at a small fixed cost (speech asks for a new
    pose every frame). It computes what pose_muscles describes fibre by fibre (contract_linear, contract_sphincter,
    the merge averages, relax_connections, straighten, the sphincter spread; paper §5.1) as array operations over
    every control point at once.

    Control points are stacked muscle by muscle, fibre by fibre: fibre j of muscle i is fibre
    `muscle_fibre[i] + j`, whose point p is row `fibre_start[fibre] + p`; segment p of a fibre (points p, p+1) is
    segment `fibre_segment[fibre] + p`, headed by row `segment_start[segment]`. rest: optional name -> list of fibres
    to use instead of the set's (as pose_muscles). A plan and its frames are never modified once built, so threads
    may share them."""

    def __init__(self, mset: MuscleSet, rest: Mapping[str, Sequence[np.ndarray]] | None = None) -> None:
        self.muscles = list(mset.muscles)
        self.names = [m.name for m in self.muscles]
        rest = rest or {m.name: m.fibres for m in self.muscles}
        fibres, fibre_muscle = [], []
        self.muscle_fibre = np.zeros(len(self.muscles) + 1, int)
        for i, m in enumerate(self.muscles):
            own = [np.asarray(f, float) for f in rest[m.name]]
            if len(own) != len(m.fibres):
                raise MimeticError(f"muscle '{m.name}': {len(own)} rest fibres given for its {len(m.fibres)}")
            fibres += own
            fibre_muscle += [i] * len(own)
            self.muscle_fibre[i + 1] = len(fibres)
        n_fibres = len(fibres)
        self.fibre_length = np.array([len(f) for f in fibres], int)
        self.fibre_start = np.cumsum(self.fibre_length) - self.fibre_length
        self.fibre_segment = self.fibre_start - np.arange(n_fibres)
        self.fibre_muscle = np.array(fibre_muscle, int)
        self.points = np.concatenate(fibres) if fibres else np.zeros((0, 3))
        self.n_points = len(self.points)
        self.point_fibre = np.repeat(np.arange(n_fibres), self.fibre_length)
        self.point_muscle = self.fibre_muscle[self.point_fibre]
        local = np.arange(self.n_points) - self.fibre_start[self.point_fibre]
        self.segment_start = np.nonzero(local < self.fibre_length[self.point_fibre] - 1)[0]
        # Arc lengths are summed fibre by fibre along the rows of a padded (fibres, m_max) table, as arc_lengths does.
        self._m_max = int(self.fibre_length.max()) if n_fibres else 1
        self._pad_point = self.point_fibre * self._m_max + local
        self._pad_segment = self._pad_point[self.segment_start] + 1
        # +inf past each fibre's end, so that a search along a fibre's row finds none of it.
        self._pad_beyond = np.where(np.arange(self._m_max)[None] < self.fibre_length[:, None], 0.0, np.inf)

        self.is_sphincter = np.array([m.kind == "sphincter" for m in self.muscles], bool)
        self.max_contraction = np.array([m.max_contraction for m in self.muscles], float)
        on_jaw = np.array([m.follows == "mandible" or m.origin_bone == "mandible" for m in self.muscles], bool)
        point_sph = self.is_sphincter[self.point_muscle]
        self._jaw_rows = np.nonzero(on_jaw[self.point_muscle])[0]
        # Linear points: the rows of their fibre, for the search along the relaxed polygon.
        self._lin_rows = np.nonzero(~point_sph)[0]
        self._lin_fibre = self.point_fibre[self._lin_rows]
        self._lin_first = self.fibre_start[self._lin_fibre]
        self._lin_last_segment = self.fibre_length[self._lin_fibre] - 2
        self._lin_last_row = self._lin_first + self._lin_last_segment + 1
        self._lin_muscle = self.point_muscle[self._lin_rows]
        # Sphincter points: their sphincter, protrusion share (by fibre, inner to outer) and maximum protrusion.
        self.sphincters = np.nonzero(self.is_sphincter)[0]
        self._sph_names = [self.names[i] + ".protrusion" for i in self.sphincters]
        self._sph_rows = np.nonzero(point_sph)[0]
        self._sph_muscle = self.point_muscle[self._sph_rows]
        self._sph_index = np.searchsorted(self.sphincters, self._sph_muscle)
        share = np.zeros(n_fibres)
        for i in self.sphincters:
            share[self.muscle_fibre[i]:self.muscle_fibre[i + 1]] = self.muscles[i].protrusion_factors()
        self._sph_share = share[self.point_fibre[self._sph_rows]]
        self._sph_max_protrusion = np.array([m.max_protrusion for m in self.muscles], float)[self._sph_muscle]
        axes = [(m.axis_origin, m.axis_direction) if m.kind == "sphincter" else (np.zeros(3), np.zeros(3))
                for m in self.muscles]
        self._axis_origin = np.array([o for o, _ in axes], float).reshape(-1, 3)
        self._axis_direction = np.array([u for _, u in axes], float).reshape(-1, 3)
        self._axis_on_jaw = np.nonzero(self.is_sphincter & np.array([m.follows == "mandible" for m in self.muscles],
                                                                     bool))[0]
        self._lay_out_connections(mset.connections)

    def row(self, ref: tuple[str, int, int]) -> int:
        """The point row of a (muscle name, fibre, point) reference."""
        name, fi, pi = ref
        i = self.names.index(name) if name in self.names else None
        if i is None or not 0 <= fi < self.muscle_fibre[i + 1] - self.muscle_fibre[i] \
                or not 0 <= pi < self.fibre_length[self.muscle_fibre[i] + fi]:
            raise MimeticError(f"connection point {name}:{fi}:{pi}: no such muscle, fibre or point in the set")
        return int(self.fibre_start[self.muscle_fibre[i] + fi] + pi)

    def _lay_out_connections(self, connections):
        self.connections = list(connections)
        keys = list(dict.fromkeys(k for c in self.connections for k in (c.a, c.b)))
        slot = {k: i for i, k in enumerate(keys)}
        self._key_rows = np.array([self.row(k) for k in keys], int)
        self._key_muscle = self.point_muscle[self._key_rows]
        ia = np.array([slot[c.a] for c in self.connections], int)
        ib = np.array([slot[c.b] for c in self.connections], int)
        self._conn_a_rows, self._conn_b_rows = self._key_rows[ia], self._key_rows[ib]
        self._conn_merge = np.array([c.merge for c in self.connections], bool)
        merges = np.array([j for j, c in enumerate(self.connections) if c.merge], int)
        self._merge_a, self._merge_b = ia[merges], ib[merges]
        self._merge_a_muscle, self._merge_b_muscle = self._key_muscle[self._merge_a], self._key_muscle[self._merge_b]
        # Merges are applied one after another; when no point takes part in two of them they are independent.
        ends = np.concatenate([self._merge_a, self._merge_b])
        self._merge_together = len(np.unique(ends)) == len(ends)
        # Springs: linear origins are pinned to the bone; a spring with both ends pinned, or both at one point, never
        # moves anything.
        pinned = np.array([not self.is_sphincter[self.names.index(k[0])] and k[2] == 0 for k in keys], bool)
        live = np.array([j for j in range(len(self.connections))
                         if ia[j] != ib[j] and not (pinned[ia[j]] and pinned[ib[j]])], int)
        self._spring = live
        self._spring_a, self._spring_b = ia[live], ib[live]
        self._free_a = (~pinned[self._spring_a]).astype(float)
        self._free_b = (~pinned[self._spring_b]).astype(float)
        k = np.array([self.connections[j].stiffness for j in live], float)
        self._spring_gain = 1.0 * k / (1.0 + k) * 2.0        # relax_connections: step · k / (1 + k) · 2, step 1
        # (points, springs) incidence of the a and b ends; a point moves by the mean over its free ends.
        cols = np.arange(len(live))
        self._inc_a = np.zeros((len(keys), len(live)))
        self._inc_b = np.zeros((len(keys), len(live)))
        self._inc_a[self._spring_a, cols] = 1.0
        self._inc_b[self._spring_b, cols] = 1.0
        self._free_incidence = self._inc_a * self._free_a + self._inc_b * self._free_b
        self._iterations = max(1, connection_diameter(self.connections)) if self.connections else 0

        # Linear fibres holding a connection point are straightened between their end points, taken from the
        # stacked array [posed points; resolved connection points]. They are padded to one length by repeating
        # their last point (a zero-length segment adds nothing to an arc length).
        by_row = {int(r): i for i, r in enumerate(self._key_rows)}
        touched = np.array(sorted({int(self.point_fibre[r]) for r in self._key_rows
                                   if not self.is_sphincter[self.point_muscle[r]]}), int)
        first = self.fibre_start[touched]
        last = first + self.fibre_length[touched] - 1
        self._str_a = np.array([self.n_points + by_row[r] if r in by_row else r for r in first], int)
        self._str_b = np.array([self.n_points + by_row[r] if r in by_row else r for r in last], int)
        m_str = int(self.fibre_length[touched].max()) if len(touched) else 1
        pad = np.minimum(first[:, None] + np.arange(m_str)[None], last[:, None])
        self._str_pad = pad.ravel()
        self._str_shape = (len(touched), m_str, 3)
        valid = (first[:, None] + np.arange(m_str)[None] <= last[:, None]).ravel()
        self._str_valid = None if valid.all() else np.nonzero(valid)[0]
        self._str_rows = self._str_pad if self._str_valid is None else self._str_pad[self._str_valid]

        # Sphincter spread (paper §5.1, merged regions): a moved connection point pulls its fibre's neighbours
        # within three points, and halved the same places on the sphincter's other fibres; a point moves by the
        # weighted sum of the pulls, divided by the total weight where that exceeds 1. The weights are structural.
        spread_keys = [i for i, r in enumerate(self._key_rows) if self.is_sphincter[self.point_muscle[r]]]
        rows, weight = {}, {}
        for col, i in enumerate(spread_keys):
            r = int(self._key_rows[i])
            mi, fi = int(self.point_muscle[r]), int(self.point_fibre[r])
            pi = r - int(self.fibre_start[fi])
            for fj in range(self.muscle_fibre[mi], self.muscle_fibre[mi + 1]):
                share = 1.0 if fj == fi else 0.5
                for p in range(int(self.fibre_length[fj])):
                    w = share * max(0.0, 1.0 - abs(p - pi) / 3.0)
                    if w > 0:
                        ri = rows.setdefault(int(self.fibre_start[fj]) + p, len(rows))
                        weight[ri, col] = weight.get((ri, col), 0.0) + w
        W = np.zeros((len(rows), len(spread_keys)))
        for (ri, col), w in weight.items():
            W[ri, col] = w
        self._spread_keys = np.array(spread_keys, int)
        self._spread_key_rows = self._key_rows[self._spread_keys]
        self._spread_rows = np.array(list(rows), int)
        self._spread_weight = W
        self._spread_norm = np.maximum(W.sum(axis=1), 1.0)[:, None]

    # -- per jaw transform -----------------------------------------------------------------------------------------

    def frame(self, mandible: npt.ArrayLike | None = None) -> MuscleFrame:
        """The MuscleFrame for an optional (4, 4) head-frame mandible transform."""
        X, o, u = self.points, self._axis_origin, self._axis_direction
        if mandible is not None:
            T = np.asarray(mandible, float)
            R, t = T[:3, :3].T, T[:3, 3]
            X, o, u = X.copy(), o.copy(), u.copy()
            X[self._jaw_rows] = X.take(self._jaw_rows, 0) @ R + t
            j = self._axis_on_jaw
            o[j] = o.take(j, 0) @ R + t
            u[j] = u.take(j, 0) @ R
        s = self.segment_start
        d = X.take(s + 1, 0) - X.take(s, 0)
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        table = np.zeros(self._pad_beyond.size)
        table[self._pad_segment] = length
        table = np.cumsum(table.reshape(self._pad_beyond.shape), axis=1)
        cum = table.ravel().take(self._pad_point)
        step = np.zeros_like(X)
        step[s] = d
        span = np.ones(len(X))
        span[s] = np.maximum(cum.take(s + 1) - cum.take(s), 1e-30)
        o, u = o.take(self._sph_muscle, 0), u.take(self._sph_muscle, 0)
        rel = X.take(self._sph_rows, 0) - o
        along = np.einsum("ij,ij->i", rel, u)
        d = X.take(self._conn_b_rows, 0) - X.take(self._conn_a_rows, 0)
        rest_length = np.where(self._conn_merge, 0.0, np.sqrt(np.einsum("ij,ij->i", d, d)))
        return MuscleFrame(X, cum, length, step, span, cum.take(self._lin_rows), cum.take(self._lin_last_row),
                           (table + self._pad_beyond).take(self._lin_fibre, 0), o, u, along,
                           rel - along[:, None] * u, rest_length.take(self._spring))

    # -- per parameter set -----------------------------------------------------------------------------------------

    def values(self, params: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """(contractions (n_muscles,), protrusions (n_sphincters,)) read from params, missing ones 0."""
        return (np.array([float(params.get(n, 0.0)) for n in self.names], float),
                np.array([float(params.get(n, 0.0)) for n in self._sph_names], float))

    def pose(self, params: Mapping[str, float], frame: MuscleFrame) -> np.ndarray:
        """(n_points, 3) posed control points, metres, for params (as pose_muscles) on a frame of this plan."""
        return self.pose_values(*self.values(params), frame)

    def pose_values(self, c: npt.ArrayLike, pr: npt.ArrayLike, frame: MuscleFrame) -> np.ndarray:
        """(n_points, 3) posed control points for contractions c (n_muscles,) and protrusions pr (n_sphincters,).
        Given c (b, n_muscles) and pr (b, n_sphincters): b poses at once, (b, n_points, 3), each computed exactly
        as it would be alone (for what costs most here, the number of array operations, b = 2 costs little more
        than b = 1)."""
        c, pr = np.asarray(c, float), np.asarray(pr, float)
        if c.ndim == 1:
            return self.pose_values(c[None], pr[None], frame)[0]
        activation = np.abs(c)
        activation[:, self.sphincters] = np.maximum(activation[:, self.sphincters], np.abs(pr))
        keep = 1.0 - self.max_contraction * np.minimum(np.maximum(c, 0.0), 1.0)
        Q = np.empty((len(c),) + frame.base.shape)
        # Linear fibres (contract_linear): point p slides back along the relaxed polygon to arc length keep·s_p.
        s = np.minimum(np.maximum(keep.take(self._lin_muscle, 1) * frame.linear_cumulative, 0.0),
                       frame.linear_length)
        # The segment holding arc length s: searchsorted(side="right") - 1 along the point's own fibre.
        i = np.count_nonzero(frame.linear_search <= s[..., None], axis=-1) - 1
        g = self._lin_first + np.minimum(np.maximum(i, 0), self._lin_last_segment)
        t = (s - frame.cumulative.take(g)) / frame.span.take(g)
        Q[:, self._lin_rows] = frame.base.take(g, 0) + t[..., None] * frame.step.take(g, 0)
        # Sphincters (contract_sphincter): the radial part shrinks, the point moves along the axis.
        shift = _travel(np.minimum(np.maximum(pr, -1.0), 1.0)).take(self._sph_index, 1) * self._sph_max_protrusion \
            * self._sph_share
        Q[:, self._sph_rows] = (frame.axis_origin + (frame.along + shift)[..., None] * frame.axis_direction
                                + keep.take(self._sph_muscle, 1)[..., None] * frame.radial)
        if self.connections:
            self._resolve_connections(Q, activation, frame)
        return Q

    def _resolve_connections(self, Q, activation, frame):
        """Merges, springs, sphincter spread and straightening (pose_muscles) on poses Q (b, n_points, 3), in place.
        Sums over springs and spread pulls are einsum's, whose order is fixed, so equal poses stay bit-equal in
        any batch (the drive tells moved muscles by exact comparison)."""
        P = Q.take(self._key_rows, 1)
        # Merge: the weighted average of the individually contracted positions.
        wa = 0.1 + activation.take(self._merge_a_muscle, 1)
        wb = 0.1 + activation.take(self._merge_b_muscle, 1)
        if self._merge_together:
            avg = (wa[..., None] * P.take(self._merge_a, 1) + wb[..., None] * P.take(self._merge_b, 1)) \
                / (wa + wb)[..., None]
            P[:, self._merge_a] = avg
            P[:, self._merge_b] = avg
        else:
            for j, (a, b) in enumerate(zip(self._merge_a, self._merge_b)):
                x, y = wa[:, j, None], wb[:, j, None]
                P[:, a] = P[:, b] = (x * P[:, a] + y * P[:, b]) / (x + y)
        # Springs (relax_connections, Jacobi): corrections shared by mobility, each point moved by their mean.
        mobility = 1.0 / (0.1 + activation.take(self._key_muscle, 1))
        ma = mobility.take(self._spring_a, 1) * self._free_a
        mb = mobility.take(self._spring_b, 1) * self._free_b
        share = self._inc_a * (ma / (ma + mb))[:, None] - self._inc_b * (mb / (ma + mb))[:, None]
        rest, gain = frame.spring_rest, self._spring_gain
        for _ in range(self._iterations):
            d = P.take(self._spring_b, 1) - P.take(self._spring_a, 1)
            L = np.sqrt(np.einsum("bij,bij->bi", d, d))
            ok = L >= 1e-15
            corr = (gain * (L - rest) * ok)[..., None] * d / np.where(ok, L, 1.0)[..., None]
            count = ok @ self._free_incidence.T                   # small integers: exact in any order
            P += np.einsum("bkc,bcx->bkx", share, corr) / np.maximum(count, 1.0)[..., None]
        if len(self._spread_rows):
            moved = P.take(self._spread_keys, 1) - Q.take(self._spread_key_rows, 1)
            rows = self._spread_rows
            Q[:, rows] = Q.take(rows, 1) + np.einsum("rk,bkx->brx", self._spread_weight, moved) / self._spread_norm
        if len(self._str_a):
            b = len(Q)
            n, m, _ = self._str_shape
            ends = np.concatenate([Q, P], axis=1)
            out = self._straighten(Q.take(self._str_pad, 1).reshape(b * n, m, 3),
                                   ends.take(self._str_a, 1).reshape(b * n, 3),
                                   ends.take(self._str_b, 1).reshape(b * n, 3)).reshape(b, n * m, 3)
            Q[:, self._str_rows] = out if self._str_valid is None else out[:, self._str_valid]

    @staticmethod
    def _straighten(S, a, b):
        """straighten() for fibres S (f, m, 3) (padded by repeating their last point) onto end points a, b (f, 3)."""
        seg = S[:, 1:] - S[:, :-1]
        cum = np.zeros(S.shape[:2])
        np.cumsum(np.sqrt(np.einsum("fmi,fmi->fm", seg, seg)), axis=1, out=cum[:, 1:])
        L = cum[:, -1]
        chord0 = S[:, -1] - S[:, 0]
        ab = b - a
        both = np.stack([chord0, ab])
        d0, d = np.sqrt(np.einsum("kfi,kfi->kf", both, both))
        degenerate = d < 1e-12
        R = rotations_between(chord0 / d0[:, None], ab / np.where(degenerate, 1.0, d)[:, None])
        carried = a[:, None] + np.einsum("fij,fmj->fmi", R, S - S[:, :1]) * (d / d0)[:, None, None]
        straight = a[:, None] + (cum / L[:, None])[:, :, None] * ab[:, None]
        alpha = np.minimum((d - d0) / np.maximum(L - d0, 1e-12), 1.0)[:, None, None]
        out = np.where((d <= d0)[:, None, None], carried, (1 - alpha) * carried + alpha * straight)
        if degenerate.any():
            out[degenerate] = a[degenerate][:, None]
        return out

    def unpack(self, Q: np.ndarray, frame: MuscleFrame) -> PosedMuscles:
        """PosedMuscles of posed points Q (n_points, 3) on frame: the fibres and their segment ellipsoids."""
        s = self.segment_start
        d = Q[s + 1] - Q[s]
        l1 = np.maximum(np.sqrt(np.einsum("ij,ij->i", d, d)), 1e-9)
        g = np.sqrt(frame.segment_length / l1)
        seg_muscle = self.point_muscle[s]
        width = np.array([m.width for m in self.muscles], float)[seg_muscle]
        thickness = np.array([m.thickness for m in self.muscles], float)[seg_muscle]
        radii = np.stack([0.5 * l1, width * g, thickness * g], axis=1)
        centres = 0.5 * (Q[s + 1] + Q[s])
        fibres, ellipsoids = {}, {}
        for i, m in enumerate(self.muscles):
            fs, ell = [], []
            for fi in range(self.muscle_fibre[i], self.muscle_fibre[i + 1]):
                a, n, j = int(self.fibre_start[fi]), int(self.fibre_length[fi]), int(self.fibre_segment[fi])
                fs.append(Q[a:a + n].copy())
                ell.append((centres[j:j + n - 1].copy(), radii[j:j + n - 1].copy()))
            fibres[m.name], ellipsoids[m.name] = fs, ell
        return PosedMuscles(fibres, ellipsoids)


def nearest_fibre(fibres: Iterable[np.ndarray], point: np.ndarray) -> int:
    """Index of the fibre (each (k, 3) control points, metres) whose control polygon passes closest to `point`
    (3,), same frame."""
    best, best_d = 0, np.inf
    for j, f in enumerate(fibres):
        a, b = f[:-1], f[1:]
        ab = b - a
        t = np.clip(np.sum((point - a) * ab, 1) / np.maximum(np.sum(ab * ab, 1), 1e-30), 0, 1)
        d = np.linalg.norm(a + t[:, None] * ab - point, axis=1).min()
        if d < best_d:
            best, best_d = j, d
    return best
