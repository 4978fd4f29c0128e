"""The pixels of a sphere that carry shading, and their normals under sub-pixel rays.

Masselus et al. 2002, section 5: every sphere pixel's ray intersected with the sphere gives its
point P and normal Nₚ = (P − C)/R (`intersect_sphere`).  ffls casts the sub-rays of the pixel's
footprint (`ffls.lights.footprint`), keeps the pixels away from the grazing rim, thins a large
sphere on an image-anchored lattice — one ray a pixel from `ONE_RAY_FROM_PX` on, each thinned
pixel read as the mean of its lattice cell (`sphere_pixels`, `SpherePixels`, the pixels a fit
must read `sphere_read_pixels`) — and leaves out the pixels where something stands in front of
the sphere (`occluded_pixels`).

Geometry in the camera frame (x right, y down, z forward), lengths in capture units; pixels as
(row, col) indices of the photo.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import pixels_to_rays
from ffls.lights.footprint import Footprint, box_footprint, footprint_from_name
from ffls.lights.silhouette import outline_circle

FloatArray = NDArray[np.float64]

# From this outline radius (pixels) on, a sphere is fitted one ray a pixel, on a lattice
# capped at `LightsParams.one_ray_pixels` (`sphere_pixels`).
ONE_RAY_FROM_PX = 64.0
# A thinned pixel's cell spans at most this share of the sphere's radius (`sphere_pixels`).
MAX_CELL_SPAN = 1.0 / 16.0


def intersect_sphere(
    rays: ArrayLike, center: ArrayLike, radius: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Nearest intersections of camera rays (from the origin) with a sphere.

    Parameters
    ----------
    rays : (..., 3) array_like — unit ray directions, camera frame.
    center : (3,) array_like — sphere centre, camera frame.
    radius : float

    Returns
    -------
    t : (...) float — distance along the ray (NaN where the ray misses).
    hit : (...) bool
    """
    s = np.asarray(rays, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    b = s @ c
    disc = b * b - (c @ c - radius * radius)
    hit = disc >= 0
    t = np.where(hit, b - np.sqrt(np.where(hit, disc, 0.0)), np.nan)
    return t, hit


@dataclass
class SpherePixels:
    """The pixels of one sphere that carry shading, with their sub-ray geometry.

    Attributes
    ----------
    rows, cols : (M,) int — pixel indices (v, u).
    rays : (M, S, 3) float — the unit sub-rays, camera frame.
    normals : (M, S, 3) float — unit normals under each sub-ray, camera frame.
    points : (M, S, 3) float — surface points under each sub-ray, camera frame.
    weights : (S,) float — the footprint's sub-ray weights (sum 1).
    cos_view : (M,) float — smallest cosine between a sub-ray's normal and the direction to
        the camera (1 at the disc centre, 0 at the grazing rim).
    cells : (M, Q, 2) int or None — for a thinned large sphere, the image samples (row, col)
        whose mean each pixel's value is (its lattice cell, `cell_offsets`); None: the pixel
        alone.  Read values through `read` / `reduce`.
    """

    rows: NDArray[np.intp]
    cols: NDArray[np.intp]
    rays: FloatArray
    normals: FloatArray
    points: FloatArray
    weights: FloatArray
    cos_view: FloatArray
    cells: NDArray[np.intp] | None = None

    def subset(self, index: NDArray) -> SpherePixels:
        """The pixels at `index` (an integer array or boolean mask)."""
        return SpherePixels(self.rows[index], self.cols[index], self.rays[index],
                            self.normals[index], self.points[index], self.weights,
                            self.cos_view[index],
                            None if self.cells is None else self.cells[index])

    @property
    def samples_per_pixel(self) -> int:
        """Q: how many image samples each pixel's value is read from (1: the pixel alone)."""
        return 1 if self.cells is None else self.cells.shape[1]

    @property
    def samples(self) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """(M·Q,) rows and cols of every image sample the pixels are read from, pixel-major."""
        if self.cells is None:
            return self.rows, self.cols
        return self.cells[..., 0].ravel(), self.cells[..., 1].ravel()

    def reduce(self, values: ArrayLike, any_of: bool = False) -> NDArray:
        """(M·Q, ...) values at `samples` → (M, ...): each pixel's mean over its samples
        (`any_of`: whether any of them is True — a saturation mask)."""
        v = np.asarray(values)
        if self.cells is None:
            return v
        v = v.reshape(len(self.rows), self.samples_per_pixel, *v.shape[1:])
        return v.any(axis=1) if any_of else v.mean(axis=1)

    def read(self, image: Any, any_of: bool = False) -> NDArray:
        """The pixels' values in `image` — (H, W) or (H, W, C), or anything indexed by integer
        arrays (`ffls.imaging.windows.PixelImage`) — each the mean of its samples (`any_of`:
        any of them, for a boolean mask)."""
        rows, cols = self.samples
        return self.reduce(image[rows, cols], any_of)

    def moved(self, center: ArrayLike, radius: float) -> SpherePixels:
        """The same pixels and sub-rays on a sphere moved to `center` (for centre refinement;
        every sub-ray must still hit it)."""
        c = np.asarray(center, dtype=np.float64)
        b = self.rays @ c
        disc = np.maximum(b * b - (c @ c - radius * radius), 0.0)
        t = b - np.sqrt(disc)
        pts = self.rays * t[..., None]
        normals = (pts - c) / radius
        cosv = -np.einsum("msk,msk->ms", normals, self.rays).min(axis=1)
        return SpherePixels(self.rows, self.cols, self.rays, normals, pts, self.weights, cosv,
                            self.cells)

    @property
    def mean_normals(self) -> FloatArray:
        """(M, 3) footprint-weighted mean normal (not renormalised)."""
        return np.einsum("msk,s->mk", self.normals, self.weights)

    def __len__(self) -> int:
        return len(self.rows)


def _disc_lattice(u0: float, v0: float, r0: float, shape: tuple[int, int], max_pixels: int,
                  excluded: Sequence[tuple[int, int]] = (), grow_px: float = 0.0
                  ) -> tuple[NDArray[np.intp], NDArray[np.intp], int]:
    """(rows, cols) of the pixels within ``r0 − 0.5 + grow_px`` of (u0, v0), thinned on a
    stride lattice anchored at the image origin so that at most `max_pixels` of the ungrown
    disc remain.  Anchored, not at the disc's corner: a centre that moves by a pixel keeps the
    same lattice, so the pixels read for one geometry are still those of the next.  Returns
    (rows, cols, stride)."""
    h, w = shape
    pad = r0 * 1.05 + 2 + grow_px
    j0, j1 = max(0, int(np.floor(v0 - pad))), min(h, int(np.ceil(v0 + pad)) + 1)
    i0, i1 = max(0, int(np.floor(u0 - pad))), min(w, int(np.ceil(u0 + pad)) + 1)
    jj, ii = np.mgrid[j0:j1, i0:i1]
    jj, ii = jj.ravel(), ii.ravel()
    dist = np.hypot(ii - u0, jj - v0)
    near = dist < r0 - 0.5 + grow_px
    if len(excluded):
        ex = np.asarray(excluded, dtype=np.intp).reshape(-1, 2)
        inside = (ex[:, 0] >= j0) & (ex[:, 0] < j1) & (ex[:, 1] >= i0) & (ex[:, 1] < i1)
        bad = np.zeros((j1 - j0, i1 - i0), dtype=bool)
        bad[ex[inside, 0] - j0, ex[inside, 1] - i0] = True
        near &= ~bad.ravel()
    count = int(np.count_nonzero(near & (dist < r0 - 0.5)))
    stride = 1
    while count / (stride * stride) > max_pixels:
        stride += 1
    jj, ii = jj[near], ii[near]
    if stride > 1:
        keep = (jj % stride == 0) & (ii % stride == 0)
        jj, ii = jj[keep], ii[keep]
    return jj.astype(np.intp), ii.astype(np.intp), stride


def cell_offsets(stride: int, samples: int) -> NDArray[np.intp]:
    """(Q, 2) (row, col) offsets of the image samples a thinned pixel is read as: `samples` ×
    `samples` of them (fewer when the cell is smaller) spread evenly over the (2h + 1)-pixel
    square about it, h = (stride − 1) // 2 — within its lattice cell, so that no two pixels
    share a sample.  [[0, 0]] for an unthinned lattice or one sample."""
    h = (int(stride) - 1) // 2
    n = max(1, min(int(samples), 2 * h + 1))
    if n == 1:
        return np.zeros((1, 2), dtype=np.intp)
    g = np.unique(np.round(np.linspace(-h, h, n)).astype(np.intp))
    dr, dc = np.meshgrid(g, g, indexing="ij")
    return np.stack([dr.ravel(), dc.ravel()], axis=-1)


def cell_span(stride: int, radius_px: float) -> int:
    """Pixels a thinned pixel's cell spans: its lattice stride, at most `MAX_CELL_SPAN` of the
    sphere's radius (`sphere_pixels`)."""
    return int(min(stride, max(1, np.floor(MAX_CELL_SPAN * radius_px))))


def _cell_grid(rows: NDArray[np.intp], cols: NDArray[np.intp], offsets: NDArray[np.intp],
               shape: tuple[int, int]
               ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.bool_]]:
    """(M, Q) rows and cols of each pixel's samples (`offsets` about it), and which of them
    lie within the image."""
    rr = rows[:, None] + offsets[None, :, 0]
    cc = cols[:, None] + offsets[None, :, 1]
    return rr, cc, (rr >= 0) & (rr < shape[0]) & (cc >= 0) & (cc < shape[1])


def _with_cells(rows: NDArray[np.intp], cols: NDArray[np.intp], cell: NDArray[np.intp],
                shape: tuple[int, int]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Every sample (`cell` about each pixel) within the image, pixel-major."""
    rr, cc, inside = _cell_grid(rows, cols, cell, shape)
    return rr[inside], cc[inside]


def _cell_samples(rows: NDArray[np.intp], cols: NDArray[np.intp], offsets: NDArray[np.intp],
                  center: FloatArray, radius: float, K: ArrayLike, distortion: ArrayLike | None,
                  shape: tuple[int, int], min_cos_view: float
                  ) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """(M, Q, 2) samples of each pixel's cell, and (M,) whether every one of them sees the
    sphere as a kept pixel must (within the image, on the sphere, cos ≥ `min_cos_view`) —
    the rule of a footprint's sub-rays (`sphere_pixels`)."""
    rr, cc, inside = _cell_grid(rows, cols, offsets, shape)
    rays = pixels_to_rays(np.stack([cc.ravel(), rr.ravel()], axis=-1).astype(np.float64),
                          K, distortion)
    t, hit = intersect_sphere(rays, center, radius)
    normals = (rays * np.where(hit, t, 0.0)[:, None] - center) / radius
    cosv = np.where(hit, -np.einsum("ij,ij->i", normals, rays), -1.0)
    ok = np.all(inside & (cosv >= min_cos_view).reshape(rr.shape), axis=1)
    return np.stack([rr, cc], axis=-1).astype(np.intp), ok


def sphere_read_pixels(
    center: ArrayLike, radius: float, K: ArrayLike, distortion: ArrayLike | None,
    shape: tuple[int, int], max_pixels: int = 6000,
    excluded: Sequence[tuple[int, int]] = (), one_ray_from_px: float = ONE_RAY_FROM_PX,
    max_pixels_one_ray: int = 1000, grow_px: float = 2.0, cell_samples: int = 1,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(rows, cols) a fit must read so that `sphere_pixels` of this sphere moved by up to
    `grow_px` pixels finds every pixel it needs (the shading calibration moves centres); the
    same thinning as `sphere_pixels` (its defaults), on the same image-anchored lattice, and
    the same cells (`cell_samples`)."""
    u0, v0, r0 = outline_circle(np.asarray(center, dtype=np.float64), radius, K, distortion)
    one_ray = r0 >= one_ray_from_px
    if one_ray:
        max_pixels = min(max_pixels, max_pixels_one_ray)
    jj, ii, stride = _disc_lattice(u0, v0, r0, shape, max_pixels, excluded, grow_px)
    if one_ray and cell_samples > 1 and stride > 1:
        return _with_cells(jj, ii, cell_offsets(cell_span(stride, r0), cell_samples), shape)
    return jj, ii


def sphere_pixels(
    center: ArrayLike,
    radius: float,
    K: ArrayLike,
    distortion: ArrayLike | None,
    shape: tuple[int, int],
    footprint: Footprint | None = None,
    min_cos_view: float = 0.2,
    max_pixels: int = 6000,
    excluded: Sequence[tuple[int, int]] = (),
    one_ray_from_px: float = ONE_RAY_FROM_PX,
    max_pixels_one_ray: int = 1000,
    cell_samples: int = 1,
) -> SpherePixels:
    """Intersect every sub-ray of the pixels inside a sphere's outline with the sphere.

    A pixel is kept when all its sub-rays hit the sphere and the most grazing of them still
    faces the camera with cos ≥ `min_cos_view` ("away from the grazing rim": there the normal
    turns fastest and a centre error hurts most).  Large spheres are thinned to at most
    `max_pixels` pixels on a regular stride (they have shading to spare).  From a radius of
    `one_ray_from_px` pixels on, each pixel is one ray through its centre — the normal turns by
    1/r radians across a pixel, so the footprint's average differs from the centre's shading
    by O(1/r²) (< 3·10⁻⁴ at 64 px) — and at most `max_pixels_one_ray` are kept: a 12-MP
    photo's sphere then costs the fits less than a 400 × 300 one's (whose ~2000 pixels carry
    16 sub-rays each), and the light fits of a photo cost about what its decoding does.

    A thinned pixel of such a sphere stands for its lattice cell: with `cell_samples` > 1 its
    value is read as the mean of `cell_samples`² image samples spread over the cell
    (`cell_offsets`, `SpherePixels.read`), modelled by the one ray at its centre.  Reading one
    pixel in s² throws away most of the photo's information: on issue 10's 12-MP recipe
    (1000 of ~200 000 pixels a sphere) the median error was 0.205° where the same renders'
    400 × 300 originals, whose fits see every pixel, gave 0.133° (`docs/benchmarks.md`,
    12 MP, stop 8).

    A cell spans its lattice stride s, at most `MAX_CELL_SPAN` r (`cell_span`): its mean
    departs from the shading at its centre by (s²/24) ∇², 1.6·10⁻⁴ of the scale at the
    disc's middle for s = r/16, more towards the rim and at the terminator's kink.  On
    analytic, noise-free spheres of 71 px (a crescent lit from behind, `tests/test_lights.py`)
    cells of s = 10 put the lights up to 0.70° off, of s = 4 0.05°; issue 10's 12-MP spheres
    (r 253–354 px, stride 14–20 px) are read on whole cells.

    A cell obeys the rule of a footprint's sub-rays — every sample on the sphere with cos ≥
    `min_cos_view` — or its pixel is left out.  Near the rim the normal turns by s/(r cos)
    across a cell and a blurred photo mixes the background in: taking the part of a rim cell
    on the sphere at its mean position put that median at 0.254°, and reading the rim's
    pixels alone between the cells at 0.24–0.32° (those single, noisy pixels also pulled the
    calibrated depths 6 mm nearer, where the cells alone put them within 0.5 mm).

    Parameters
    ----------
    center : (3,) array_like — camera frame; radius : float — capture units.
    shape : (H, W) — image size.
    """
    footprint = footprint or box_footprint(4)
    c = np.asarray(center, dtype=np.float64)
    u0, v0, r0 = outline_circle(c, radius, K, distortion)
    if r0 >= one_ray_from_px:
        footprint = footprint_from_name("center")
        max_pixels = min(max_pixels, max_pixels_one_ray)
    jj, ii, stride = _disc_lattice(u0, v0, r0, shape, max_pixels, excluded)
    cells = None
    if r0 >= one_ray_from_px and cell_samples > 1 and stride > 1:
        offsets = cell_offsets(cell_span(stride, r0), cell_samples)
        cells, cell_ok = _cell_samples(jj, ii, offsets, c, radius, K, distortion, shape,
                                       min_cos_view)
        if len(excluded):
            # No sample on a pixel that does not show the sphere (`occluded_pixels`: an object
            # in front of it, or where a photo set's percentile departs from a matte sphere —
            # DiLiGenT's highlights, speckled over the ball's middle).  Such a sample is read
            # as its cell's own pixel instead (visible: the lattice leaves hidden pixels out),
            # so the cell's mean is over what shows the sphere.  Leaving out every cell that
            # touches one dropped the ball's whole middle there: matte median 1.15° → 1.69°.
            ex = np.asarray(excluded, dtype=np.int64).reshape(-1, 2)
            flat = cells[..., 0].astype(np.int64) * shape[1] + cells[..., 1]
            hidden = np.isin(flat, ex[:, 0] * shape[1] + ex[:, 1])
            centre = np.stack([jj, ii], axis=-1).astype(cells.dtype)  # (M, 2) row, col
            cells = np.where(hidden[..., None], centre[:, None, :], cells)
    S = len(footprint.weights)
    sub = np.stack([ii[:, None] + footprint.offsets[None, :, 0],
                    jj[:, None] + footprint.offsets[None, :, 1]], axis=-1).reshape(-1, 2)
    rays = pixels_to_rays(sub, K, distortion)
    t, hit = intersect_sphere(rays, c, radius)
    pts = rays * np.where(hit, t, 0.0)[:, None]
    normals = (pts - c) / radius
    cosv = -np.einsum("ij,ij->i", normals, rays)
    cosv = np.where(hit, cosv, -1.0).reshape(-1, S)
    cos_min = cosv.min(axis=1)
    keep = cos_min >= min_cos_view
    if cells is not None:
        # A cell that does not fit the sphere is left out, as a footprint that does not.
        keep &= cell_ok
    return SpherePixels(
        rows=jj[keep].astype(np.intp), cols=ii[keep].astype(np.intp),
        rays=rays.reshape(-1, S, 3)[keep], normals=normals.reshape(-1, S, 3)[keep],
        points=pts.reshape(-1, S, 3)[keep],
        weights=np.asarray(footprint.weights, dtype=np.float64), cos_view=cos_min[keep],
        cells=None if cells is None else cells[keep],
    )


def occluded_pixels(
    image: NDArray, center: ArrayLike, radius: float, K: ArrayLike,
    distortion: ArrayLike | None = None, low: float = 0.25, high: float = 1.6,
) -> list[tuple[int, int]]:
    """Pixels inside a sphere's outline that do not show the sphere: the matte's holes.

    In the per-pixel maximum over the photos every visible point of a white sphere is lit by
    some photo, so the sphere is nearly uniformly bright there; a pixel far darker (below `low`
    × the sphere's median) or brighter (above `high` ×) than that is something in front of it
    — the object, a stand, a cable.  The holes are grown by one pixel (their edges are
    mixed pixels).

    Returns
    -------
    list of (row, col).
    """
    from scipy.ndimage import binary_dilation

    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape
    u0, v0, r0 = outline_circle(center, radius, K, distortion)
    j0, j1 = max(0, int(v0 - r0) - 2), min(h, int(v0 + r0) + 3)
    i0, i1 = max(0, int(u0 - r0) - 2), min(w, int(u0 + r0) + 3)
    jj, ii = np.mgrid[j0:j1, i0:i1]
    rays = pixels_to_rays(np.stack([ii.ravel(), jj.ravel()], -1), K, distortion)
    t, hit = intersect_sphere(rays, center, radius)
    c = np.asarray(center, dtype=np.float64)
    normals = (rays * np.where(hit, t, 0.0)[:, None] - c) / radius
    # Well inside the outline only: rim pixels are partly background.
    inside = (hit & (-np.einsum("ij,ij->i", normals, rays) >= 0.3)).reshape(jj.shape)
    if inside.sum() < 10:
        return []
    sub = img[j0:j1, i0:i1]
    med = float(np.median(sub[inside]))
    bad = inside & ((sub < low * med) | (sub > high * med))
    if not bad.any():
        return []
    bad = binary_dilation(bad, iterations=1) & inside
    rows, cols = np.nonzero(bad)
    return [(int(r + j0), int(c + i0)) for r, c in zip(rows, cols, strict=True)]
