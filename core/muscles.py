"""Facial muscles (paper §4.2, §5.1): fibres of piecewise-linear control polygons with an ellipsoid per segment.

A linear fibre contracts toward its origin on the bone; a sphincter contracts toward a central axis and protrudes
along it (lips can be tucked in), with a protrusion gradient across its fibres; fibres straighten under tension;
contracted ellipsoids bulge at constant volume; merged muscles are resolved by weighted averages and connection
springs. All arrays are metres; rest geometry lives in the reference skull frame until `fit_to_head` places it in a
head's frame.

The default set (core/data/muscles.toml) has the twelve lower-face muscles: zygomaticus major, levator labii
superioris, buccinator, depressor anguli oris, depressor labii inferioris (left and right) and the orbicularis oris
as two sphincters, upper and lower lip.
"""

import tomllib
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import MimeticError

DEFAULT_MUSCLES = Path(__file__).parent / "data" / "muscles.toml"
KINDS = ("linear", "sphincter")
BONES = ("cranium", "mandible")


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

    def protrusion_factors(self):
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

    def by_name(self):
        return {m.name: m for m in self.muscles}

    def parameter_names(self):
        """Names of the animation parameters: each muscle's contraction, and `<sphincter>.protrusion`."""
        out = []
        for m in self.muscles:
            out.append(m.name)
            if m.kind == "sphincter":
                out.append(m.name + ".protrusion")
        return out


# --- the data file ------------------------------------------------------------------------------------------------

def _need(entry, key, where, kind=float, positive=False, default=None):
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


def load_muscle_set(path=None):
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

def arc_lengths(poly):
    """(m,) cumulative arc length along a polygon (m, 3), metres."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])


def point_at(poly, s):
    """Points (k, 3) at arc lengths s (k,) along poly (clamped to its ends)."""
    cum = arc_lengths(poly)
    s = np.clip(np.asarray(s, float), 0.0, cum[-1])
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(poly) - 2)
    t = (s - cum[i]) / np.maximum(cum[i + 1] - cum[i], 1e-30)
    return poly[i] + t[:, None] * (poly[i + 1] - poly[i])


def contract_linear(poly, c, max_contraction):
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


def straighten(shape, a, b):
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


def contract_sphincter(poly, c, protrusion, muscle, fibre_factor):
    """Contracted sphincter fibre (paper §5.1, central axis): the part of each point orthogonal to the axis shrinks
    by max_contraction·c; the point moves along the axis by protrusion·max_protrusion·fibre_factor (protrusion in
    [-1, 1]: negative tucks the lips in)."""
    o, u = muscle.axis_origin, muscle.axis_direction
    rel = poly - o
    along = rel @ u
    radial = rel - along[:, None] * u
    shrink = 1.0 - muscle.max_contraction * np.clip(c, 0.0, 1.0)
    shift = np.clip(protrusion, -1.0, 1.0) * muscle.max_protrusion * fibre_factor
    return o + (along + shift)[:, None] * u + shrink * radial


def segment_ellipsoids(rest, current, width, thickness):
    """Ellipsoids along a fibre's segments (paper §5.1): centres (m-1, 3), semi-axes (m-1, 3) = (half length, width,
    thickness), metres. Bulging: a segment shortened from l to l' thickens by sqrt(l / l') in both cross axes, so
    its volume (4/3)π·a·b·c stays exactly that of the relaxed segment."""
    l0 = np.linalg.norm(np.diff(rest, axis=0), axis=1)
    l1 = np.maximum(np.linalg.norm(np.diff(current, axis=0), axis=1), 1e-9)
    g = np.sqrt(l0 / l1)
    radii = np.stack([0.5 * l1, width * g, thickness * g], axis=1)
    return 0.5 * (current[1:] + current[:-1]), radii


# --- a posed set --------------------------------------------------------------------------------------------------

def connection_diameter(connections):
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


def relax_connections(points, connections, rest, pinned, iterations, step=1.0, mobility=None):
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


def pose_muscles(mset, params, rest=None, mandible=None):
    """Contract every muscle for params (name -> c in [0, 1]; '<sphincter>.protrusion' -> [-1, 1]) and resolve the
    merged regions. rest: optional name -> list of fibres to use instead of the set's (e.g. fitted ones).
    mandible: optional (4, 4) transform applied first to muscles that follow the mandible. Returns PosedMuscles."""
    byname = mset.by_name()
    rest = rest or {m.name: m.fibres for m in mset.muscles}
    base = {}
    for m in mset.muscles:
        fibres = rest[m.name]
        if mandible is not None and (m.follows == "mandible" or m.origin_bone == "mandible"):
            fibres = [f @ mandible[:3, :3].T + mandible[:3, 3] for f in fibres]
        base[m.name] = fibres
    posed = {}
    for m in mset.muscles:
        c = float(params.get(m.name, 0.0))
        if m.kind == "linear":
            posed[m.name] = [contract_linear(f, c, m.max_contraction) for f in base[m.name]]
        else:
            pr = float(params.get(m.name + ".protrusion", 0.0))
            ax_m = m
            if mandible is not None and m.follows == "mandible":
                ax_m = replace(m, axis_origin=mandible[:3, :3] @ m.axis_origin + mandible[:3, 3],
                               axis_direction=mandible[:3, :3] @ m.axis_direction)
            posed[m.name] = [contract_sphincter(f, c, pr, ax_m, g)
                             for f, g in zip(base[m.name], m.protrusion_factors())]
    if mset.connections:
        keys = {k for c in mset.connections for k in (c.a, c.b)}
        pts = {k: posed[k[0]][k[1]][k[2]].copy() for k in keys}
        # Merge: the merged point takes the weighted average of its individually contracted positions; the more
        # active muscle weighs more (a floor keeps two relaxed muscles at the plain average).
        for c in mset.connections:
            if c.merge:
                wa = 0.1 + _activation(byname[c.a[0]], params)
                wb = 0.1 + _activation(byname[c.b[0]], params)
                avg = (wa * pts[c.a] + wb * pts[c.b]) / (wa + wb)
                pts[c.a] = avg
                pts[c.b] = avg.copy()
        rest_len = {i: (0.0 if c.merge else float(np.linalg.norm(base[c.b[0]][c.b[1]][c.b[2]]
                                                                   - base[c.a[0]][c.a[1]][c.a[2]])))
                    for i, c in enumerate(mset.connections)}
        pinned = {k for k in keys if byname[k[0]].kind == "linear" and k[2] == 0}
        # A relaxed muscle gives way to an active one it is merged with: the correction is shared by mobility.
        mobility = {k: 1.0 / (0.1 + _activation(byname[k[0]], params)) for k in keys}
        pts = relax_connections(pts, mset.connections, rest_len, pinned,
                                iterations=max(1, connection_diameter(mset.connections)), mobility=mobility)
        _apply_connection_moves(mset, posed, base, pts)
    ell = {}
    for m in mset.muscles:
        ell[m.name] = [segment_ellipsoids(r, f, m.width, m.thickness) for r, f in zip(base[m.name], posed[m.name])]
    return PosedMuscles(posed, ell)


def _activation(m, params):
    a = abs(float(params.get(m.name, 0.0)))
    if m.kind == "sphincter":
        a = max(a, abs(float(params.get(m.name + ".protrusion", 0.0))))
    return a


def _apply_connection_moves(mset, posed, base, pts):
    """Write resolved connection points back: a linear fibre is re-shaped between its origin and the moved
    insertion (straightening); a sphincter spreads a moved point's displacement to its neighbours along the fibre
    and, halved, to the same place on its other fibres."""
    byname = mset.by_name()
    moved = {}
    for (name, fi, pi), p in pts.items():
        moved.setdefault(name, {}).setdefault(fi, {})[pi] = p
    for name, per_fibre in moved.items():
        m = byname[name]
        if m.kind == "linear":
            for fi, pmap in per_fibre.items():
                f = posed[name][fi]
                a = pmap.get(0, f[0])
                b = pmap.get(len(f) - 1, f[-1])
                posed[name][fi] = straighten(f, a, b)
        else:
            deltas = [np.zeros_like(f) for f in posed[name]]
            weight = [np.zeros(len(f)) for f in posed[name]]
            for fi, pmap in per_fibre.items():
                for pi, p in pmap.items():
                    d = p - posed[name][fi][pi]
                    for fj in range(len(posed[name])):
                        share = 1.0 if fj == fi else 0.5
                        n = len(posed[name][fj])
                        for k in range(n):
                            w = share * max(0.0, 1.0 - abs(k - pi) / 3.0)
                            if w > 0:
                                deltas[fj][k] += w * d
                                weight[fj][k] += w
            for fj in range(len(posed[name])):
                wmax = np.maximum(weight[fj], 1.0)[:, None]
                posed[name][fj] = posed[name][fj] + deltas[fj] / wmax
