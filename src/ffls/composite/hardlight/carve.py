"""Shadow carving: the object as the points that shade no lit table pixel.

The object is the set of points whose camera projection lies in its matte (the visual hull,
Laurentini 1994) and whose shadow on the table under every light i,
``g = p − (p_z − z₀) · ω_i / ω_i,z``, is not a lit table pixel — shadow carving (Savarese,
Andreetto, Rushmeier, Bernardini & Perona 2007, "3D reconstruction by shadow carving: theory
and practical evaluation", IJCV 71): a point that lets light through to the table cannot be
part of the object.  Table points the camera does not see carve nothing.  A table pixel is lit
by light i when the ratio of the object photo to the surface under the same light,
r_i = O_i / Ŝ_i, is near 1 (`lit_masks`); `first_hits` marches rays through the carved hull.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.composite.hardlight.plane import (
    Plane,
    ground_sample_distance,
    sample_bilinear,
    sample_floor,
    sample_nearest,
)

DEFAULT_LIT_RATIO = 0.6
VOXEL_PER_PIXEL = 1.5


@dataclass
class Hull:
    """A voxel hull above the table.

    Attributes
    ----------
    occupied : (NX, NY, NZ) bool.
    origin : (3,) float — stage coordinates of voxel (0, 0, 0)'s centre.
    voxel : float — edge length (capture units).
    """

    occupied: NDArray[np.bool_]
    origin: NDArray[np.float64]
    voxel: float

    def centres(self, index: NDArray[np.int64]) -> NDArray[np.float64]:
        """(M, 3) stage coordinates of voxels (M, 3) integer indices."""
        return self.origin[None] + index * self.voxel

    @property
    def top(self) -> float:
        """Height (stage z) above which no voxel is occupied."""
        nz = np.flatnonzero(self.occupied.any(axis=(0, 1)))
        return float(self.origin[2] + (nz[-1] + 0.5) * self.voxel) if nz.size else \
            float(self.origin[2])

    def lookup(self, points: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(..., 3) stage points → whether the voxel containing each is occupied."""
        idx = np.rint((points - self.origin) / self.voxel).astype(np.int64)
        shape = np.array(self.occupied.shape)
        ok = np.all((idx >= 0) & (idx < shape), axis=-1)
        out = np.zeros(points.shape[:-1], dtype=bool)
        i = idx[ok]
        out[ok] = self.occupied[i[:, 0], i[:, 1], i[:, 2]]
        return out


def lit_masks(ratios: NDArray, known: NDArray[np.bool_], lit_ratio: float = DEFAULT_LIT_RATIO,
              erode_px: int = 0) -> NDArray[np.bool_]:
    """(N, H, W) bool — table pixels that light i reaches.

    A pixel is lit when its ratio O_i / Ŝ_i exceeds `lit_ratio` and so do all pixels within
    `erode_px` (for noisy photos: one noisy pixel inside a shadow would carve a line of the
    object away; the erosion makes the hull that much too fat instead — measured on the
    benchmark's 32-spp renders, no erosion is better).

    Parameters
    ----------
    ratios : (N, H, W) — r_i on the table.
    known : (N, H, W) or (H, W) bool — where r_i says something about the table.
    """
    from scipy import ndimage

    lit = (ratios > lit_ratio) & known
    if erode_px > 0:
        st = np.ones((1, 2 * erode_px + 1, 2 * erode_px + 1), dtype=bool)
        lit = ndimage.binary_erosion(lit, structure=st, border_value=1)
    return lit


def carve_hull(plane: Plane, matte: NDArray, directions: ArrayLike, lit: NDArray[np.bool_],
               voxel: float | None = None, max_height: float | None = None,
               min_elevation_deg: float = 3.0, tolerance_deg: float = 0.0,
               votes: int = 1, coverage: NDArray | None = None) -> Hull:
    """The object as the points in the camera's matte cone that shade no lit table pixel.

    Parameters
    ----------
    plane : the table (`table_plane`).
    matte : (H, W) — the object's matte; its cone is the pixels with α > 0.5.
    directions : (N, 3) — unit light directions of the photos, stage frame.
    lit : (N, H, W) bool — `lit_masks`; a point is carved when its shadow falls between four
        lit pixel centres (`sample_floor`), so the hull errs on the fat side, by < 1 pixel.
    voxel : edge of the voxels (capture units; default `VOXEL_PER_PIXEL` × the table's
        pixel spacing, so the hull resolves what the photos do).
    max_height : highest point considered above the table (default: ¾ of the camera's height
        above it).
    tolerance_deg : the lights' direction error: a light carves a point only where its
        shadow would stay on lit table pixels if the light were that much off (`_survivors`).
    votes : lights that must agree before a point is carved (1: any; more resists a few
        lights with gross direction errors).
    coverage : (N, H, W) float in [0, 1] or None — each table pixel's lit fraction
        (`lit_coverage`).  With it a point is also carved where one of the four pixels
        around its shadow is partly lit (the edge crosses it), the bilinear interpolation of
        the coverage there exceeds ½ and at least two of the four are lit: the shadow's edge
        located to a fraction of a pixel (the ½ iso-line of the pixels' area coverage)
        instead of "between four lit pixel centres", which leaves the hull up to a pixel fat
        all round.  Where all four are wholly lit or shadowed (an aliased edge) nothing says
        where between their centres it is, and the conservative rule stays: carving keeps
        the intersection of all lights' verdicts, so an edge guessed too far inside would
        thin the hull with every light.  The two-lit-pixels rule keeps one noisy pixel inside
        a shadow from carving.

    Returns
    -------
    Hull
    """
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    if voxel is None:
        voxel = VOXEL_PER_PIXEL * ground_sample_distance(plane)
    use = d[:, 2] > np.sin(np.radians(min_elevation_deg))
    d, lit = d[use], lit[use]
    cam = plane.stage.camera_center_stage
    if max_height is None:
        max_height = 0.75 * (cam[2] - plane.z)
    inside = np.asarray(matte) > 0.5
    # The matte cone's extent: its pixels' rays between the table and max_height.
    pts = plane.points[inside]
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise ValueError("the matte covers no pixel whose ray reaches the table")
    s = (max_height / (cam[2] - plane.z))
    top = pts + s * (cam[None] - pts)  # the same rays at height z + max_height
    ends = np.vstack([pts, top])
    lo = ends.min(axis=0)
    hi = ends.max(axis=0)
    lo[2], hi[2] = plane.z, plane.z + max_height

    depth = None
    if tolerance_deg > 0:
        from scipy import ndimage

        depth = np.stack([ndimage.distance_transform_edt(m) for m in lit]).astype(np.float32)
    shape = np.maximum(np.ceil((hi - lo) / voxel).astype(np.int64), 1)
    origin = lo + voxel / 2
    occ = np.zeros(tuple(shape), dtype=bool)
    # Slab by slab in x: the camera cone first (cheap, removes most), then every light.
    nyz = int(shape[1] * shape[2])
    yz = np.indices(shape[1:]).reshape(2, -1).T
    for x0 in range(0, int(shape[0]), max(1, (1 << 19) // max(nyz, 1))):
        xs = np.arange(x0, min(int(shape[0]), x0 + max(1, (1 << 19) // max(nyz, 1))))
        grid = np.concatenate([np.repeat(xs, nyz)[:, None], np.tile(yz, (len(xs), 1))], axis=1)
        alive = _survivors(plane, grid, origin, voxel, inside, d, lit, depth,
                           np.radians(tolerance_deg), votes,
                           coverage=None if coverage is None else coverage[use])
        occ[alive[:, 0], alive[:, 1], alive[:, 2]] = True
    return Hull(occ, origin, float(voxel))


def _survivors(plane: Plane, grid: NDArray[np.int64], origin: NDArray, step: float,
               cone: NDArray[np.bool_], directions: NDArray, lit: NDArray[np.bool_],
               depth: NDArray | None = None, tolerance_rad: float = 0.0, votes: int = 1,
               chunk: int = 1 << 18, coverage: NDArray | None = None) -> NDArray[np.int64]:
    """The voxels (M, 3) of `grid` inside the camera `cone` whose shadow lands on a `lit`
    pixel under fewer than `votes` lights.

    With `tolerance_rad` > 0 a light carves only where its shadow point lies deeper inside
    the lit region (`depth`, pixels to the nearest unlit one) than a direction error of that
    size moves it: ``h · δ / sin² e`` on the table for a point h above it and a light e up.
    """
    keep = []
    gsd = max(ground_sample_distance(plane), 1e-12)
    # Pixels the shadow's edge crosses (partly lit): only they say where between two pixel
    # centres the edge is.
    partial = None if coverage is None else (coverage > 0.05) & (coverage < 0.95)
    for s0 in range(0, len(grid), chunk):
        gi = grid[s0:s0 + chunk]
        p = origin + gi * step
        alive = np.flatnonzero(sample_nearest(cone, plane.to_pixels(p), 0.0).astype(bool)
                               & (p[:, 2] >= plane.z))
        count = np.zeros(len(alive), dtype=np.int64)
        for i in range(len(directions)):
            if not alive.size:
                break
            q = p[alive]
            h = q[:, 2] - plane.z
            g = q - (h / directions[i, 2])[:, None] * directions[i][None]
            uv = plane.to_pixels(g)
            hit = sample_floor(lit[i], uv)
            if coverage is not None:
                hit |= (sample_bilinear(coverage[i], uv, 0.0) > 0.5) & (
                    _lit_corners(lit[i], uv) >= 2) & sample_any(partial[i], uv)
            if tolerance_rad > 0 and depth is not None:
                need = h * tolerance_rad / directions[i, 2] ** 2 / gsd
                hit &= sample_nearest(depth[i], uv, 0.0) > need
            count += hit
            out = count >= votes
            alive, count = alive[~out], count[~out]
        keep.append(gi[alive])
    return np.concatenate(keep) if keep else np.zeros((0, 3), dtype=np.int64)


def _lit_corners(mask: NDArray[np.bool_], uv: NDArray) -> NDArray[np.int64]:
    """How many of the four pixels around each (M, 2) point are set in `mask` (0 off it)."""
    h, w = mask.shape
    u, v = uv[..., 0], uv[..., 1]
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < w - 1) & (v >= 0) & (v < h - 1)
    iu = np.floor(np.where(ok, u, 0)).astype(np.int64)
    iv = np.floor(np.where(ok, v, 0)).astype(np.int64)
    n = (mask[iv, iu].astype(np.int64) + mask[iv, iu + 1] + mask[iv + 1, iu]
         + mask[iv + 1, iu + 1])
    return np.where(ok, n, 0)


def sample_any(mask: NDArray[np.bool_], uv: NDArray) -> NDArray[np.bool_]:
    """Whether any of the four pixels around each (M, 2) point is set in `mask` (False off
    the image)."""
    return _lit_corners(mask, uv) > 0


def lit_coverage(ratios: NDArray, known: NDArray[np.bool_], shade: NDArray[np.bool_]
                 ) -> NDArray[np.float32]:
    """(N, H, W) — each table pixel's lit fraction under light i, from its ratio r_i: a pixel
    a fraction f of which is in the object's shadow has ``r = 1 − f (1 − d)``, d the shadow's
    own level (light bounced into it; here the median ratio over the pixels `shade` (N, H, W)
    certainly in the shadow), so ``1 − f = (r − d) / (1 − d)``, clipped to [0, 1]; 0 where the
    ratio is not `known`."""
    r = np.asarray(ratios, dtype=np.float64)
    out = np.zeros(r.shape, dtype=np.float32)
    for i in range(len(r)):
        d = float(np.median(r[i][shade[i]])) if shade[i].any() else 0.0
        d = min(max(d, 0.0), 0.9)
        kn = known if known.ndim == 2 else known[i]
        out[i] = np.where(kn, np.clip((r[i] - d) / (1.0 - d), 0.0, 1.0), 0.0)
    return out


def first_hits(hull: Hull, starts: NDArray[np.float64], direction: NDArray[np.float64],
               chunk: int = 1 << 15) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """March rays ``start + t·direction`` (t > 0) through the hull.

    Returns
    -------
    hit : (M,) bool — whether each ray meets an occupied voxel below the hull's top.
    point : (M, 3) float — the first occupied sample (NaN when no hit).
    """
    d = np.asarray(direction, dtype=np.float64)
    starts = np.asarray(starts, dtype=np.float64)
    height = hull.top - starts[:, 2]
    tmax = np.max(height) / max(d[2], 1e-6)
    step = 0.5 * hull.voxel
    ts = np.arange(step, tmax + step, step)
    hit = np.zeros(len(starts), dtype=bool)
    point = np.full((len(starts), 3), np.nan)
    for s0 in range(0, len(starts), chunk):
        sl = slice(s0, s0 + chunk)
        st = starts[sl]
        todo = np.arange(len(st))
        found = np.full(len(st), -1, dtype=np.int64)
        for j, t in enumerate(ts):
            if not todo.size:
                break
            q = st[todo] + t * d
            occ = hull.lookup(q)
            found[todo[occ]] = j
            todo = todo[~occ & (q[:, 2] <= hull.top)]
        got = found >= 0
        hit[sl] = got
        pt = np.full((len(st), 3), np.nan)
        pt[got] = st[got] + ts[found[got]][:, None] * d
        point[sl] = pt
    return hit, point
