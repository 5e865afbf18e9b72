"""Lip–teeth contact: the lower lip's upper edge brought against the upper central incisors' incisal edges in a
labiodental (/f v/). Paper §5.1 gives the gesture ("during the articulation of an /f/, the upper lip is protruded much
more than the lower lip", the lower lip drawn up under the upper incisors); the muscles alone bring the lower lip near
the teeth when the phone is held, but in running speech a 70 ms /f/ leaves it 1-1.5 mm short (issue 14). This contact
is how the lip meets the teeth there, as core.sim.lip_contact is how the lips meet each other.

The contact nodes are the interior vertices of the mouth opening's lower edge (core.anatomy.lips.opening_edges) that
lie, across the mouth, within the span of the two central incisors' incisal edges (core.anatomy.teeth.incisal_edges),
with a weight that is 1 over that span and falls smoothly to 0 at FALLOFF times its half width. Each node's target is
the closest point of the incisal edges to where the node is, moved GAP out along that face's outward normal: the
lip rests on the edge, it does not enter the tooth. With the contact τ in [0, 1] (the `lip_teeth` parameter of
core.sim.engine.Engine.set_params, which the labiodentals' coarticulation curve drives) each node gets a zero-length
spring of stiffness τ · weight · STIFFNESS to its target, found again every frame; past τ = lip_contact.SNAP_FROM a
projection moves the nodes `closure(τ) · weight` of the way onto their targets at the end of the frame (velocities
damped by the same share: the teeth are fixed to the skull and do not move).

Stability: as the lip contact's, the springs are the engine's zero-length pulls (counted by core.sim.stability), the
projection adds no stiffness.
"""

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..anatomy.lips import opening_edges
from ..anatomy.teeth import incisal_edges

if TYPE_CHECKING:
    from ..anatomy.head import Head
    from ..geometry.proximity import TriangleBvh

# N/m per contact node at τ = 1, as the lip contact's (core.sim.lip_contact.STIFFNESS).
STIFFNESS = 200.0
# How far in front of the incisal edge the lip's edge rests (m): the lip touches, no slit of light between.
GAP = 0.0003
# The weight falls from 1 at the edge of the incisors' span to 0 at this many half spans from the middle.
FALLOFF = 1.5


@dataclass(frozen=True)
class LipTeeth:
    """The lip–teeth contact of one skin. nodes: (k,) int64 lower-lip edge vertices; weight: (k,) float64 in (0, 1].
    edge_vertices (a, 3) float64 metres head frame, edge_faces (b, 3) int64: the upper central incisors' incisal
    edges; edge_normals: (b, 3) float64 their outward unit normals; bvh: a core.geometry.proximity.TriangleBvh over
    them."""

    nodes: np.ndarray
    weight: np.ndarray
    edge_vertices: np.ndarray
    edge_faces: np.ndarray
    edge_normals: np.ndarray
    bvh: "TriangleBvh"

    def targets(self, x: np.ndarray) -> np.ndarray:
        """(k, 3) float64: each node's place on the incisal edges (GAP out along the closest face's normal) for skin
        positions x (n, 3)."""
        from ..geometry.proximity import closest_points

        c, _, face = closest_points(self.edge_vertices, self.edge_faces, x[self.nodes], bvh=self.bvh)
        return c + GAP * self.edge_normals[face]

    def project(self, x: np.ndarray, v: np.ndarray, share: "float | np.ndarray", movable: np.ndarray) -> int:
        """Move each node share · weight of the way onto its target (share a number or (k,) one per node), in place
        on x, v (n, 3) (velocities scaled down by the same share). Only nodes with movable (n,) True and a share > 0
        move. Returns how many moved."""
        share = np.broadcast_to(np.asarray(share, np.float64), self.nodes.shape)
        ok = movable[self.nodes] & (share > 0.0)
        if not ok.any():
            return 0
        idx = self.nodes[ok]
        s = (share[ok] * self.weight[ok])[:, None]
        t = self.targets(x)[ok]
        x[idx] += s * (t - x[idx])
        v[idx] *= 1.0 - s
        return int(ok.sum())


def _outward_normals(v, f, mirrored):
    """(b, 3) unit normals of faces f on vertices v: the crowns are wound outward (core.anatomy.teeth), so the
    winding's normal unless the skull-to-head transform mirrors (mirrored True)."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return -n if mirrored else n


def lip_teeth_of(head: "Head") -> LipTeeth | None:
    """The LipTeeth of a head, or None when its skin has no mouth opening (core.anatomy.lips) or it has no upper
    teeth. Raises MimeticError when the upper teeth lack their tooth numbers or central incisors."""
    from ..geometry.proximity import build_bvh

    edges = incisal_edges(head)
    upper, lower = opening_edges(head)
    if edges is None or lower is None or upper is None or len(lower) < 3:
        return None
    ev, ef, _, _ = edges
    mirrored = bool(np.linalg.det(np.asarray(head.skull_to_head, float)[:3, :3]) < 0)
    v = head.skin.vertices
    corner_r, corner_l = v[lower[0]], v[lower[-1]]
    lateral = corner_l - corner_r
    lateral /= max(float(np.linalg.norm(lateral)), 1e-12)
    s_teeth = ev @ lateral
    mid, half = 0.5 * (s_teeth.max() + s_teeth.min()), 0.5 * (s_teeth.max() - s_teeth.min())
    inner = lower[1:-1]
    u = np.abs(v[inner] @ lateral - mid)
    # 1 over the span, smoothstep down to 0 at FALLOFF half spans.
    t = np.clip((u - half) / max((FALLOFF - 1.0) * half, 1e-12), 0.0, 1.0)
    w = 1.0 - t * t * (3.0 - 2.0 * t)
    keep = w > 0
    if not keep.any():
        return None
    return LipTeeth(inner[keep].astype(np.int64), w[keep], ev, ef, _outward_normals(ev, ef, mirrored),
                    build_bvh(ev, ef))
