"""The muscle posing and drive as they were before core.anatomy.muscles.MusclePlan (per-fibre numpy), frozen: the
reference the batched implementation is checked against (tests/core/test_muscle_drive_speed.py) and timed against
(tests/benchmarks/muscles.py). Code unchanged from then (docstrings dropped); not to be edited."""

from collections import deque
from dataclasses import replace

import numpy as np

from mimetic.core.anatomy.muscles import TUCK_SHARE, PosedMuscles
from mimetic.core.errors import MimeticError


def arc_lengths(poly):
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])


def point_at(poly, s):
    cum = arc_lengths(poly)
    s = np.clip(np.asarray(s, float), 0.0, cum[-1])
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(poly) - 2)
    t = (s - cum[i]) / np.maximum(cum[i + 1] - cum[i], 1e-30)
    return poly[i] + t[:, None] * (poly[i + 1] - poly[i])


def contract_linear(poly, c, max_contraction):
    s = arc_lengths(poly)
    return point_at(poly, (1.0 - max_contraction * np.clip(c, 0.0, 1.0)) * s)


def _rotation_between(u, v):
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
    o, u = muscle.axis_origin, muscle.axis_direction
    rel = poly - o
    along = rel @ u
    radial = rel - along[:, None] * u
    shrink = 1.0 - muscle.max_contraction * np.clip(c, 0.0, 1.0)
    p = float(np.clip(protrusion, -1.0, 1.0))
    shift = (TUCK_SHARE * p if p < 0 else p) * muscle.max_protrusion * fibre_factor
    return o + (along + shift)[:, None] * u + shrink * radial


def segment_ellipsoids(rest, current, width, thickness):
    l0 = np.linalg.norm(np.diff(rest, axis=0), axis=1)
    l1 = np.maximum(np.linalg.norm(np.diff(current, axis=0), axis=1), 1e-9)
    g = np.sqrt(l0 / l1)
    radii = np.stack([0.5 * l1, width * g, thickness * g], axis=1)
    return 0.5 * (current[1:] + current[:-1]), radii


def connection_diameter(connections):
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


def pose_muscles(mset, params, rest=None, mandible=None):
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


def _rotations_between(u, v):
    w = np.cross(u, v)
    s = np.linalg.norm(w, axis=1)
    c = np.sum(u * v, axis=1)
    k = w / np.maximum(s, 1e-12)[:, None]
    K = np.zeros((len(u), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    R = np.eye(3)[None] + s[:, None, None] * K + (1 - c)[:, None, None] * (K @ K)
    return R


def _active(m, params):
    return params.get(m.name, 0.0) != 0.0 or (m.kind == "sphincter" and params.get(m.name + ".protrusion", 0.0) != 0.0)


class FrozenDrive:
    """core.sim.muscle_drive.MuscleDrive's targets and muscle_reach as they were, on a new drive's fitted set and
    links."""

    def __init__(self, drive):
        self.fitted, self.links = drive.fitted, drive.links
        self.rest_positions, self.jaw_weights = drive.rest_positions, drive.jaw_weights
        self.node_index, self._slot = drive.node_index, drive._slot
        self.parameter_names = drive.parameter_names

    def _rest_pose(self, mandible):
        key = None if mandible is None else np.asarray(mandible, float).tobytes()
        if getattr(self, "_rest_key", 0) != key:
            self._rest_key = key
            self._rest = pose_muscles(self.fitted, {}, mandible=mandible)
        return self._rest

    def muscle_reach(self, params):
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
