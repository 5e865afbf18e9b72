"""One texture atlas on the head's UV layout from calibrated photos (paper §3.2, issue 13 item 4).

The paper binds each vertex to the one photo that shows it best and interpolates photo coordinates across a
triangle; seams between photos then show wherever two neighbours took different photos. Here each texel of the atlas
is baked on its own and the photos are blended:

1. Raster: every texel centre inside a UV triangle gets its 3-D point and smooth normal (barycentric); texels up to
   GUTTER_PX outside a chart take the nearest triangle's clamped barycentrics, so a renderer's bilinear lookup at a
   chart's edge reads real colour, not the fill.
2. Per photo: a texel counts when the photo saw its point (the z-buffer test of core.texture.visibility, at the
   photo's resolution up to DEPTH_RASTER_MAX) and is weighted by (cos(theta) f / z) ** SHARPNESS - the texel density
   the photo gives the surface there (the binding's score), sharpened so that the best view dominates and the others
   only fill in around it - times a feather that falls toward zero within FEATHER_FRACTION of the photo's longer
   side of any depth edge (a silhouette or an occlusion boundary: where a small registration error lands on the
   background or on the occluder) and of the image border, to a small floor that lets a texel only this photo saw
   keep its colour, and to zero on the edge's last pixels. sharpness=None is the paper's rule: each texel takes
   only the best photo (winner take all; kept for comparison).
3. Colour levelling: photos of one face differ in exposure and white balance. A per-photo, per-channel gain is
   solved in log space from the texels two photos both weight well, by least squares over all pairs with the
   weighted mean log gain held at zero (so the atlas keeps the photos' overall exposure).
4. Blend in linear light (sRGB decoded), the gains applied, encoded back to sRGB.
5. Holes - texels of the layout no photo saw (inside the lips, behind the ears, under the chin) and everything
   outside the charts - are filled by pull-push (Gortler et al. 1996, "The Lumigraph", §3.5: a pyramid of
   weighted averages pulled down and pushed back up), smooth from the surrounding colour and linear in the texels.

Image conventions: photos are (h, w, 3) arrays, row 0 at the top (as files store them), sRGB, uint8, uint16 or float
in [0, 1]; a photo's pixel (i, j) covers [i, i + 1] x [j, j + 1] in the camera's pixel coordinates (core.texture.
calibration). The atlas is (res, res, 3) float32 sRGB in [0, 1] with row 0 at v = 0 (the bottom, as Blender's
image pixels are stored); flip its rows to write it to a file.
"""

import math
import time
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..geometry.mesh import vertex_normals
from ..geometry.proximity import run_in_threads
from ..jit import LazyKernels
from .calibration import PhotoCamera
from .visibility import DEPTH_TOLERANCE_M, MIN_COSINE, SLANT_PIXELS, depth_buffer

_kernel = LazyKernels(globals())

DEFAULT_RESOLUTION = 2048
# Texels this far (texel units) outside a chart still get photo colour (the bleed margin).
GUTTER_PX = 2.0
# The blend's exponent on the texel-density score, and the feather's width as a fraction of the photo's longer side.
SHARPNESS = 4.0
FEATHER_FRACTION = 0.02
# A depth step larger than this (relative to the depth) between neighbouring raster pixels is an edge the feather
# keeps away from.
DEPTH_EDGE = 0.03
# The feather is 0 within EDGE_PX raster pixels of an edge and at least FEATHER_FLOOR beyond.
EDGE_PX = 1.5
FEATHER_FLOOR = 1e-3
# The z-buffer's resolution: the photo's own up to this many pixels on the longer side.
DEPTH_RASTER_MAX = 2048
# A pair of photos takes part in the levelling where each has at least this share of the pair's weight, and only when
# they share at least LEVEL_MIN_TEXELS such texels; the levelling looks at about LEVEL_SAMPLES texels.
LEVEL_SHARE = 0.2
LEVEL_MIN_TEXELS = 200
LEVEL_SAMPLES = 200_000
# Largest atlas side, and largest photo (pixels) the bake accepts.
MAX_RESOLUTION = 16384
MAX_PHOTO_PIXELS = 100_000_000


class Atlas(NamedTuple):
    """image: (res, res, 3) float32 sRGB in [0, 1], row 0 at v = 0. covered: (res, res) bool, the texels of the
    layout some photo saw (the rest of the layout was filled). report: texels (of the layout), covered_fraction,
    filled_texels, gains (per photo, per channel), per_photo [{photo, texels: where it weighs most, share}],
    seconds and its split (raster_s, photos_s, levelling_s, fill_s)."""

    image: np.ndarray
    covered: np.ndarray
    report: dict[str, Any]


# --- kernels --------------------------------------------------------------------------------------------------------

@_kernel
def _uv_raster(uvpx, gutter, res):
    """Rasterise UV triangles uvpx (m, 3, 2) in texel units: per texel the face (-1: none), the barycentrics (clamped
    onto the triangle for gutter texels) and the distance outside the triangle (0 inside, up to gutter)."""
    face = np.full((res, res), -1, np.int32)
    bary = np.zeros((res, res, 3), np.float32)
    dist = np.full((res, res), np.inf, np.float32)
    for f in range(uvpx.shape[0]):
        x0, y0 = uvpx[f, 0, 0], uvpx[f, 0, 1]
        x1, y1 = uvpx[f, 1, 0], uvpx[f, 1, 1]
        x2, y2 = uvpx[f, 2, 0], uvpx[f, 2, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if not abs(area) > 1e-12:
            continue
        # Edge lengths opposite each corner turn a negative barycentric into a distance from that edge's line.
        l0 = math.sqrt((x2 - x1) ** 2 + (y2 - y1) ** 2)
        l1 = math.sqrt((x0 - x2) ** 2 + (y0 - y2) ** 2)
        l2 = math.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2)
        h0, h1, h2 = abs(area) / l0, abs(area) / l1, abs(area) / l2
        lo_x = max(int(math.floor(min(x0, x1, x2) - gutter)), 0)
        hi_x = min(int(math.ceil(max(x0, x1, x2) + gutter)), res - 1)
        lo_y = max(int(math.floor(min(y0, y1, y2) - gutter)), 0)
        hi_y = min(int(math.ceil(max(y0, y1, y2) + gutter)), res - 1)
        for j in range(lo_y, hi_y + 1):
            py = j + 0.5
            for i in range(lo_x, hi_x + 1):
                px = i + 0.5
                w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
                w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
                w2 = 1.0 - w0 - w1
                d = max(-w0 * h0, -w1 * h1, -w2 * h2, 0.0)
                if d > gutter or d >= dist[j, i]:
                    continue
                if d > 0.0:
                    w0, w1, w2 = max(w0, 0.0), max(w1, 0.0), max(w2, 0.0)
                    s = w0 + w1 + w2
                    w0, w1, w2 = w0 / s, w1 / s, w2 / s
                face[j, i] = f
                bary[j, i, 0], bary[j, i, 1], bary[j, i, 2] = w0, w1, w2
                dist[j, i] = d
    return face, bary, dist


@_kernel
def _texel_geometry(face, bary, dist, V, F, N):
    """The k texels the raster reached: their flat indices (k,), whether each lies inside a triangle (k,) bool, and
    their 3-D points (k, 3) float64 m and unit normals (k, 3) float32."""
    res = face.shape[0]
    k = 0
    for j in range(res):
        for i in range(res):
            if face[j, i] >= 0:
                k += 1
    flat = np.empty(k, np.int64)
    inside = np.empty(k, np.bool_)
    P = np.empty((k, 3))
    Nt = np.empty((k, 3), np.float32)
    t = -1
    for j in range(res):
        for i in range(res):
            f = face[j, i]
            if f < 0:
                continue
            t += 1
            flat[t] = j * res + i
            inside[t] = dist[j, i] == 0.0
            a, b, c = F[f, 0], F[f, 1], F[f, 2]
            w0, w1, w2 = bary[j, i, 0], bary[j, i, 1], bary[j, i, 2]
            for d in range(3):
                P[t, d] = w0 * V[a, d] + w1 * V[b, d] + w2 * V[c, d]
            nx = w0 * N[a, 0] + w1 * N[b, 0] + w2 * N[c, 0]
            ny = w0 * N[a, 1] + w1 * N[b, 1] + w2 * N[c, 1]
            nz = w0 * N[a, 2] + w1 * N[b, 2] + w2 * N[c, 2]
            ln = math.sqrt(nx * nx + ny * ny + nz * nz)
            if ln > 0.0:
                nx, ny, nz = nx / ln, ny / ln, nz / ln
            Nt[t, 0], Nt[t, 1], Nt[t, 2] = nx, ny, nz
    return flat, inside, P, Nt


@_kernel
def _compose(flat, total, wsum, res):
    """The linear atlas (res, res, 3) float32 from the texels' sums, and which texels some photo saw (res, res)."""
    out = np.zeros((res, res, 3), np.float32)
    known = np.zeros((res, res), np.bool_)
    for t in range(flat.shape[0]):
        if wsum[t] > 0.0:
            j, i = flat[t] // res, flat[t] % res
            known[j, i] = True
            for ch in range(3):
                out[j, i, ch] = total[t, ch] / wsum[t]
    return out, known


@_kernel
def _encode_srgb(x, lut):
    """Elementwise through lut (q,) float32, the encoding at q evenly spaced linear values over [0, 1] (a copy of
    x, any shape, float32)."""
    out = np.empty(x.size, np.float32)
    flat = x.ravel()
    top = lut.shape[0] - 1
    for i in range(flat.size):
        v = min(max(flat[i], 0.0), 1.0) * top
        k = min(int(v), top - 1)
        a = v - k
        out[i] = (1.0 - a) * lut[k] + a * lut[k + 1]
    return out.reshape(x.shape)


@_kernel
def _photo_samples(lo, hi, P, Nt, photo, K, R, T, zbuf, zscale, feather, sharpness, score_scale, flat_tol, slant_px,
                   min_cos, colour, weight):
    """Per texel (P (k, 3) m, Nt (k, 3)): the photo's linear colour (bilinear, into colour (k, 3)) and its weight
    (module docstring, into weight (k,); 0 where the photo did not see the point). The score is divided by
    score_scale (px per metre; it keeps the power within float32). sharpness < 0: the raw score. Texels [lo, hi)
    only (core.geometry.proximity.run_in_threads)."""
    h, w = photo.shape[0], photo.shape[1]
    zh, zw = zbuf.shape[0], zbuf.shape[1]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # The camera centre in the head frame: -R^T T.
    ox = -(R[0, 0] * T[0] + R[1, 0] * T[1] + R[2, 0] * T[2])
    oy = -(R[0, 1] * T[0] + R[1, 1] * T[1] + R[2, 1] * T[2])
    oz = -(R[0, 2] * T[0] + R[1, 2] * T[1] + R[2, 2] * T[2])
    for t in range(lo, hi):
        weight[t] = 0.0
        x, y, z = P[t, 0], P[t, 1], P[t, 2]
        cz = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + T[2]
        if cz <= 0.0:
            continue
        cxx = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + T[0]
        cyy = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + T[1]
        u = fx * cxx / cz + cx
        v = fy * cyy / cz + cy
        if not (u >= 0.0 and u < w and v >= 0.0 and v < h):
            continue
        dx, dy, dz = ox - x, oy - y, oz - z
        dl = math.sqrt(dx * dx + dy * dy + dz * dz)
        cos = (Nt[t, 0] * dx + Nt[t, 1] * dy + Nt[t, 2] * dz) / dl
        if cos <= 0.0:
            continue
        zi = min(int(u * zscale), zw - 1)
        zj = min(int(v * zscale), zh - 1)
        # core.texture.visibility.depth_tolerance, per texel.
        slant = math.sqrt(max(1.0 - cos * cos, 0.0)) / max(cos, min_cos)
        tol = flat_tol + slant_px * cz / (fx * zscale) * slant
        if cz > zbuf[zj, zi] + tol:
            continue
        fe = feather[zj, zi]
        if fe <= 0.0:
            continue
        score = cos * fx / cz / score_scale
        weight[t] = fe * (score ** sharpness if sharpness >= 0.0 else score)
        # Bilinear, pixel centres at i + 0.5.
        su = min(max(u - 0.5, 0.0), w - 1.0)
        sv = min(max(v - 0.5, 0.0), h - 1.0)
        i0 = min(int(su), w - 2) if w > 1 else 0
        j0 = min(int(sv), h - 2) if h > 1 else 0
        i1 = min(i0 + 1, w - 1)
        j1 = min(j0 + 1, h - 1)
        au = su - i0
        av = sv - j0
        for ch in range(3):
            top = (1.0 - au) * photo[j0, i0, ch] + au * photo[j0, i1, ch]
            bottom = (1.0 - au) * photo[j1, i0, ch] + au * photo[j1, i1, ch]
            colour[t, ch] = (1.0 - av) * top + av * bottom


@_kernel
def _accumulate(lo, hi, colour, weight, gain, total, wsum, best, best_w, photo_id, winner_only):
    """Add one photo's weighted, levelled colour to the running sums (or keep it where it beats the best so far),
    texels [lo, hi)."""
    for t in range(lo, hi):
        wt = weight[t]
        if wt <= 0.0:
            continue
        if wt > best_w[t]:
            best_w[t] = wt
            best[t] = photo_id
            if winner_only:
                for ch in range(3):
                    total[t, ch] = gain[ch] * colour[t, ch]
                wsum[t] = 1.0
        if not winner_only:
            for ch in range(3):
                total[t, ch] += wt * gain[ch] * colour[t, ch]
            wsum[t] += wt


# --- colour ---------------------------------------------------------------------------------------------------------

def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB-encoded values (any shape, float in [0, 1]) to linear light (IEC 61966-2-1), float32."""
    x = np.asarray(x, np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear light (any shape, float, clipped to [0, 1]) to sRGB-encoded values (IEC 61966-2-1), float32 (through a
    linearly interpolated table of 2^16 entries: within 1e-6 of the formula)."""
    _kernel.compile()
    return _encode_srgb(np.ascontiguousarray(x, np.float32), _SRGB_TABLE)


def _srgb_formula(x):
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.maximum(x, 0.0) ** (1.0 / 2.4) - 0.055)


_SRGB_TABLE = _srgb_formula(np.linspace(0.0, 1.0, 65536)).astype(np.float32)


def photo_linear(photo: npt.ArrayLike, name: str = "photo") -> np.ndarray:
    """A photo (h, w, 3) (or (h, w) grey, or (h, w, 4) with alpha, dropped) of uint8, uint16 or float sRGB in [0, 1]
    as (h, w, 3) float32 linear light. Raises MimeticError naming the photo when it is not an image."""
    a = np.asarray(photo)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] < 2 or a.shape[1] < 2:
        raise MimeticError(f"{name}: not an RGB image (array of shape {a.shape}; expected (height, width, 3))")
    if a.shape[0] * a.shape[1] > MAX_PHOTO_PIXELS:
        raise MimeticError(f"{name}: {a.shape[1]} x {a.shape[0]} px is more than the {MAX_PHOTO_PIXELS // 10**6} "
                           f"megapixels the bake takes; scale the photo down (its camera scales with it)")
    a = a[:, :, :3]
    if a.dtype == np.uint8:
        lut = srgb_to_linear(np.arange(256, dtype=np.float32) / 255.0)
        return lut[a]
    if a.dtype == np.uint16:
        return srgb_to_linear(a.astype(np.float32) / 65535.0)
    if np.issubdtype(a.dtype, np.floating):
        if not np.isfinite(a).all():
            raise MimeticError(f"{name}: the image has non-finite pixel values")
        return srgb_to_linear(np.clip(a, 0.0, 1.0))
    raise MimeticError(f"{name}: pixel type {a.dtype} is not an image's (uint8, uint16 or float)")


def level_gains(colours: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    """Per-photo, per-channel gains that make the photos agree (module docstring, step 3).

    colours: (s, p, 3) float32 linear colour of s texels in each of p photos; weights: (s, p) float32 (0: not seen).
    Returns gains (p, 3) float64 and a report: pairs used [{photos (i, j), texels, ratio (3,)}], and the residual
    (RMS of the log-ratio misfit after levelling, per channel).
    """
    s, p = weights.shape
    total = weights.sum(axis=1)
    share = np.divide(weights, total[:, None], out=np.zeros_like(weights), where=total[:, None] > 0)
    logc = np.log(np.maximum(colours, 1e-4))
    rows, rhs, wts, pairs = [], [], [], []
    for i in range(p):
        for j in range(i + 1, p):
            both = (share[:, i] >= LEVEL_SHARE) & (share[:, j] >= LEVEL_SHARE)
            # Very dark texels carry little but noise in log space.
            both &= (colours[:, i].min(axis=1) > 0.01) & (colours[:, j].min(axis=1) > 0.01)
            n = int(both.sum())
            if n < LEVEL_MIN_TEXELS:
                continue
            # gain_i * c_i = gain_j * c_j: log g_i - log g_j = median(log c_j - log c_i) (the median: robust to the
            # texels one photo sees through a highlight or a slightly misregistered edge).
            d = np.median(logc[both, j] - logc[both, i], axis=0)
            row = np.zeros(p)
            row[i], row[j] = 1.0, -1.0
            rows.append(row)
            rhs.append(d)
            wts.append(math.sqrt(n))
            pairs.append({"photos": (i, j), "texels": n, "ratio": np.exp(d).tolist()})
    gains = np.ones((p, 3))
    if not rows:
        return gains, {"pairs": [], "residual": [0.0, 0.0, 0.0]}
    A = np.array(rows) * np.array(wts)[:, None]
    b = np.array(rhs) * np.array(wts)[:, None]
    # Gauge: the photos' log gains weighted by their coverage sum to zero.
    cover = (weights > 0).sum(axis=0).astype(np.float64)
    gauge = cover / max(cover.sum(), 1.0)
    A = np.vstack([A, gauge * 10.0 * max(wts)])
    b = np.vstack([b, np.zeros((1, 3))])
    # Photos that overlap no other keep gain 1 (the gauge row alone would move them).
    linked = np.zeros(p, bool)
    for pair in pairs:
        linked[list(pair["photos"])] = True
    if linked.sum() < 2:
        return gains, {"pairs": pairs, "residual": [0.0, 0.0, 0.0]}
    sol, *_ = np.linalg.lstsq(A[:, linked], b, rcond=None)
    gains[linked] = np.exp(sol)
    misfit = A[:-1, linked] @ sol - b[:-1]
    residual = np.sqrt(np.mean((misfit / np.array(wts)[:, None]) ** 2, axis=0))
    return gains, {"pairs": pairs, "residual": residual.tolist()}


def fill_holes(image: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Pull-push hole filling (module docstring, step 5): image (h, w, c) float32 with known (h, w) bool; returns a
    copy where the unknown texels take a smooth blend of the known colour around them (unchanged when all or none
    are known)."""
    if known.all() or not known.any():
        return image.copy()
    _kernel.compile()
    c = np.ascontiguousarray(image, np.float32) * known[:, :, None]
    w = known.astype(np.float32)
    levels = [(c, w)]
    while w.shape[0] > 1 or w.shape[1] > 1:
        c, w = _pull(c, w)
        levels.append((c, w))
    filled = levels[-1][0]
    for c, w in reversed(levels[:-1]):
        filled = _push(c, w, filled)
    out = np.ascontiguousarray(image, np.float32).copy()
    out[~known] = filled[~known]
    return out


@_kernel
def _pull(c, w):
    """One level down the pyramid: 2 x 2 blocks (the last row / column alone when odd), colour the weighted mean,
    weight the sum capped at 1."""
    h, wd, nc = c.shape
    ph, pw = (h + 1) // 2, (wd + 1) // 2
    oc = np.zeros((ph, pw, nc), np.float32)
    ow = np.zeros((ph, pw), np.float32)
    for j in range(h):
        for i in range(wd):
            wt = w[j, i]
            if wt <= 0.0:
                continue
            ow[j // 2, i // 2] += wt
            for ch in range(nc):
                oc[j // 2, i // 2, ch] += wt * c[j, i, ch]
    for j in range(ph):
        for i in range(pw):
            if ow[j, i] > 0.0:
                for ch in range(nc):
                    oc[j, i, ch] /= ow[j, i]
                ow[j, i] = min(ow[j, i], 1.0)
    return oc, ow


@_kernel
def _push(c, w, coarse):
    """One level up: each texel keeps its own colour by its weight and takes the rest from the coarser level,
    read bilinearly (texel centres aligned as _pull made them)."""
    h, wd, nc = c.shape
    sh, sw = coarse.shape[0], coarse.shape[1]
    out = np.empty((h, wd, nc), np.float32)
    for j in range(h):
        y = min(max((j + 0.5) / 2.0 - 0.5, 0.0), sh - 1.0)
        y0 = min(int(y), max(sh - 2, 0))
        y1 = min(y0 + 1, sh - 1)
        ay = y - y0
        for i in range(wd):
            x = min(max((i + 0.5) / 2.0 - 0.5, 0.0), sw - 1.0)
            x0 = min(int(x), max(sw - 2, 0))
            x1 = min(x0 + 1, sw - 1)
            ax = x - x0
            wt = w[j, i]
            for ch in range(nc):
                up = ((1.0 - ay) * ((1.0 - ax) * coarse[y0, x0, ch] + ax * coarse[y0, x1, ch])
                      + ay * ((1.0 - ax) * coarse[y1, x0, ch] + ax * coarse[y1, x1, ch]))
                out[j, i, ch] = wt * c[j, i, ch] + (1.0 - wt) * up
    return out


# --- the bake -------------------------------------------------------------------------------------------------------

def _feather(zbuf, width_px):
    """(h, w) float32 in [0, 1]: 0 at depth edges, silhouettes and the raster border, rising to 1 over width_px
    raster pixels (smoothstep)."""
    import cv2

    finite = np.isfinite(zbuf)
    z = np.where(finite, zbuf, 0.0)
    edge = ~finite
    for axis in (0, 1):
        a = np.take(z, np.arange(1, z.shape[axis]), axis=axis)
        b = np.take(z, np.arange(z.shape[axis] - 1), axis=axis)
        fa = np.take(finite, np.arange(1, z.shape[axis]), axis=axis)
        fb = np.take(finite, np.arange(z.shape[axis] - 1), axis=axis)
        jump = (fa != fb) | (fa & fb & (np.abs(a - b) > DEPTH_EDGE * np.maximum(a, b)))
        if axis == 0:
            edge[1:] |= jump
            edge[:-1] |= jump
        else:
            edge[:, 1:] |= jump
            edge[:, :-1] |= jump
    edge[0, :] = edge[-1, :] = True
    edge[:, 0] = edge[:, -1] = True
    dist = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 3)
    t = np.clip(dist / max(width_px, 1e-6), 0.0, 1.0)
    # Past the first pixels (where a bilinear read mixes in what lies across the edge) a floor: a texel only this
    # photo saw keeps its colour rather than being filled, and any photo that sees it from farther in outweighs it.
    return np.where(dist > EDGE_PX, np.maximum(t * t * (3.0 - 2.0 * t), FEATHER_FLOOR), 0.0).astype(np.float32)


class PhotoView(NamedTuple):
    """What the bake keeps of one photo's camera over the mesh: zbuf (h, w) float64 depths m (inf: no surface),
    zscale (raster px per photo px), feather (h, w) float32 in [0, 1]."""

    zbuf: np.ndarray
    zscale: float
    feather: np.ndarray


def photo_view(vertices: np.ndarray, faces: np.ndarray, camera: PhotoCamera) -> PhotoView:
    """The z-buffer (core.texture.visibility.depth_buffer, at the photo's resolution up to DEPTH_RASTER_MAX) and the
    feather (module docstring, step 2) of the mesh (vertices (n, 3) m, faces (m, 3)) seen by `camera`."""
    side = max(camera.image_size)
    zbuf, zscale = depth_buffer(vertices, faces, camera, raster_side=min(side, DEPTH_RASTER_MAX))
    return PhotoView(zbuf, zscale, _feather(zbuf, FEATHER_FRACTION * side * zscale))


def score_unit(vertices: np.ndarray, cameras: list[PhotoCamera]) -> float:
    """The texel-density score (px per metre) of the best camera at the mesh's centre: scores are divided by it."""
    centre = np.asarray(vertices, np.float64).mean(axis=0)
    return max(c.focal_px / max(float(np.linalg.norm(c.centre - centre)), 1e-6) for c in cameras)


def sample_photo(points: np.ndarray, normals: np.ndarray, photo: np.ndarray, camera: PhotoCamera, view: PhotoView,
                 score_scale: float, sharpness: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """One photo read at surface points (k, 3) float64 m with unit normals (k, 3): linear colour (k, 3) float32
    (bilinear) and weight (k,) float32 (module docstring, step 2; 0 where the photo did not see the point).
    photo: (h, w, 3) float32 linear (photo_linear). score_scale: score_unit's."""
    _kernel.compile()
    P = np.ascontiguousarray(points, np.float64)
    N = np.ascontiguousarray(normals, np.float32)
    colour = np.zeros((len(P), 3), np.float32)
    weight = np.zeros(len(P), np.float32)
    run_in_threads(_photo_samples, len(P), P, N, photo, camera.K, camera.rotation, camera.translation, view.zbuf,
                   view.zscale, view.feather, float(sharpness), float(score_scale), DEPTH_TOLERANCE_M, SLANT_PIXELS,
                   MIN_COSINE, colour, weight)
    return colour, weight


def texel_geometry(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                   resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The texels of a UV layout and where they lie on the mesh (module docstring, step 1): flat indices (k,) int64
    into a (resolution, resolution) image (row 0 at v = 0), inside (k,) bool (False: the gutter around a chart),
    points (k, 3) float64 m and unit normals (k, 3) float32. vertices (n, 3) m, faces (m, 3), uv (m, 3, 2)."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    _kernel.compile()
    face, bary, dist = _uv_raster(np.ascontiguousarray(np.asarray(uv, np.float64) * resolution), GUTTER_PX,
                                  int(resolution))
    return _texel_geometry(face, bary, dist, V, F, _smooth_normals(V, F))


def _checked(vertices, faces, uv, photos, cameras, resolution):
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise MimeticError(f"texture bake: the mesh must be (n, 3) vertices and (m, 3) faces, got {V.shape} and "
                           f"{F.shape}")
    if not np.isfinite(V).all():
        raise MimeticError("texture bake: the mesh has non-finite vertex positions")
    F = F.astype(np.int64)
    if F.min() < 0 or F.max() >= len(V):
        raise MimeticError(f"texture bake: a face uses vertex {int(F.max())} of {len(V)}")
    UV = np.asarray(uv, np.float64)
    if UV.shape != (len(F), 3, 2):
        raise MimeticError(f"texture bake: the UV layout must give (u, v) per face corner, shape ({len(F)}, 3, 2); "
                           f"got {UV.shape}")
    if not np.isfinite(UV).all():
        raise MimeticError("texture bake: the UV layout has non-finite coordinates")
    if len(photos) != len(cameras) or not cameras:
        raise MimeticError(f"texture bake: {len(photos)} photos for {len(cameras)} cameras; give one camera per "
                           f"photo (at least one)")
    if not (int(resolution) == resolution and 16 <= resolution <= MAX_RESOLUTION):
        raise MimeticError(f"texture bake: resolution {resolution} must be a whole number of texels in [16, "
                           f"{MAX_RESOLUTION}]")
    lin = []
    for photo, cam in zip(photos, cameras):
        a = photo_linear(photo, cam.name)
        if (a.shape[1], a.shape[0]) != tuple(cam.image_size):
            raise MimeticError(f"{cam.name}: the photo is {a.shape[1]} x {a.shape[0]} px but its camera was "
                               f"calibrated for {cam.image_size[0]} x {cam.image_size[1]}")
        lin.append(a)
    return V, F, UV, lin


def _smooth_normals(V, F):
    """Vertex normals with vertices at the same position (a UV seam splits them) sharing one normal."""
    key = np.round(V / 1e-7).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    welded = vertex_normals(V[first], inverse[F])
    return np.ascontiguousarray(welded[inverse])


def bake_atlas(vertices: npt.ArrayLike, faces: npt.ArrayLike, uv: npt.ArrayLike, photos: list[np.ndarray],
               cameras: list[PhotoCamera], resolution: int = DEFAULT_RESOLUTION, *,
               sharpness: float | None = SHARPNESS, level: bool = True, fill: bool = True) -> Atlas:
    """Bake the photos into one atlas on the mesh's UV layout (module docstring).

    vertices: (n, 3) float64 m, head frame (the frame the cameras were calibrated in). faces: (m, 3) int. uv: (m, 3,
    2) float, per face corner, texture space [0, 1]^2 (v up). photos: (h, w, 3) images, one per camera (row 0 at the
    top; uint8 / uint16 / float sRGB). cameras: core.texture.calibration.PhotoCamera, one per photo. resolution: the
    atlas's side in texels. sharpness: the blend's exponent (None: each texel from its best photo alone, the paper's
    rule). level: solve per-photo colour gains. fill: pull-push the texels no photo saw.
    """
    t_start = time.perf_counter()
    V, F, UV, lin = _checked(vertices, faces, uv, photos, cameras, resolution)
    res = int(resolution)
    flat, inside, P, Nt = texel_geometry(V, F, UV, res)
    _kernel.compile()
    t_raster = time.perf_counter()
    k, p = len(flat), len(cameras)
    sharp = -1.0 if sharpness is None else float(sharpness)
    # Scores are px per metre, ~1e4: divided by the best camera's at the mesh's centre before the power.
    score_scale = score_unit(V, cameras)
    # Each photo's z-buffer and feather once; the levelling looks at a strided subset of the texels first.
    views = [photo_view(V, F, cam) for cam in cameras]
    gains = np.ones((p, 3))
    level_report: dict[str, Any] = {"pairs": [], "residual": [0.0, 0.0, 0.0]}
    t_level = time.perf_counter()
    if level and p > 1:
        pick = np.arange(0, k, max(1, k // LEVEL_SAMPLES))
        Ps, Ns = P[pick], Nt[pick]
        cs = np.zeros((len(pick), p, 3), np.float32)
        ws = np.zeros((len(pick), p), np.float32)
        c = np.zeros((len(pick), 3), np.float32)
        w = np.zeros(len(pick), np.float32)
        for i, (cam, img, (zbuf, zscale, fe)) in enumerate(zip(cameras, lin, views)):
            run_in_threads(_photo_samples, len(pick), Ps, Ns, img, cam.K, cam.rotation, cam.translation, zbuf, zscale,
                           fe, 1.0, score_scale, DEPTH_TOLERANCE_M, SLANT_PIXELS, MIN_COSINE, c, w)
            cs[:, i], ws[:, i] = c, w
        gains, level_report = level_gains(cs, ws)
    t_level = time.perf_counter() - t_level
    total = np.zeros((k, 3), np.float32)
    wsum = np.zeros(k, np.float32)
    best = np.full(k, -1, np.int64)
    best_w = np.zeros(k, np.float32)
    colour = np.empty((k, 3), np.float32)
    weight = np.empty(k, np.float32)
    t_photos = time.perf_counter()
    for i, (cam, img, (zbuf, zscale, fe)) in enumerate(zip(cameras, lin, views)):
        run_in_threads(_photo_samples, k, P, Nt, img, cam.K, cam.rotation, cam.translation, zbuf, zscale, fe, sharp,
                       score_scale, DEPTH_TOLERANCE_M, SLANT_PIXELS, MIN_COSINE, colour, weight)
        run_in_threads(_accumulate, k, colour, weight, gains[i].astype(np.float32), total, wsum, best, best_w, i,
                       sharpness is None)
    t_photos = time.perf_counter() - t_photos
    seen = wsum > 0
    lin_atlas, known = _compose(flat, total, wsum, res)
    t_fill = time.perf_counter()
    if fill:
        lin_atlas = fill_holes(lin_atlas, known)
    t_fill = time.perf_counter() - t_fill
    image = linear_to_srgb(lin_atlas)
    covered = np.zeros(res * res, bool)
    covered[flat[seen & inside]] = True
    layout = int(inside.sum())
    wins = np.bincount(best[inside & (best >= 0)], minlength=p)
    per_photo = [{"photo": cam.name, "texels": int(wins[i]), "share": float(wins[i] / max(layout, 1))}
                 for i, cam in enumerate(cameras)]
    report: dict[str, Any] = {
        "resolution": res, "photos": p, "texels": layout, "covered_texels": int((seen & inside).sum()),
        "covered_fraction": float((seen & inside).sum() / max(layout, 1)),
        "filled_texels": int(layout - (seen & inside).sum()) if fill else 0,
        "gains": gains.tolist(), "levelling": level_report, "per_photo": per_photo,
        "blend": "best photo only (paper 3.2)" if sharpness is None else f"weighted, sharpness {sharpness}",
        "raster_s": t_raster - t_start, "levelling_s": t_level, "photos_s": t_photos, "fill_s": t_fill,
        "seconds": time.perf_counter() - t_start}
    return Atlas(image, covered.reshape(res, res), report)
