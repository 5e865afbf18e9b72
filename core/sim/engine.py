"""The face engine: muscle and jaw parameters in, skin positions out (paper §5.3, the simulation thread).

An Engine holds one head's skin network (core.sim.skin), the jaw (core.anatomy.jaw), an optional muscle drive, and the
state of the skin nodes. set_params() takes the parameters for the coming frames; step()/advance() integrate with the
chosen method under the stability guard (core.sim.stability); static_solve() gives the equilibrium for fixed parameters.

Muscle coupling. A drive is any object with
    node_index: (k,) int skin vertex indices, and
    targets(muscles) -> (targets (k, 3) float64 metres head frame, weights (k,) float in [0, 1]),
where `muscles` is the dict given to set_params (a drive whose targets() also takes `mandible=` receives the
mandible's head-frame 4x4 transform while the jaw is away from rest, as core.sim.muscle_drive's does). Each linked node
with weight > 0 gets a zero-rest-length spring of stiffness material.muscle_stiffness × weight to its target.
Weights must be zero where no muscle with a non-zero value pulls: those nodes are left out.

Lip contact. The key LIP_SEAL of the muscles dict (not passed to the drive) is the seal s in [0, 1] of the lip contact
(core.sim.lip_contact): on a skin with a mouth opening, s > 0 pulls the two lips' contact lines together with
zero-length springs refreshed every frame and, once s passes lip_contact.SNAP_FROM, projects them onto each other at the
end of the frame; the key LIP_ROUND (rounding, in [0, 1]) presses only the lips' lateral parts together, the middle
left open (a round opening). Likewise the key LIP_TEETH is the lip–teeth contact τ in [0, 1] (core.sim.lip_teeth): τ
> 0 pulls the lower lip's edge onto the upper incisors' incisal edges (a labiodental), projected there past SNAP_FROM;
it is found on first use.

Economy. Only the skin the scene needs is simulated: nodes with a muscle spring, nodes tied to the mandible while the
jaw is away from rest, nodes still moving back to rest, grown by a margin along the surface. Every other node is
frozen where it is and only its springs to the simulated nodes are kept (as fixed ends). A pull's displacement falls
off over the skin's decay length ℓ (core.sim.skin), so the frozen edge sees e^(-margin/ℓ) of it: the default margin is
MARGIN_DECAY_LENGTHS × ℓ (~5 cm, ~3% of the displacement). With nothing active a step costs nothing. The compact
system is rebuilt only when the active region grows, or shrinks to under half.

Not thread-safe: one thread drives one Engine (the kernels release the GIL, so that thread can be a worker).
"""

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from ..anatomy.jaw import jaw_pose
from ..errors import MimeticError
from ..geometry.affine import invert_affine, invert_linear
from . import lip_contact, lip_teeth, stability
from .integrators import METHODS, System, warm_up
from .skin import DEEP, MANDIBLE, NO_WALL_GAP, Material, SkinNetwork, build_network

if TYPE_CHECKING:
    from ..anatomy.head import Head

# The default margin around the needed skin, in decay lengths of the skin (core.sim.skin.SkinNetwork.decay_length).
MARGIN_DECAY_LENGTHS = 3.5
# Nodes not carried by the jaw take their wall from the nearest bone when the moved mandible comes this close (m).
JAW_WALL_REACH = 0.01
# Those nodes and their walls (carried by the mandible) are found again only when the jaw has moved this much since
# (rad, m).
JAW_WALL_REUSE = (0.05, 0.002)
# A node that slides this far (m) along its wall gets a new one from the bone under it: a tangent plane stands for
# a curved bone only nearby.
WALL_REFRESH = 0.004
# Rounds of the static solve with refreshed walls, at most (a round ends the solve when no node needs a new wall; four
# left a lip node of the Lee Perry-Smith scan 2.8 mm inside the upper teeth in a hard tuck, eight settle it).
STATIC_WALL_ROUNDS = 8
# The muscles-dict key of the lip contact's seal (module docstring).
LIP_SEAL = "lip_seal"
# The muscles-dict key of the lip–teeth contact (module docstring).
LIP_TEETH = "lip_teeth"
# The muscles-dict key of the lips' rounding (the lip contact's lateral parts only, module docstring).
LIP_ROUND = "lip_round"
CONTACT_KEYS = (LIP_SEAL, LIP_TEETH, LIP_ROUND)
# A contact below this is off: coarticulated curves are weighted means of exponentials, never exactly 0, and a
# contact at 0.005 pulls with 1 N/m (lip_contact.STIFFNESS · 0.005), 1 % of one muscle spring, while costing its
# full work every frame (the lip–teeth targets are a closest-point query).
CONTACT_FLOOR = 0.005
# Rounds of the static solve in which the lip contact's midpoints are found again (each a Newton solve).
STATIC_SEAL_ROUNDS = 4
# A node counts as back at rest (and may be frozen) within these.
SETTLED_DISTANCE = 1e-6   # m
SETTLED_SPEED = 1e-5      # m/s


class Drive(Protocol):
    """A muscle drive as the engine takes it (module docstring): node_index (k,) int, and targets(muscles) ->
    (targets (k, 3), weights (k,)); a drive's targets() may also take `mandible=` (the engine looks)."""

    @property
    def node_index(self) -> ArrayLike: ...

    def targets(self, muscles: dict[str, Any], /, *args: Any, **kwargs: Any) -> tuple[ArrayLike, ArrayLike]: ...


class Attachments(NamedTuple):
    """Where the skin is tied for the current jaw pose, (n, 3) float64 head frame each: tissue anchors, bone normals,
    shear rest points, and the wall points of the half-spaces."""

    anchor: np.ndarray
    normal: np.ndarray
    shear: np.ndarray
    wall: np.ndarray
    pushed: np.ndarray    # (n,) bool: nodes whose wall is the moved mandible's (they must be simulated)


@dataclass
class EngineStats:
    """Running figures. frames, substeps: counts. fallbacks: frames redone with the implicit method, with messages;
    held_frames: frames then taken with it directly (core.sim.stability.Guard.hold_frames).
    compile_s: first-use JIT compile (or cache load) of the kernels, apart from run_s, the time spent stepping.
    active_nodes / total_nodes: the simulated share. rebuilds: compact-system rebuilds. step_bound_s: the guard's
    stable step for the method on the current system; h_s: the last sub-step. wall_refreshes: half-spaces re-derived
    from the bone under a node that slid along its own. lip_contact_s: of run_s, the lip contact's own work (its
    springs' midpoints and the projection, core.sim.lip_contact). static: the last static solve's figures.
    """

    frames: int = 0
    substeps: int = 0
    fallbacks: int = 0
    fallback_messages: list = field(default_factory=list)
    compile_s: float = 0.0
    run_s: float = 0.0
    active_nodes: int = 0
    total_nodes: int = 0
    rebuilds: int = 0
    step_bound_s: float = math.inf
    h_s: float = 0.0
    cg_iterations: int = 0
    wall_refreshes: int = 0
    held_frames: int = 0
    lip_contact_s: float = 0.0
    static: dict = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class Engine:
    """Simulates one head's skin.

    head: core.anatomy.head.Head. drive: muscle drive (module docstring) or None. integrator: one of METHODS
    ("symplectic" by default). material: core.sim.skin.Material. dtype: float64 or float32 for the kernels (the state
    the engine returns is always float64). guard: core.sim.stability.Guard (a default one if None). economy: simulate
    only the needed skin plus `margin` (m along the surface; default MARGIN_DECAY_LENGTHS decay lengths); economy=False
    simulates every node (for comparison). fps: frame rate of advance().
    network: a prebuilt SkinNetwork for this head (build_network(head, material) otherwise).
    """

    def __init__(self, head: "Head", drive: Drive | None = None, integrator: str = "symplectic",
                 material: Material | None = None, dtype: DTypeLike = np.float64,
                 guard: stability.Guard | None = None, economy: bool = True, margin: float | None = None,
                 fps: float = 24.0, network: SkinNetwork | None = None) -> None:
        if integrator not in METHODS:
            raise MimeticError(f"engine: unknown integrator '{integrator}' (known: {', '.join(METHODS)})")
        self.head = head
        self.network = network if network is not None else build_network(head, material)
        self.material = self.network.material
        self.drive = drive
        self.integrator = integrator
        self.dtype = np.dtype(dtype)
        self.guard = guard or stability.Guard()
        self.economy = bool(economy)
        net = self.network
        self.margin = float(MARGIN_DECAY_LENGTHS * net.decay_length if margin is None else margin)
        self.fps = float(fps)
        self.time = 0.0
        self._x = net.rest.copy()
        self._v = np.zeros_like(self._x)
        self._att = Attachments(net.anchor.copy(), net.normal.copy(), net.rest.copy(), net.wall.copy(),
                                np.zeros(net.n, bool))
        self._target = net.rest.copy()
        self._km = np.zeros(net.n)
        self._muscle_nodes = np.zeros(0, np.int64)
        self._params = {"muscles": {}, "jaw_rotation": 0.0, "jaw_translation": 0.0}
        # The lip contact (None without a mouth opening), its seal, the lip–teeth contact (found on first use) and
        # its τ, and the two contacts' springs summed: (n,) N/m and (n, 3) targets.
        self.lips = lip_contact.lip_contact_of(head)
        self._seal = 0.0
        self._round = 0.0
        self._teeth_contact: lip_teeth.LipTeeth | None = None
        self._teeth_found = False
        self._touch = 0.0
        self._kc = np.zeros(net.n)
        self._tc = net.rest.copy()
        self.jaw = jaw_pose(head)
        self._has_mandible = bool(np.any(net.bone == MANDIBLE))
        self._carry = net.jaw_carry if net.jaw_carry is not None else (net.bone == MANDIBLE).astype(np.float64)
        # The skin the open jaw moves: what it carries (the margin grows from there) and the far side of the
        # carriage band, whose small share of the motion fades within the band itself.
        self._near_mandible = (net.bone == MANDIBLE) | (net.bone == DEEP) | (self._carry >= 0.5)
        self._band = (self._carry > 0) & ~self._near_mandible
        self._walled = net.simulated & (net.gap > NO_WALL_GAP)
        self._has_bones = "cranium" in head.parts or "mandible" in head.parts
        self._has_teeth = self._has_bones and ("teeth_upper" in head.parts or "teeth_lower" in head.parts)
        self._bones = {}                # role -> (vertices head frame, faces, BVH, vertex normals), built on demand
        self._fans = {}                 # role -> its BVH's winding-number boundary fans, built on demand
        self._teeth_rest = None         # role -> (n,) rest distances to the teeth, see _teeth_reach
        self._grown = {}                # needed-node mask -> grown region (the same muscles come on again and again)
        self._pushed_cache = None       # (rotation, translation, nodes, walls, normals) found for a jaw pose
        self._active = np.zeros(0, np.int64)
        self._mask = np.zeros(net.n, bool)
        self._system: System | None = None
        # The compact state vectors, made with each system (core.sim.integrators.System.state).
        self._xs: np.ndarray | None = None
        self._vs: np.ndarray | None = None
        self._bound = math.inf
        self._compiled = False
        self.stats = EngineStats(total_nodes=int(net.simulated.sum()))
        self._drive_takes_mandible = False
        if drive is not None:
            import inspect
            try:
                self._drive_takes_mandible = "mandible" in inspect.signature(drive.targets).parameters
            except (TypeError, ValueError):
                pass
            idx = np.asarray(drive.node_index)
            if idx.ndim != 1 or (len(idx) and (idx.min() < 0 or idx.max() >= net.n)):
                raise MimeticError(f"engine: the muscle drive links skin vertices that do not exist on head "
                                   f"'{head.name}' ({net.n} vertices)")

    # Parameters -----------------------------------------------------------------------------------------------------
    def set_params(self, muscles: dict[str, Any] | None = None, jaw_rotation: float = 0.0,
                   jaw_translation: float = 0.0) -> None:
        """Parameters for the coming frames. muscles: dict passed to the drive (None: all relaxed). jaw_rotation
        (rad, positive opens), jaw_translation (m, positive forward): see core.anatomy.jaw."""
        muscles = dict(muscles or {})
        seal = _contact_of(muscles, LIP_SEAL)
        touch = _contact_of(muscles, LIP_TEETH)
        rounding = _contact_of(muscles, LIP_ROUND)
        pose = jaw_pose(self.head, jaw_rotation, jaw_translation)
        previous = self.jaw
        self.jaw = pose
        try:
            targets, km, muscle_nodes = self._muscle_springs(muscles)
        except Exception:
            self.jaw = previous
            raise
        self._params = {"muscles": muscles, "jaw_rotation": float(jaw_rotation),
                        "jaw_translation": float(jaw_translation)}
        self._target, self._km, self._muscle_nodes = targets, km, muscle_nodes
        self._seal = seal
        self._touch = touch
        self._round = rounding
        self._sync()
        self._set_contact_springs(self._x)
        self._att = self._attachments(pose)
        self._update_region(self._needed(include_unsettled=True))

    @property
    def params(self) -> dict[str, Any]:
        return {k: (dict(v) if isinstance(v, dict) else v) for k, v in self._params.items()}

    @property
    def teeth_contact(self) -> lip_teeth.LipTeeth | None:
        """The lip–teeth contact (core.sim.lip_teeth), found on first use; None without a mouth opening or teeth."""
        if not self._teeth_found:
            self._teeth_contact = lip_teeth.lip_teeth_of(self.head)
            self._teeth_found = True
        return self._teeth_contact

    def _sealing(self):
        return self.lips is not None and (self._seal > 0.0 or self._round > 0.0)

    def _strength(self):
        """(k,) the lip contact's per-node strength for the current seal and rounding."""
        assert self.lips is not None
        return self.lips.strength(self._seal, self._round)

    def _touching(self):
        return self._touch > 0.0 and self.teeth_contact is not None

    def _set_contact_springs(self, x):
        """The contacts' springs for the current seal and τ on positions x: the lip contact's toward the contact
        lines' midpoints, the lip–teeth contact's toward the incisal edges; where both pull a node, one spring of
        their summed stiffness toward their stiffness-weighted mean target (the same force)."""
        self._kc[:] = 0.0
        if self._sealing():
            assert self.lips is not None
            nodes = self.lips.nodes
            self._kc[nodes] = self._strength() * lip_contact.STIFFNESS
            self._tc[nodes] = self.lips.midpoints(x)
        if self._touching():
            teeth = self.teeth_contact
            assert teeth is not None
            nodes = teeth.nodes
            k = self._touch * teeth.weight * lip_teeth.STIFFNESS
            k0 = self._kc[nodes]
            total = k0 + k
            self._tc[nodes] = (k0[:, None] * self._tc[nodes] + k[:, None] * teeth.targets(x)) / total[:, None]
            self._kc[nodes] = total

    def _muscle_springs(self, muscles):
        muscles = {k: v for k, v in muscles.items() if k not in CONTACT_KEYS}
        net = self.network
        target = net.rest.copy()
        km = np.zeros(net.n)
        if self.drive is None or not any(_nonzero(v) for v in muscles.values()):
            return target, km, np.zeros(0, np.int64)
        if self._drive_takes_mandible and not self.jaw.is_rest:
            t, w = self.drive.targets(muscles, mandible=self.jaw.head["mandible"])
        else:
            t, w = self.drive.targets(muscles)
        idx = np.asarray(self.drive.node_index, np.int64)
        t = np.asarray(t, float).reshape(len(idx), 3)
        w = np.asarray(w, float).reshape(len(idx))
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(w))):
            raise MimeticError("engine: the muscle drive returned non-finite targets or weights")
        w = np.clip(w, 0.0, 1.0)
        on = w > 0
        target[idx[on]] = t[on]
        np.maximum.at(km, idx[on], self.material.muscle_stiffness * w[on])
        return target, km, np.unique(idx[on])

    def _attachments(self, pose, x=None, reuse=True):
        """Attachments for a jaw pose. The mandible's nodes have their tissue anchors, bone normals, shear rest points
        and walls carried by the jaw; across the jaw's border (SkinNetwork.jaw_carry) the anchors and shear rest points
        take only their share of its motion, the walls staying on each node's own bone. Every other node the moved
        mandible comes near gets its wall from the nearest bone where the node is now, at x (n, 3) (default: the
        current positions): the bone pushes it aside, it does not carry it. reuse: keep those nodes and walls while
        the jaw stays within JAW_WALL_REUSE of where they were found (carried by the mandible meanwhile)."""
        net = self.network
        att = Attachments(net.anchor.copy(), net.normal.copy(), net.rest.copy(), net.wall.copy(),
                          np.zeros(net.n, bool))
        if not self._has_mandible or pose.is_rest:
            return att
        on = net.bone == MANDIBLE
        att.anchor[on] = pose.move_points(net.anchor[on])
        att.shear[on] = pose.move_points(net.rest[on])
        att.normal[on] = pose.move_normals(net.normal[on])
        att.wall[on] = pose.move_points(net.wall[on])       # on the mandible or the lower teeth it carries
        part = (self._carry > 0) & (self._carry < 1)
        if part.any():
            w = self._carry[part, None]
            att.anchor[part] = net.anchor[part] + w * (pose.move_points(net.anchor[part]) - net.anchor[part])
            att.shear[part] = net.rest[part] + w * (pose.move_points(net.rest[part]) - net.rest[part])
        cache = self._pushed_cache if reuse else None
        if cache is not None and abs(cache[0] - pose.rotation) < JAW_WALL_REUSE[0] and \
                abs(cache[1] - pose.translation) < JAW_WALL_REUSE[1]:
            # Close to the pose they were found for: the same nodes, their walls carried by the mandible.
            idx, wall_rest, normal_rest = cache[2:]
        else:
            idx, wall_rest, normal_rest = self._find_pushed(pose, on, x)
            if reuse:
                self._pushed_cache = (pose.rotation, pose.translation, idx, wall_rest, normal_rest)
        if len(idx):
            att.wall[idx] = pose.move_points(wall_rest)
            att.normal[idx] = pose.move_normals(normal_rest)
            att.pushed[idx] = True
        return att

    def _find_pushed(self, pose, carried, x=None):
        """The nodes not carried by the jaw that the mandible in `pose` comes near, with their walls on it, given in
        the mandible's rest place: (indices, wall points (k, 3), normals (k, 3))."""
        from ..geometry.proximity import closest_points

        net = self.network
        mv, mf, bvh, _ = self._bone("mandible")
        moved = pose.move_points(mv)
        lo, hi = moved.min(axis=0) - JAW_WALL_REACH, moved.max(axis=0) + JAW_WALL_REACH
        if x is None:
            self._sync()
            x = self._x
        idx = np.nonzero(~carried & self._walled & np.all((x >= lo) & (x <= hi), axis=1))[0]
        empty = (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
        if len(idx) == 0:
            return empty
        # First the mandible and its lower teeth alone, in their rest place (one BVH for every pose); then, for the
        # few they come near, the wall from whichever solid is nearer.
        T = pose.head["mandible"]
        Ti = invert_affine(T)
        p = x[idx] @ Ti[:3, :3].T + Ti[:3, 3]
        _, d, _ = closest_points(mv, mf, p, bvh=bvh)
        near = np.nonzero(self._teeth_reach("teeth_lower", idx, x[idx], pose) < np.minimum(d, JAW_WALL_REACH))[0]
        if len(near):
            tv, tf, tbvh, _ = self._bone("teeth_lower")
            d[near] = np.minimum(d[near], closest_points(tv, tf, p[near], bvh=tbvh)[1])
        idx = idx[(d < JAW_WALL_REACH) | (net.bone[idx] == DEEP)]
        if len(idx) == 0:
            return empty
        wall, normal, role, dist = self._nearest_bone_walls(pose, x[idx], idx)
        take = (role == 1) & ((dist < JAW_WALL_REACH) | (net.bone[idx] == DEEP))   # negative dist: inside
        wall, normal = wall[take], normal[take]
        back = wall @ Ti[:3, :3].T + Ti[:3, 3]
        normal_back = normal @ T[:3, :3]
        normal_back /= np.linalg.norm(normal_back, axis=1, keepdims=True)
        return idx[take], back, normal_back

    def _bone(self, role):
        """(vertices (k, 3) head frame at rest, faces, BVH, vertex normals (k, 3)) of a bone or the teeth, built
        once."""
        from ..geometry.mesh import vertex_normals
        from ..geometry.proximity import build_bvh

        if role not in self._bones:
            part = self.head.parts[role]
            v = self.head.to_head(part.vertices)
            f = np.ascontiguousarray(part.faces, np.int64)     # as the proximity kernels take them: no copy per query
            self._bones[role] = (v, f, build_bvh(v, f), vertex_normals(v, f))
        return self._bones[role]

    def _teeth_reach(self, role, nodes, points, pose):
        """(k,) float64 m: a lower bound on the distance from nodes (k,) now at points (k, 3) to the teeth `role` in
        `pose` — each node's rest distance to them less how far it has moved in their frame (triangle inequality);
        inf for nodes the teeth may not wall. Exact pruning for the teeth queries: where it is positive the node is
        outside them, where it exceeds another solid's distance they cannot be nearer."""
        if self._teeth_rest is None:
            from ..geometry.proximity import closest_points

            net = self.network
            self._teeth_rest = {}
            ask = np.nonzero(~net.no_teeth & self._walled)[0] if self._has_teeth else np.zeros(0, np.int64)
            for r in ("teeth_upper", "teeth_lower"):
                if r in self.head.parts:
                    d = np.full(net.n, np.inf)
                    if len(ask):
                        v, f, bvh, _ = self._bone(r)
                        d[ask] = closest_points(v, f, net.rest[ask], bvh=bvh)[1]
                    self._teeth_rest[r] = d
        if role not in self._teeth_rest:
            return np.full(len(nodes), np.inf)
        if role == "teeth_lower":
            Ti = invert_affine(pose.head["mandible"])
            points = points @ Ti[:3, :3].T + Ti[:3, 3]
        return self._teeth_rest[role][nodes] - np.linalg.norm(points - self.network.rest[nodes], axis=1)

    def _inside_solid(self, pose, points, nodes, bones=True):
        """(k,) bool: nodes (k,) now at points (k, 3) inside the cranium or the mandible (bones=True) or inside the
        teeth (nodes the teeth may wall: network.no_teeth) in `pose` (generalized winding number)."""
        from ..geometry.proximity import winding_boundaries, winding_numbers

        out = np.zeros(len(points), bool)
        for role in (("cranium", "mandible") if bones else ()) + ("teeth_upper", "teeth_lower"):
            if role not in self.head.parts:
                continue
            teeth = role.startswith("teeth")
            ask = self._teeth_reach(role, nodes, points, pose) <= 0 if teeth else np.ones(len(points), bool)
            if not ask.any():
                continue
            v, f, bvh, _ = self._bone(role)
            T = pose.head["mandible"] if role in ("mandible", "teeth_lower") else np.eye(4)
            Ti = invert_affine(T)
            p = points[ask] @ Ti[:3, :3].T + Ti[:3, 3]
            near = np.all((p >= bvh.lo[0]) & (p <= bvh.hi[0]), axis=1)     # outside the root box: outside the solid
            hit = np.zeros(len(p), bool)
            if near.any():
                if role not in self._fans:
                    self._fans[role] = winding_boundaries(v, f, bvh)
                hit[near] = winding_numbers(v, f, p[near], bvh=bvh, boundaries=self._fans[role]) > 0.5
            out[np.nonzero(ask)[0][hit]] = True
        return out

    def _nearest_bone_walls(self, pose, points, nodes):
        """Walls for nodes (k,) now at points (k, 3): the closest point of the nearest solid in `pose` — cranium,
        upper teeth, mandible, lower teeth; the teeth only for nodes they may wall (network.no_teeth) — (k, 3), its
        outward normal there (k, 3) — for a point outside (x - q)/|x - q|, for one the solid has moved into
        (q - x)/|q - x|, so that the wall puts it back out — which body carries it (k,) (0 the cranium, 1 the
        mandible, -1 none) and the distance (k,) m (negative inside)."""
        from ..geometry.proximity import closest_points

        best_q = np.zeros_like(points)
        best_n = np.zeros_like(points)
        best_d = np.full(len(points), np.inf)
        best_role = np.full(len(points), -1)
        best_inside = np.zeros(len(points), bool)
        for code, role in ((0, "cranium"), (1, "mandible"), (0, "teeth_upper"), (1, "teeth_lower")):
            if role not in self.head.parts:
                continue
            ask = np.arange(len(points))
            if role.startswith("teeth"):
                # Only where the teeth can be nearer than the bones found (or hold the node): exact pruning.
                ask = np.nonzero(self._teeth_reach(role, nodes, points, pose) < np.where(best_inside, 0.0, best_d))[0]
                if not len(ask):
                    continue
            v, f, bvh, vn = self._bone(role)
            T = pose.head["mandible"] if code == 1 else np.eye(4)
            Ti = invert_affine(T)
            p = points[ask] @ Ti[:3, :3].T + Ti[:3, 3]     # the query in the solid's rest place: one BVH for all poses
            q, d, fi = closest_points(v, f, p, bvh=bvh)
            # Inside or out: the side of the vertex normals interpolated at the closest point, which on an edge or a
            # corner is the mean of the faces' normals there (a pseudo-normal, Bærentzen & Aanæs 2005, in the
            # area-weighted form); the winding number would be exact, but costs a boundary pass per query.
            inside = np.sum((p - q) * _interpolate(v, f[fi], vn, q), axis=1) < 0
            with np.errstate(invalid="ignore", divide="ignore"):
                n = np.where(inside[:, None], q - p, p - q) / d[:, None]
            n = n @ invert_linear(T[:3, :3])
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            # A point inside a solid goes back out of that one, even where another's surface is nearer (teeth sit in
            # the bone); otherwise the nearest solid.
            nearer = np.where(inside == best_inside[ask], d < best_d[ask], inside)
            take = nearer & (d > 1e-9)
            at = ask[take]
            best_q[at] = (q @ T[:3, :3].T + T[:3, 3])[take]
            best_n[at] = n[take]
            best_d[at] = d[take]
            best_role[at] = code
            best_inside[at] = inside[take]
        return best_q, best_n, best_role, np.where(best_inside, -best_d, best_d)

    def _slid(self, idx, x):
        """Of nodes idx now at x (k, 3): those that slid more than WALL_REFRESH along their wall, or are behind it —
        their tangent plane no longer stands for the bone under them."""
        w, n = self._att.wall[idx], self._att.normal[idx]
        r = x - w
        along = np.sum(r * n, axis=1)
        tangential = np.linalg.norm(r - along[:, None] * n, axis=1)
        return (tangential > WALL_REFRESH) | (along < self.network.gap[idx] - 1e-9)

    def _refresh_walls(self, idx, x):
        """New walls for nodes idx (global) now at x (k, 3) from the nearest bone there. Returns how many."""
        if len(idx) == 0 or not self._has_bones:
            return 0
        wall, normal, role, _ = self._nearest_bone_walls(self.jaw, x, idx)
        ok = role >= 0
        idx = idx[ok]
        self._att.wall[idx], self._att.normal[idx] = wall[ok], normal[ok]
        self._att.pushed[idx] = True
        return len(idx)

    def _pulls(self, idx):
        """The zero-length springs of nodes idx: muscle and tissue shear summed into one (target (k, 3), k (k,))."""
        km = self._km[idx]
        ks = self.network.shear_stiffness[idx]
        kc = self._kc[idx]
        total = km + ks + kc
        with np.errstate(invalid="ignore", divide="ignore"):
            target = (km[:, None] * self._target[idx] + ks[:, None] * self._att.shear[idx]
                      + kc[:, None] * self._tc[idx]) / total[:, None]
        target = np.where(total[:, None] > 0, target, self.network.rest[idx])
        return target, total

    def _needed(self, include_unsettled):
        """(n,) bool: the nodes to simulate. The pulled and jaw-borne nodes grown by the margin, plus (dynamics) the
        simulated nodes still on their way back to rest — those without a margin of their own, or the region would
        creep outward frame by frame."""
        net = self.network
        need = np.zeros(net.n, bool)
        need[self._muscle_nodes] = True
        if self._sealing():
            assert self.lips is not None
            need[self.lips.nodes] = True
        if self._touching():
            assert self._teeth_contact is not None
            need[self._teeth_contact.nodes] = True
        jaw = self._has_mandible and not self.jaw.is_rest
        if jaw:
            need |= self._near_mandible | self._att.pushed
        if not self.economy:
            need[:] = True
        elif need.any():
            key = np.packbits(need).tobytes()
            if key not in self._grown:
                if len(self._grown) > 64:
                    self._grown.clear()
                # At least one edge ring, so that every needed node's springs end on simulated nodes where they can.
                self._grown[key] = net.grow(need, self.margin) | net.rings(need, 1)
            need = self._grown[key].copy()
        if jaw and self.economy:
            need |= net.rings(self._band, 1)
        if include_unsettled and len(self._active):
            self._sync()
            a = self._active
            moving = (np.linalg.norm(self._x[a] - net.rest[a], axis=1) > SETTLED_DISTANCE) | \
                     (np.linalg.norm(self._v[a], axis=1) > SETTLED_SPEED)
            need[a[moving]] = True
        return need & net.simulated

    def _update_region(self, need):
        grow = bool(np.any(need & ~self._mask))
        shrink = need.sum() < 0.5 * self._mask.sum()
        if grow or shrink or self._system is None and need.any():
            self._rebuild(need)
        elif self._system is not None:
            self._push_params()

    # The compact system ---------------------------------------------------------------------------------------------
    def _sync(self):
        """Copy the compact state back into the full arrays."""
        if self._system is not None and len(self._active):
            assert self._xs is not None and self._vs is not None  # made with the system
            self._x[self._active] = self._system.free(self._xs)
            self._v[self._active] = self._system.free(self._vs)

    def _rebuild(self, mask):
        self._sync()
        net = self.network
        active = np.nonzero(mask)[0]
        self._mask = mask.copy()
        self._active = active
        self.stats.active_nodes = int(len(active))
        self.stats.rebuilds += 1
        if len(active) == 0:
            self._system = None
            self._bound = math.inf
            return
        S = net.springs
        touch = mask[S[:, 0]] | mask[S[:, 1]]
        S = S[touch]
        ends = S.ravel()
        fixed = np.unique(ends[~mask[ends]])
        local = np.full(net.n, -1, np.int64)
        local[active] = np.arange(len(active))
        local[fixed] = len(active) + np.arange(len(fixed))
        self._system = System(len(active), self._x[fixed], local[S], net.stiffness[touch], net.rest_length[touch],
                              net.mass[active], self._att.anchor[active], net.tissue_stiffness[active],
                              net.tissue_rest[active], alpha=net.alpha, beta=net.beta, dtype=self.dtype)
        self._system.rest = net.rest[active]
        self._xs, self._vs = self._system.state(self._x[active], self._v[active])
        self._push_params()

    def _walls(self, idx):
        net = self.network
        n = self._att.normal[idx]
        gap = net.gap[idx]
        offset = np.where(gap <= NO_WALL_GAP, NO_WALL_GAP, np.sum(n * self._att.wall[idx], axis=1) + gap)
        return n, offset

    def _push_params(self):
        self._ensure_compiled()
        a = self._active
        s = self._system
        assert s is not None and self._xs is not None and self._vs is not None  # called with a system
        s.set_pulls(*self._pulls(a))
        s.set_anchors(self._att.anchor[a], *self._walls(a))
        # Walls that moved onto nodes push them out now, so that the frames themselves stay passive.
        s.project(self._xs, self._vs)
        self._bound = stability.network_step_limit(s, self.integrator)
        self.stats.step_bound_s = self._bound

    def _ensure_compiled(self):
        if not self._compiled:
            self.stats.compile_s += warm_up(self.dtype)
            self._compiled = True

    # Stepping -------------------------------------------------------------------------------------------------------
    def step(self, dt: float) -> np.ndarray:
        """Advance the skin by dt seconds (one guarded frame, sub-stepped as the stability bound requires).
        Returns the positions, (n, 3) float64 metres head frame."""
        dt = float(dt)
        if not dt > 0 or not math.isfinite(dt):
            raise MimeticError(f"engine: the time step must be a positive number of seconds, got {dt}")
        self.time += dt
        self.stats.frames += 1
        if self._system is None:
            return self.positions
        assert self._xs is not None and self._vs is not None  # made with the system
        self._ensure_compiled()
        t0 = time.perf_counter()
        sealing = self._sealing() or self._touching()
        if sealing:
            # The contact springs pull toward where the lips meet now (the midpoints move with the lips), and the
            # lower lip toward the incisal edges' point nearest to it now.
            self._sync()
            self._set_contact_springs(self._x)
            self._system.set_pulls(*self._pulls(self._active))
            self.stats.lip_contact_s += time.perf_counter() - t0
        report = self.guard.frame(self._system, self._xs, self._vs, dt, self.integrator, self._bound)
        if sealing:
            t1 = time.perf_counter()
            self._close_lips()
            self.stats.lip_contact_s += time.perf_counter() - t1
        self.stats.run_s += time.perf_counter() - t0
        self.stats.substeps += report.substeps
        self.stats.h_s = report.h
        self.stats.cg_iterations += report.cg_iterations
        if report.fallback:
            self.stats.fallbacks += 1
            self.stats.fallback_messages.append(self.guard.fallbacks[-1])
        if report.held:
            self.stats.held_frames += 1
        self.stats.fallback_messages.extend(report.notes)
        if self._has_bones:
            a = self._active
            x = self._system.free(self._xs)
            walled = np.nonzero(self._walled[a])[0]
            bad = self._slid(a[walled], x[walled])
            if self._has_teeth:
                # The teeth are thin and curved: a tangent plane stands for them only nearby, so a node that got into
                # them anyway gets a new wall (pointing back out) at the end of the frame. Only nodes that have moved
                # as far as their rest distance to the teeth can be in them: usually none or a few.
                bad |= self._inside_solid(self.jaw, x[walled], a[walled], bones=False)
            slid = walled[bad]
            if len(slid):
                self.stats.wall_refreshes += self._refresh_walls(a[slid], x[slid])
                self._system.set_walls(*self._walls(a))
                self._system.project(self._xs, self._vs)
        return self.positions

    def _close_lips(self):
        """The contacts' projections at the end of a frame (core.sim.lip_contact.LipContact.project, then
        core.sim.lip_teeth.LipTeeth.project), written back into the compact state."""
        if self._sealing():
            assert self.lips is not None
            self._project_contact(self.lips, lip_contact.closure(self._strength()))
        if self._touching():
            assert self._teeth_contact is not None
            self._project_contact(self._teeth_contact, lip_contact.closure(self._touch))

    def _project_contact(self, contact, share):
        if np.max(share) <= 0.0:
            return
        assert self._system is not None and self._xs is not None and self._vs is not None
        self._sync()
        nodes = contact.nodes
        if contact.project(self._x, self._v, share, self._mask):
            local = np.full(self.network.n, -1, np.int64)
            local[self._active] = np.arange(len(self._active))
            li = local[nodes]
            ok = li >= 0
            xf = self._xs[:3 * self._system.n_free].reshape(-1, 3)
            vf = self._vs[:3 * self._system.n_free].reshape(-1, 3)
            xf[li[ok]] = self._x[nodes[ok]]
            vf[li[ok]] = self._v[nodes[ok]]
            # The walls still hold: a lip pulled onto its partner is not pushed into bone or teeth.
            self._system.project(self._xs, self._vs)

    def advance(self, seconds: float) -> np.ndarray:
        """Advance by `seconds` in frames of 1/fps (the last one shorter). Returns the positions."""
        seconds = float(seconds)
        if seconds < 0 or not math.isfinite(seconds):
            raise MimeticError(f"engine: cannot advance by {seconds} s")
        frame = 1.0 / self.fps
        left = seconds
        while left > 1e-12:
            dt = min(frame, left)
            self.step(dt)
            left -= dt
        return self.positions

    @property
    def positions(self) -> np.ndarray:
        """(n, 3) float64 metres, head frame: the skin now."""
        self._sync()
        return self._x.copy()

    @property
    def velocities(self) -> np.ndarray:
        """(n, 3) float64 m/s."""
        self._sync()
        return self._v.copy()

    @property
    def active_nodes(self) -> np.ndarray:
        """(a,) int64 indices of the simulated skin vertices."""
        return self._active.copy()

    def reset(self) -> None:
        """Back to the rest pose, at rest, all parameters relaxed."""
        self._system = None
        self._active = np.zeros(0, np.int64)
        self._mask[:] = False
        self._x = self.network.rest.copy()
        self._v[:] = 0.0
        self._pushed_cache = None
        self.guard.release()
        self.time = 0.0
        self.set_params()

    # Static solve ---------------------------------------------------------------------------------------------------
    def static_solve(self, muscles: dict[str, Any] | None = None, jaw_rotation: float | None = None,
                     jaw_translation: float | None = None, tol: float = 1e-8, adopt: bool = False) -> np.ndarray:
        """The equilibrium skin for fixed parameters (None: the current ones), (n, 3) float64 metres head frame.

        Solved in float64 on the needed region (the rest of the skin at rest) by Newton's method on the spring
        energy (core.sim.integrators.System.equilibrium), started from the rest pose; nodes that slid off their walls'
        reach get walls from the bone under them and the solve is repeated (up to STATIC_WALL_ROUNDS). Its figures
        (residual_N, residual_rel, newton_iterations, cg_iterations, converged, wall_refreshes, unsettled_walls (nodes
        that still wanted a new wall when the rounds ran out; they are projected onto it), active_nodes, wall_s) land
        in stats.static. adopt=True makes the solution the engine's state (at rest) and
        the parameters current; otherwise the engine's state and parameters are left as they were.
        """
        p = self._params
        muscles = dict(p["muscles"] if muscles is None else (muscles or {}))
        jaw_rotation = p["jaw_rotation"] if jaw_rotation is None else jaw_rotation
        jaw_translation = p["jaw_translation"] if jaw_translation is None else jaw_translation
        saved = (self.jaw, self._target, self._km, self._muscle_nodes, self._att, self._seal, self._touch,
                 self._round, self._kc.copy(), self._tc.copy())
        t0 = time.perf_counter()
        try:
            x, info = self._solve_static(muscles, jaw_pose(self.head, jaw_rotation, jaw_translation), tol)
        finally:
            (self.jaw, self._target, self._km, self._muscle_nodes, self._att, self._seal, self._touch, self._round,
             self._kc, self._tc) = saved
        info["wall_s"] = time.perf_counter() - t0
        self.stats.static = info
        if adopt:
            self._system = None
            self._active = np.zeros(0, np.int64)
            self._mask[:] = False
            self._x, self._v = x.copy(), np.zeros_like(x)
            self.set_params(muscles, jaw_rotation, jaw_translation)
        return x

    def _solve_static(self, muscles, pose, tol):
        self.jaw = pose
        self._target, self._km, self._muscle_nodes = self._muscle_springs(muscles)
        self._seal = _contact_of(muscles, LIP_SEAL)
        self._touch = _contact_of(muscles, LIP_TEETH)
        self._round = _contact_of(muscles, LIP_ROUND)
        self._set_contact_springs(self.network.rest)
        self._att = self._attachments(pose, self.network.rest, reuse=False)
        need = self._needed(include_unsettled=False)
        net = self.network
        x = net.rest.copy()
        idx = np.nonzero(need)[0]
        info = {"residual_N": 0.0, "residual_rel": 0.0, "newton_iterations": 0, "cg_iterations": 0,
                "contacts": 0, "converged": True}
        if len(idx):
            self._ensure_compiled()
            S = net.springs
            touch = need[S[:, 0]] | need[S[:, 1]]
            ends = S[touch].ravel()
            fixed = np.unique(ends[~need[ends]])
            local = np.full(net.n, -1, np.int64)
            local[idx] = np.arange(len(idx))
            local[fixed] = len(idx) + np.arange(len(fixed))
            system = System(len(idx), net.rest[fixed], local[S[touch]], net.stiffness[touch], net.rest_length[touch],
                            net.mass[idx], self._att.anchor[idx], net.tissue_stiffness[idx], net.tissue_rest[idx],
                            alpha=net.alpha, beta=net.beta, dtype=np.float64)
            system.set_pulls(*self._pulls(idx))
            system.set_walls(*self._walls(idx))
            # From the rest pose: it reaches the same minimum as the dynamics (a start with the jaw-weighted skin
            # already moved lands in a higher local minimum behind the jaw angle).
            xs, vs = system.state(net.rest[idx])
            system.project(xs, vs)
            refreshed = 0
            unsettled = 0
            for r in range(STATIC_WALL_ROUNDS):
                info = system.equilibrium(xs, tol=tol)
                if not self._has_bones:
                    break
                # Nodes that slid off their tangent plane's reach, or into bone elsewhere: new walls, solve again.
                xf = system.free(xs)
                w = self._walled[idx]
                bad = np.zeros(len(idx), bool)
                bad[w] = self._slid(idx[w], xf[w]) | self._inside_solid(pose, xf[w], idx[w])
                if not bad.any():
                    break
                if r == STATIC_WALL_ROUNDS - 1:
                    # Out of rounds: the last walls only project (off balance by a little, but out of the bone and
                    # the teeth); the report says how many nodes that was.
                    unsettled = int(bad.sum())
                refreshed += self._refresh_walls(idx[bad], xf[bad])
                system.set_walls(*self._walls(idx))
                system.project(xs, vs)
            x[idx] = system.free(xs)
            if self._sealing() or self._touching():
                # The contacts' targets follow the solution: found again and solved again, then the projections
                # close what is left (as at the end of a frame).
                for _ in range(STATIC_SEAL_ROUNDS):
                    self._set_contact_springs(x)
                    system.set_pulls(*self._pulls(idx))
                    info = system.equilibrium(xs, tol=tol)
                    system.project(xs, vs)
                    x[idx] = system.free(xs)
                shares = ((self.lips, lip_contact.closure(self._strength()) if self._sealing() else 0.0),
                          (self._teeth_contact, lip_contact.closure(self._touch) if self._touching() else 0.0))
                for contact, share in shares:
                    if contact is None or np.max(share) <= 0.0:
                        continue
                    if contact.project(x, np.zeros_like(x), share, need):
                        xf = xs[:3 * system.n_free].reshape(-1, 3)
                        xf[:] = x[idx]
                        system.project(xs, vs)
                        x[idx] = system.free(xs)
            info["wall_refreshes"] = refreshed
            info["unsettled_walls"] = unsettled
        info["active_nodes"] = int(len(idx))
        return x, info


def _interpolate(vertices, tri, vertex_values, points):
    """Barycentric interpolation at points (k, 3) in triangles tri (k, 3) of per-vertex (k, 3) values."""
    a, b, c = vertices[tri[:, 0]], vertices[tri[:, 1]], vertices[tri[:, 2]]
    v0, v1, v2 = b - a, c - a, points - a
    d00, d01, d11 = np.sum(v0 * v0, 1), np.sum(v0 * v1, 1), np.sum(v1 * v1, 1)
    d20, d21 = np.sum(v2 * v0, 1), np.sum(v2 * v1, 1)
    den = np.where(np.abs(d00 * d11 - d01 * d01) > 0, d00 * d11 - d01 * d01, 1.0)
    wb = np.clip((d11 * d20 - d01 * d21) / den, 0, 1)
    wc = np.clip((d00 * d21 - d01 * d20) / den, 0, 1)
    wa = np.clip(1 - wb - wc, 0, 1)
    return (wa[:, None] * vertex_values[tri[:, 0]] + wb[:, None] * vertex_values[tri[:, 1]]
            + wc[:, None] * vertex_values[tri[:, 2]])


def _contact_of(muscles, key):
    """A contact's value in a muscles dict (a key of CONTACT_KEYS, default 0), checked: a number in [0, 1]; below
    CONTACT_FLOOR it is 0 (off)."""
    value = muscles.get(key, 0.0)
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise MimeticError(f"engine: '{key}' must be a number in [0, 1], got {value!r}") from None
    if not (math.isfinite(out) and -1e-9 <= out <= 1.0 + 1e-9):
        raise MimeticError(f"engine: '{key}' must be in [0, 1], got {out:g}")
    return min(out, 1.0) if out >= CONTACT_FLOOR else 0.0


def _nonzero(value):
    """Whether a muscle parameter value (a number, a sequence or a dict of numbers) is anything but zero."""
    if isinstance(value, dict):
        return any(_nonzero(v) for v in value.values())
    try:
        return bool(np.any(np.asarray(value, float) != 0))
    except (TypeError, ValueError):
        return True
