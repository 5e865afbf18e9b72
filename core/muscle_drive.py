"""Muscles on a particular head (paper §4.3): fitting the muscle set to the skin, linking skin nodes to the fibres,
and the drive that turns muscle parameters into targets for the linked skin nodes.

Fitting: every control point moves to its anatomical depth beneath the actual skin along the skin normal; linear
fibres' origins move onto the bone. Linking: a skin node is linked to the nearest segment ellipsoid of each muscle
whose influence ellipsoid (the segment's ellipsoid grown by the muscle's depth plus a margin) contains it, with a
smooth falloff; it rides with that segment as the muscle contracts and bulges.
"""

from dataclasses import dataclass, replace

import numpy as np

from .errors import MimeticError
from .muscles import MuscleSet, pose_muscles

INFLUENCE_MARGIN = 0.004   # metres beyond depth + ellipsoid radius where a muscle's pull fades to zero


def _skin_normals_at(skin, faces_idx, points):
    from .mesh import vertex_normals
    vn = vertex_normals(skin.vertices, skin.faces)
    tri = skin.vertices[skin.faces[faces_idx]]
    # Barycentric interpolation of vertex normals: smooth across faces, unlike face normals.
    v0, v1 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    v2 = points - tri[:, 0]
    d00, d01, d11 = np.sum(v0 * v0, 1), np.sum(v0 * v1, 1), np.sum(v1 * v1, 1)
    d20, d21 = np.sum(v2 * v0, 1), np.sum(v2 * v1, 1)
    den = np.where(np.abs(d00 * d11 - d01 ** 2) > 1e-30, d00 * d11 - d01 ** 2, 1e-30)
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    bary = np.clip(np.stack([1 - b1 - b2, b1, b2], 1), 0, 1)
    n = np.einsum("kj,kjd->kd", bary, vn[skin.faces[faces_idx]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def fit_to_head(mset, head):
    """The muscle set placed on head (paper §4.3): a new MuscleSet in the head frame (metres). Control points sit
    `depth` beneath the skin along its normal; linear fibres' origins lie on their bone; sphincter axes follow the
    skull affine."""
    from .proximity import closest_points

    A = head.skull_to_head
    skin = head.skin
    bones = {}
    for bone in ("cranium", "mandible"):
        if bone in head.parts:
            part = head.parts[bone]
            bones[bone] = (head.to_head(part.vertices), part.faces)
    fitted = []
    for m in mset.muscles:
        new_fibres = []
        for f in m.fibres:
            q = head.to_head(f)
            cp, _, fi = closest_points(skin.vertices, skin.faces, q)
            n = _skin_normals_at(skin, fi, cp)
            placed = cp - m.depth * n
            if m.kind == "linear":
                if m.origin_bone not in bones:
                    raise MimeticError(f"head '{head.name}': muscle '{m.name}' needs its origin bone "
                                       f"'{m.origin_bone}', which the head lacks")
                bv, bf = bones[m.origin_bone]
                origin, _, _ = closest_points(bv, bf, q[:1])
                placed[0] = origin[0]
            new_fibres.append(placed)
        kw = {}
        if m.kind == "sphincter":
            d = A[:3, :3] @ m.axis_direction
            kw = dict(axis_origin=head.to_head(m.axis_origin[None])[0], axis_direction=d / np.linalg.norm(d),
                      max_protrusion=m.max_protrusion * head.uniform_scale())
        fitted.append(replace(m, fibres=new_fibres, **kw))
    return MuscleSet(fitted, list(mset.connections))


@dataclass
class _Links:
    """The skin nodes one muscle pulls, as (node, segment) pairs: node (k,), fibre (k,), segment (k,), t (k,) along
    the segment, offset (k, 3) from the segment point in the head frame (rest), share (k,) of the node's motion
    taken from this segment (a node's shares sum to 1), strength (k,) the node's link weight in [0, 1] (its largest
    segment weight). Blending every segment in reach, rather than picking the nearest, keeps mirror-symmetric
    muscles and skins symmetric when a node lies equally near two segments."""

    node: np.ndarray
    fibre: np.ndarray
    segment: np.ndarray
    t: np.ndarray
    offset: np.ndarray
    share: np.ndarray
    strength: np.ndarray

    def nodes(self):
        return np.unique(self.node)


def _segment_frames(p0, p1, normal_hint):
    u = p1 - p0
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    e2 = normal_hint - np.sum(normal_hint * u, axis=1, keepdims=True) * u
    e2 /= np.maximum(np.linalg.norm(e2, axis=1, keepdims=True), 1e-12)
    e1 = np.cross(e2, u)
    return u, e1, e2


def link_skin(fitted, head, min_weight=0.02):
    """Link skin nodes to the fitted muscles. Returns name -> _Links."""
    from .proximity import closest_points

    skin = head.skin
    x = skin.vertices
    links = {}
    for m in fitted.muscles:
        rows = []
        for fi, f in enumerate(m.fibres):
            p0, p1 = f[:-1], f[1:]
            mid = 0.5 * (p0 + p1)
            cp, _, face = closest_points(skin.vertices, skin.faces, mid)
            u, e1, e2 = _segment_frames(p0, p1, _skin_normals_at(skin, face, cp))
            half = 0.5 * np.linalg.norm(p1 - p0, axis=1)
            grow = m.depth + INFLUENCE_MARGIN
            radii = np.stack([half + grow, np.full_like(half, m.width + grow), np.full_like(half, m.thickness + grow)],
                             axis=1)
            for j in range(len(p0)):
                rel = x - mid[j]
                local = np.stack([rel @ u[j], rel @ e1[j], rel @ e2[j]], axis=1) / radii[j]
                e = np.linalg.norm(local, axis=1)
                w = np.where(e < 1.0, (1.0 - e * e) ** 2, 0.0)
                sel = np.nonzero(w >= min_weight)[0]
                seg = p1[j] - p0[j]
                t = np.clip(((x[sel] - p0[j]) @ seg) / (seg @ seg), 0.0, 1.0)
                offset = x[sel] - (p0[j] + t[:, None] * seg)
                rows.append((sel, np.full(len(sel), fi), np.full(len(sel), j), t, offset, w[sel]))
        node = np.concatenate([r[0] for r in rows]).astype(int)
        w = np.concatenate([r[5] for r in rows])
        total = np.bincount(node, weights=w, minlength=len(x))
        strongest = np.zeros(len(x))
        np.maximum.at(strongest, node, w)
        links[m.name] = _Links(node, np.concatenate([r[1] for r in rows]).astype(int),
                               np.concatenate([r[2] for r in rows]).astype(int), np.concatenate([r[3] for r in rows]),
                               np.concatenate([r[4] for r in rows]).reshape(-1, 3), w / total[node],
                               strongest[node])
    return links


def _rotations_between(u, v):
    """(k, 3, 3) minimal rotations taking unit rows of u to those of v (Rodrigues, vectorised)."""
    w = np.cross(u, v)
    s = np.linalg.norm(w, axis=1)
    c = np.sum(u * v, axis=1)
    k = w / np.maximum(s, 1e-12)[:, None]
    K = np.zeros((len(u), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    R = np.eye(3)[None] + s[:, None, None] * K + (1 - c)[:, None, None] * (K @ K)
    return R


class MuscleDrive:
    """Muscle parameters -> targets for the linked skin nodes (the engine pulls each node toward its target with a
    spring of stiffness k_muscle·weight).

    node_index: (k,) int skin vertices linked to any muscle. targets(params, mandible=None) -> (targets (k, 3)
    metres head frame, weights (k,) in [0, 1]); mandible: optional (4, 4) head-frame jaw transform, which the
    mandible-borne muscles and the jaw-weighted skin follow. Inactive muscles contribute nothing.
    """

    def __init__(self, fitted, links, head):
        self.fitted = fitted
        self.links = links
        self.rest_positions = head.skin.vertices.copy()
        self.jaw_weights = head.jaw_weights if head.jaw_weights is not None else np.zeros(len(head.skin.vertices))
        nodes = [l.node for l in links.values() if len(l.node)]
        self.node_index = np.unique(np.concatenate(nodes)) if nodes else np.zeros(0, int)
        self._slot = -np.ones(len(self.rest_positions), int)
        self._slot[self.node_index] = np.arange(len(self.node_index))
        self.parameter_names = fitted.parameter_names()

    def _rest_pose(self, mandible):
        """The relaxed muscles for a jaw transform, cached: speech changes the parameters every frame, the jaw far
        less often, and the relaxed pose depends on the jaw alone."""
        key = None if mandible is None else np.asarray(mandible, float).tobytes()
        if getattr(self, "_rest_key", 0) != key:
            self._rest_key = key
            self._rest = pose_muscles(self.fitted, {}, mandible=mandible)
        return self._rest

    def muscle_reach(self, params):
        """(n_skin,) bool: nodes pulled by the muscles active in params, or merged with active ones (used to freeze
        the rest)."""
        reach = np.zeros(len(self.rest_positions), bool)
        if not any(_active(m, params) for m in self.fitted.muscles):
            return reach
        posed = pose_muscles(self.fitted, params)
        rest = self._rest_pose(None)
        for m in self.fitted.muscles:
            if _active(m, params) or any(not np.array_equal(a, b)
                                         for a, b in zip(posed.fibres[m.name], rest.fibres[m.name])):
                reach[self.links[m.name].node] = True
        return reach

    def targets(self, params, mandible=None):
        for k in params:
            if k not in self.parameter_names:
                raise MimeticError(f"unknown muscle parameter '{k}' (known: {', '.join(self.parameter_names)})")
        x = self.rest_positions[self.node_index]
        if mandible is not None:
            w = self.jaw_weights[self.node_index][:, None]
            x = (1 - w) * x + w * (x @ mandible[:3, :3].T + mandible[:3, 3])
        targets = x.copy()
        weights = np.zeros(len(self.node_index))
        if not any(_active(m, params) for m in self.fitted.muscles):
            return targets, weights
        posed = pose_muscles(self.fitted, params, mandible=mandible)
        rest = self._rest_pose(mandible)
        # A relaxed muscle merged with an active one is carried along by the constraint resolution (paper §5.1):
        # the skin over it follows too.
        active = [m for m in self.fitted.muscles if _active(m, params) or any(
            not np.array_equal(a, b) for a, b in zip(posed.fibres[m.name], rest.fibres[m.name]))]
        for m in active:
            L = self.links[m.name]
            if not len(L.node):
                continue
            P = [np.asarray(f) for f in rest.fibres[m.name]]
            Q = [np.asarray(f) for f in posed.fibres[m.name]]
            p0 = np.array([P[f][s] for f, s in zip(L.fibre, L.segment)])
            p1 = np.array([P[f][s + 1] for f, s in zip(L.fibre, L.segment)])
            q0 = np.array([Q[f][s] for f, s in zip(L.fibre, L.segment)])
            q1 = np.array([Q[f][s + 1] for f, s in zip(L.fibre, L.segment)])
            offset = L.offset
            if mandible is not None and (m.follows == "mandible" or m.origin_bone == "mandible"):
                offset = offset @ mandible[:3, :3].T
            l0 = np.linalg.norm(p1 - p0, axis=1)
            l1 = np.maximum(np.linalg.norm(q1 - q0, axis=1), 1e-12)
            R = _rotations_between((p1 - p0) / l0[:, None], (q1 - q0) / l1[:, None])
            # Bulging (paper §5.1): a shortened segment thickens by sqrt(l0/l1) and pushes the skin over it out; a
            # stretched one thins, but the tissue over it does not follow it in, so the offset never shrinks.
            bulge = np.maximum(np.sqrt(l0 / l1), 1.0)
            moved = q0 + L.t[:, None] * (q1 - q0) + bulge[:, None] * np.einsum("kij,kj->ki", R, offset)
            before = p0 + L.t[:, None] * (p1 - p0) + offset
            slot = self._slot[L.node]
            gain = L.share * L.strength
            np.add.at(targets, slot, gain[:, None] * (moved - before))
            np.add.at(weights, slot, gain)
        return targets, np.minimum(weights, 1.0)


def _active(m, params):
    return params.get(m.name, 0.0) != 0.0 or (m.kind == "sphincter" and params.get(m.name + ".protrusion", 0.0) != 0.0)


def build_drive(head, mset=None):
    """Fit the muscle set (default: core/data/muscles.toml) to head, link its skin, return a MuscleDrive."""
    from .muscles import load_muscle_set

    mset = mset or load_muscle_set()
    fitted = fit_to_head(mset, head)
    return MuscleDrive(fitted, link_skin(fitted, head), head)
