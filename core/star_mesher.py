"""Meshing of implicit surfaces that are star-shaped about a centre, with graded, well-shaped triangles.

A geodesic sphere is cast onto the surface along rays from the centre (outermost crossing), then relaxed: edge
springs pull every edge toward a length proportional to a sizing field, vertices move in the tangent plane and are
cast back onto the surface. Springs at equal rest length make near-equilateral triangles; a graded sizing field gives
finer triangles where features need them (paper §3.1: similar edge lengths, finer mesh at eyes and mouth).
"""

import numpy as np

from .geodesic import geodesic_sphere
from .mesh import edges_with_counts, vertex_normals


def trace_outermost(sdf, origin, directions, r_max, r_start=None, tol=2e-6, max_steps=300):
    """Outermost root of sdf along rays origin + r·direction.

    sdf: callable (n, 3) metres -> (n,) signed distance (negative inside). origin: (3,) or (n, 3) metres.
    directions: (n, 3) unit.
    r_start: optional (n,) radii just outside the expected root (from a previous pass) to save steps; any ray found
    inside there restarts from r_max, which is outside everything. Returns (n,) radii, metres.
    """
    d = np.asarray(directions, float)
    n = len(d)
    o = np.broadcast_to(np.asarray(origin, float), d.shape)
    r = np.full(n, float(r_max)) if r_start is None else np.minimum(np.asarray(r_start, float), r_max)
    f = sdf(o + r[:, None] * d)
    restart = f <= 0
    r[restart] = r_max
    if restart.any():
        f[restart] = sdf(o[restart] + r[restart, None] * d[restart])
    r_out = r.copy()           # last radius known to be outside
    r_in = np.full(n, -1.0)    # a radius known to be inside (-1: none yet)
    active = np.abs(f) > tol
    for _ in range(max_steps):
        if not active.any():
            break
        idx = np.nonzero(active)[0]
        fi = f[idx]
        out = fi > 0
        r_out[idx[out]] = r[idx[out]]
        r_in[idx[~out]] = r[idx[~out]]
        # Sphere tracing while outside; bisection once the root is bracketed. The step is damped because blends
        # and offsets make the field only approximately a distance.
        bracketed = r_in[idx] >= 0
        step = np.where(bracketed, 0.5 * (r_out[idx] + r_in[idx]) - r[idx], -0.9 * np.maximum(fi, tol))
        r[idx] = np.maximum(r[idx] + step, 0.0)
        f[idx] = sdf(o[idx] + r[idx, None] * d[idx])
        done = (np.abs(f[idx]) <= tol) | (bracketed & (r_out[idx] - r_in[idx] < tol))
        active[idx[done]] = False
    return r


def relax(vertices, faces, project, sizing, iterations=30, pinned=None, step=0.45):
    """Tangential spring relaxation toward edge lengths proportional to sizing, keeping vertices on the surface.

    vertices: (n, 3) metres, on the surface. project: callable (n, 3) -> (n, 3) points moved onto the surface.
    sizing: callable (k, 3) -> (k,) relative target edge length (any scale). pinned: optional (n,) bool, kept fixed.
    Returns new (n, 3) vertices.
    """
    v = vertices.copy()
    e, _ = edges_with_counts(faces)
    a, b = e[:, 0], e[:, 1]
    deg = np.bincount(np.concatenate([a, b]), minlength=len(v)).astype(float)
    free = np.ones(len(v), bool) if pinned is None else ~pinned
    for _ in range(iterations):
        vec = v[b] - v[a]
        length = np.maximum(np.linalg.norm(vec, axis=1), 1e-12)
        h = sizing(0.5 * (v[a] + v[b]))
        target = h * (length.sum() / h.sum())
        # Positive when the edge is too long: both ends move toward each other.
        pull = ((length - target) / length)[:, None] * vec
        disp = np.zeros_like(v)
        np.add.at(disp, a, pull)
        np.add.at(disp, b, -pull)
        disp *= (step / deg)[:, None] * 0.5
        nrm = vertex_normals(v, faces)
        disp -= np.sum(disp * nrm, axis=1, keepdims=True) * nrm
        moved = v + disp
        moved[free] = project(moved[free])
        v[free] = moved[free]
    return v


def mesh_star_surface(sdf, center, frequency, sizing, r_max, iterations=40):
    """Mesh the star-shaped surface sdf = 0 about center with a geodesic sphere of the given frequency.

    Returns vertices (10n²+2, 3) metres and faces (20n², 3) int32, outward counter-clockwise.
    """
    center = np.asarray(center, float)
    dirs, faces = geodesic_sphere(frequency)
    r = trace_outermost(sdf, center, dirs, r_max)
    v = center + r[:, None] * dirs
    def project(p):
        d = p - center
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        rr = trace_outermost(sdf, center, d, r_max, r_start=np.linalg.norm(p - center, axis=1) + 0.004)
        return center + rr[:, None] * d

    v = relax(v, faces, project, sizing, iterations=iterations)
    return v, faces
