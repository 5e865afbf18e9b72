"""Muscles on a particular head (paper §4.3): fitting the muscle set to the skin, linking skin nodes to the fibres,
and the drive that turns muscle parameters into targets for the linked skin nodes.

Fitting: every control point moves to its anatomical depth beneath the actual skin along the skin normal; linear
fibres' origins move onto the bone. Linking: a skin node is linked to the nearest segment ellipsoid of each muscle
whose influence ellipsoid (the segment's ellipsoid grown by the muscle's depth plus a margin) contains it, with a
smooth falloff; it rides with that segment as the muscle contracts and bulges.
"""

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from .errors import MimeticError
from .muscles import MusclePlan, MuscleSet, cross_rows, rodrigues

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
    """(k, 3, 3) minimal rotations taking unit rows of u to those of v (Rodrigues, vectorised; rows closer to
    parallel than 1e-12 give the identity to within 1e-12)."""
    w = cross_rows(u, v)
    s2 = np.einsum("ij,ij->i", w, w)
    c = np.einsum("ij,ij->i", u, v)
    return rodrigues(w, s2, c, np.maximum(s2, 1e-24))


class MuscleDrive:
    """Muscle parameters -> targets for the linked skin nodes (the engine pulls each node toward its target with a
    spring of stiffness k_muscle·weight).

    node_index: (k,) int skin vertices linked to any muscle. targets(params, mandible=None) -> (targets (k, 3)
    metres head frame, weights (k,) in [0, 1]); mandible: optional (4, 4) head-frame jaw transform, which the
    mandible-borne muscles and the jaw-weighted skin follow. Inactive muscles contribute nothing.

    Speech asks for targets every frame, so what depends on the rest pose alone is laid out once: the muscles as a
    core.muscles.MusclePlan, every link of every muscle as flat arrays (its segment, its slot in node_index). What
    depends on the jaw alone is kept for the rest and the last mandible transform. Each call poses the relaxed
    muscles beside the asked ones, in one batch: that costs little more than posing one, and tells exactly which
    muscles moved. The caches are replaced whole, never edited, so threads may share a drive.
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
        self._known = frozenset(self.parameter_names)
        self._plan = MusclePlan(fitted)
        self._lay_out_links()
        self._frames = {}           # None or mandible bytes -> _JawFrame: the rest and the last jaw transform

    def _lay_out_links(self):
        plan = self._plan
        muscle, segment, t, offset, node, gain = [], [], [], [], [], []
        for i, m in enumerate(plan.muscles):
            L = self.links[m.name]
            if not len(L.node):
                continue
            muscle.append(np.full(len(L.node), i))
            segment.append(plan.fibre_segment[plan.muscle_fibre[i] + np.asarray(L.fibre, int)]
                           + np.asarray(L.segment, int))
            t.append(L.t)
            offset.append(L.offset)
            node.append(L.node)
            gain.append(L.share * L.strength)
        join = (lambda parts, empty: np.concatenate(parts) if parts else empty)
        self._link_muscle = join(muscle, np.zeros(0, int))
        self._link_t = join(t, np.zeros(0))[:, None]
        self._link_offset = join(offset, np.zeros((0, 3)))
        self._link_node = join(node, np.zeros(0, int))
        self._link_gain = join(gain, np.zeros(0))
        self._link_slot = self._slot[self._link_node]
        self._link_slot3 = (3 * self._link_slot[:, None] + np.arange(3)).ravel()
        on_jaw = np.array([m.follows == "mandible" or m.origin_bone == "mandible" for m in plan.muscles], bool)
        self._link_on_jaw = np.nonzero(on_jaw[self._link_muscle])[0]
        # Rotation and bulge are per segment: only the segments some link rides on, which the links then gather.
        segments, self._link_seg = np.unique(join(segment, np.zeros(0, int)), return_inverse=True)
        self._seg_rows = plan.segment_start[segments]
        self._node_rest = self.rest_positions[self.node_index]
        self._node_jaw = self.jaw_weights[self.node_index][:, None]

    def _jaw_frame(self, mandible):
        """The _JawFrame of a mandible transform (None: rest), cached: what depends on the jaw alone."""
        key = None if mandible is None else np.asarray(mandible, float).tobytes()
        frames = self._frames
        jf = frames.get(key)
        if jf is None:
            jf = _JawFrame(self, mandible)
            kept = {k: v for k, v in frames.items() if k is None}
            kept[key] = jf
            self._frames = kept
        return jf

    def _posed(self, params, jf):
        """(posed points (n_points, 3), (n_muscles,) bool: the muscles that moved — active in params, or carried
        along by the constraint resolution with an active one —, relaxed points (n_points, 3)) on jf, or None when
        no muscle is active."""
        c, pr = self._plan.values(params)
        active = c != 0.0
        active[self._plan.sphincters] |= pr != 0.0
        if not active.any():
            return None
        cc, pp = np.zeros((2, len(c))), np.zeros((2, len(pr)))
        cc[1], pp[1] = c, pr
        relaxed, Q = self._plan.pose_values(cc, pp, jf.frame)
        changed = np.bincount(self._plan.point_muscle, weights=np.any(Q != relaxed, axis=1),
                              minlength=len(active)) > 0
        return Q, active | changed, relaxed

    def muscle_reach(self, params):
        """(n_skin,) bool: nodes pulled by the muscles active in params, or merged with active ones (used to freeze
        the rest)."""
        reach = np.zeros(len(self.rest_positions), bool)
        posed = self._posed(params, self._jaw_frame(None))
        if posed is not None:
            reach[self._link_node[posed[1].take(self._link_muscle)]] = True
        return reach

    def targets(self, params, mandible=None):
        for k in params:
            if k not in self._known:
                raise MimeticError(f"unknown muscle parameter '{k}' (known: {', '.join(self.parameter_names)})")
        jf = self._jaw_frame(mandible)
        posed = self._posed(params, jf)
        n = len(self.node_index)
        if posed is None:
            return jf.skin.copy(), np.zeros(n)
        Q, moving, relaxed = posed
        rest = jf.link_rest(relaxed)
        # A relaxed muscle merged with an active one is carried along by the constraint resolution (paper §5.1):
        # the skin over it follows too. Each link rides on its segment, turned and stretched as the segment is.
        q0 = Q.take(self._seg_rows, 0)
        dq = Q.take(self._seg_rows + 1, 0) - q0
        l1 = np.maximum(np.sqrt(np.einsum("ij,ij->i", dq, dq)), 1e-12)
        R = _rotations_between(rest.direction, dq / l1[:, None])
        # Bulging (paper §5.1): a shortened segment thickens by sqrt(l0/l1) and pushes the skin over it out; a
        # stretched one thins, but the tissue over it does not follow it in, so the offset never shrinks.
        bulge = np.maximum(np.sqrt(rest.length / l1), 1.0)
        s = self._link_seg
        moved = (q0.take(s, 0) + self._link_t * dq.take(s, 0)
                 + bulge.take(s)[:, None] * np.einsum("kij,kj->ki", R.take(s, 0), jf.offset))
        gain = self._link_gain * moving.take(self._link_muscle)
        pull = np.bincount(self._link_slot3, weights=(gain[:, None] * (moved - rest.before)).ravel(), minlength=3 * n)
        weights = np.bincount(self._link_slot, weights=gain, minlength=n)
        return jf.skin + pull.reshape(n, 3), np.minimum(weights, 1.0)


class _LinkRest(NamedTuple):
    """The links on the relaxed muscles: per segment its direction (s, 3) and length (s,), per link its position
    (k, 3) (segment point plus offset), metres."""

    direction: np.ndarray
    length: np.ndarray
    before: np.ndarray


class _JawFrame:
    """What a drive's targets share for one mandible transform: the plan's MuscleFrame, the rest skin targets
    skin (k, 3) (the jaw-weighted skin carried), the link offsets (mandible-borne muscles' turned with the jaw) and,
    once known, the _LinkRest."""

    def __init__(self, drive, mandible):
        self.drive = drive
        self.frame = drive._plan.frame(mandible)
        x, offset = drive._node_rest, drive._link_offset
        if mandible is not None:
            T = np.asarray(mandible, float)
            w = drive._node_jaw
            x = (1 - w) * x + w * (x @ T[:3, :3].T + T[:3, 3])
            offset = offset.copy()
            offset[drive._link_on_jaw] = offset[drive._link_on_jaw] @ T[:3, :3].T
        self.skin = x
        self.offset = offset
        self._rest = None

    def link_rest(self, relaxed):
        """The _LinkRest on these relaxed points (n_points, 3) (every relaxed pose of a frame is the same)."""
        rest = self._rest
        if rest is None:
            drive = self.drive
            p0 = relaxed.take(drive._seg_rows, 0)
            dp = relaxed.take(drive._seg_rows + 1, 0) - p0
            length = np.sqrt(np.einsum("ij,ij->i", dp, dp))
            s = drive._link_seg
            rest = _LinkRest(dp / length[:, None], length, p0.take(s, 0) + drive._link_t * dp.take(s, 0) + self.offset)
            self._rest = rest       # one assignment: a thread sees None or the whole of it (both compute the same)
        return rest


def build_drive(head, mset=None):
    """Fit the muscle set (default: core/data/muscles.toml) to head, link its skin, return a MuscleDrive."""
    from .muscles import load_muscle_set

    mset = mset or load_muscle_set()
    fitted = fit_to_head(mset, head)
    return MuscleDrive(fitted, link_skin(fitted, head), head)
