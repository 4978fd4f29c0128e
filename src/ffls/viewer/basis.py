"""A low-rank basis of the reflectance field, tiled and quantised for the viewer's textures.

Relighting is linear in the photos (paper section 6): ``out_c = Σᵢ w_ic · photo_ic``.  The N photos'
3N colour planes (one row per photo and channel) are close to a space of far lower rank, so the
field is stored as scalar basis planes B_j and coefficients C (3N × K): ``photo_ic ≈ Σ_j C[i, c, j]
B_j`` (the truncated singular value decomposition, Eckart–Young: the best rank-K approximation in
the least-squares sense).  Relit with the basis, ``out_c = Σ_j a_jc B_j`` with ``a_jc = Σᵢ w_ic
C[i, c, j]`` — a few numbers per frame, so the browser multiplies the weights by C and its fragment
shader sums the planes per pixel.

Tiles (local bases): the image is cut into a grid of tiles and each tile has its own basis, the
truncated SVD of the 3N × P_t matrix of its pixels.  A shadow, a highlight or a silhouette edge is
local, so a tile's field has far lower rank than the whole image's (on the demo capture, 12 planes
a pixel in 80 tiles give 1.04 % against 3.95 % for 32 global planes; ``docs/benchmarks.md``).  The
planes are shared out among the tiles by their singular values: the Frobenius error of the field is
``Σ_t Σ_{j > K_t} λ_tj`` (λ the squared singular values), so adding planes where λ_tj per pixel is
largest, four at a time (one RGBA texel), is the greedy optimum of a separable convex
allocation — the budget is K planes per pixel *on average*, which is what the shader's time
depends on (the page draws each tile with its own number of planes).  One tile is the global basis.

Colour: one basis for all three channels (the rows of every channel together).  Per-channel bases
of K/3 planes each, or a luminance basis and a smaller chroma basis, are special cases of a
rank-K approximation of the same 3N × P matrix, so the joint SVD is never worse for the field in
the least-squares sense, and the shader reads each plane once for all three channels (a plane
times a vec3 coefficient).

Quantisation: each plane of each tile is stored in 8 (or 16) bits spanning its own range, and the
coefficients are then refitted by least squares to the integer codes together with a constant
term (``C = A D̂ᵀ (D̂ D̂ᵀ)⁻¹``, D̂ = the codes and a row of ones): the constant absorbs the planes'
offsets, and the refit removes the part of the rounding error that the other planes can absorb.

Each tile's SVD goes through its 3N × 3N Gram matrix ``A Aᵀ`` accumulated over blocks of pixels
(exact, and memory-bound: the field is read twice, once for the Gram matrices and once for the
planes).
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

DEFAULT_COMPONENTS = 12  # planes per pixel on average (the shader's cost)
DEFAULT_TILES = 80       # tiles in the grid (about; the page's per-frame cost is ∝ tiles · K)
MAX_TILE_PLANES = 64     # planes of one tile at most
DEFAULT_MAX_PIXELS = 1_000_000
BITS = (8, 16)
GROUP = 4  # planes per RGBA texel: the unit the planes are shared out in
_BLOCK = 65536  # pixels per block of the passes over the field


@dataclass(frozen=True)
class Tile:
    """One tile's quantised planes and the photos' coefficients.

    Attributes
    ----------
    y, x : int — the tile's top-left pixel in the image (row 0 at the top).
    codes : (K_t, h, w) uint8 or uint16 — the quantised planes q_j.
    coefficients : (N, 3, K_t + 1) float64 — photo i, channel c over the tile ≈
        ``C[i, c, 0] + Σ_j C[i, c, j + 1] · q_j`` (photo units: linear radiance as in the field;
        the codes as integers).
    eigenvalues : (3N,) float64 — the squared singular values of the tile's 3N × P_t matrix.
    """

    y: int
    x: int
    codes: NDArray
    coefficients: NDArray[np.float64]
    eigenvalues: NDArray[np.float64]

    @property
    def n_planes(self) -> int:
        return int(self.codes.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.codes.shape[1]), int(self.codes.shape[2])


@dataclass(frozen=True)
class Basis:
    """A tiled basis: a grid of tiles of `tile_shape` pixels (the last row and column may be
    smaller), row-major.

    Attributes
    ----------
    shape : (H, W) — the image.
    tile_shape : (h, w) — a tile's size (every tile but those of the last row / column).
    grid : (rows, cols) — tiles down and across.
    tiles : list of Tile, row-major.
    bits : 8 or 16.
    budget : int — the planes per pixel asked for (K).
    n_photos : int — N.
    """

    shape: tuple[int, int]
    tile_shape: tuple[int, int]
    grid: tuple[int, int]
    tiles: list[Tile]
    bits: int
    budget: int
    n_photos: int

    @property
    def n_components(self) -> int:
        """K, the planes per pixel asked for (`mean_planes` is what the tiles got)."""
        return self.budget

    @property
    def mean_planes(self) -> float:
        """Planes per pixel, averaged over the image (what the shader sums)."""
        h, w = self.shape
        return float(sum(t.n_planes * t.shape[0] * t.shape[1] for t in self.tiles) / (h * w))

    @property
    def max_planes(self) -> int:
        return max(t.n_planes for t in self.tiles)

    def planes(self, index: int) -> NDArray[np.float64]:
        """(K_t + 1, h, w) float64 — tile `index`'s ones and codes, as its coefficients multiply."""
        t = self.tiles[index]
        return np.concatenate([np.ones((1, *t.shape)), t.codes.astype(np.float64)])


def photo_matrix(photos: ArrayLike) -> NDArray[np.float32]:
    """(N, H, W, 3) photos → the (3N, P) matrix of their colour planes, rows ordered (i, c)."""
    a = np.asarray(photos, dtype=np.float32)
    if a.ndim != 4 or a.shape[-1] != 3 or a.shape[0] == 0:
        raise ValueError(f"photos must be (N, H, W, 3), got shape {a.shape}")
    n, h, w, _ = a.shape
    return np.ascontiguousarray(a.transpose(0, 3, 1, 2)).reshape(3 * n, h * w)


def _gram(a: NDArray[np.float32]) -> NDArray[np.float64]:
    """A Aᵀ: float32 products per block of pixels (BLAS sgemm, twice dgemm's speed), summed in
    float64 — the top eigenvectors the basis keeps are insensitive to float32 rounding."""
    g = np.zeros((a.shape[0], a.shape[0]))
    for s in range(0, a.shape[1], _BLOCK):
        blk = a[:, s:s + _BLOCK]
        g += blk @ blk.T
    return g


def quantise(planes: NDArray, bits: int = 8) -> tuple[NDArray, NDArray, NDArray]:
    """Planes (K, ...) → codes, offsets (K,), steps (K,): ``plane ≈ offset + step · code``.

    The code range [0, 2^bits − 1] spans each plane's own minimum to maximum.
    """
    if bits not in BITS:
        raise ValueError(f"bits must be one of {BITS}, got {bits}")
    top = 2 ** bits - 1
    flat = planes.reshape(len(planes), -1).astype(np.float64)
    lo = flat.min(axis=1) if flat.size else np.zeros(len(planes))
    hi = flat.max(axis=1) if flat.size else np.zeros(len(planes))
    step = np.where(hi > lo, (hi - lo) / top, 1.0)
    codes = np.rint((flat - lo[:, None]) / step[:, None]).clip(0, top)
    return (codes.astype(np.uint8 if bits == 8 else np.uint16).reshape(planes.shape), lo, step)


def tile_grid(height: int, width: int, tiles: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """((rows, cols), (h, w)): a grid of about `tiles` tiles of near-square h × w pixels covering
    an H × W image (the last row and column take what is left)."""
    if tiles < 1:
        raise ValueError(f"tiles must be at least 1, got {tiles}")
    cols = int(min(max(round((tiles * width / height) ** 0.5), 1), width))
    rows = int(min(max(round(tiles / cols), 1), height))
    th, tw = -(-height // rows), -(-width // cols)
    return (-(-height // th), -(-width // tw)), (th, tw)


def allocate(eigenvalues: Sequence[NDArray], pixels: Sequence[int], budget: float,
             max_planes: int = MAX_TILE_PLANES, group: int = GROUP) -> list[int]:
    """Planes per tile: groups of `group` planes go, one at a time, to the tile whose next group
    has the largest ``Σ λ / (group · P_t)`` (squared-error removed per pixel-plane) until
    ``Σ_t K_t P_t`` would exceed ``budget · Σ_t P_t``.

    Parameters
    ----------
    eigenvalues : per tile, (3N,) squared singular values, largest first (only those above the
        tile's rank threshold: a tile gets no more planes than it has).
    pixels : per tile, P_t.
    budget : planes per pixel on average.
    max_planes : cap per tile.

    Returns
    -------
    list of int — K_t (a multiple of `group` unless the tile's rank is reached).
    """
    total = budget * float(sum(pixels))
    ks = [0] * len(pixels)
    heap = [(-float(np.sum(lam[:group])) / (group * p), t)
            for t, (lam, p) in enumerate(zip(eigenvalues, pixels, strict=True)) if len(lam) and p]
    heapq.heapify(heap)
    used = 0.0
    while heap:
        _, t = heapq.heappop(heap)
        lam, p = eigenvalues[t], pixels[t]
        add = min(group, len(lam) - ks[t], max_planes - ks[t])
        if add <= 0 or used + add * p > total + 1e-9:
            continue
        ks[t] += add
        used += add * p
        if ks[t] < min(len(lam), max_planes):
            heapq.heappush(heap, (-float(np.sum(lam[ks[t]:ks[t] + group])) / (group * p), t))
    return ks


def _refit(m: NDArray[np.float32], codes: NDArray, bits: int) -> NDArray[np.float64]:
    """(3N, K + 1) least-squares coefficients of the rows of `m` (3N, P) on a row of ones and the
    integer codes (K, P): ``C = A D̂ᵀ (D̂ D̂ᵀ)⁻¹``.  Solved in float64 on codes scaled to [0, 1]
    (16-bit codes squared and summed overflow float32's precision); a constant plane, or planes
    that are dependent after rounding, make D̂ D̂ᵀ singular: lstsq takes the minimum-norm
    solution."""
    k, p = codes.shape
    top = float(2 ** bits - 1)
    cross = np.zeros((m.shape[0], k + 1))
    gram = np.zeros((k + 1, k + 1))
    for s in range(0, p, _BLOCK):
        d = np.concatenate([np.ones((1, min(_BLOCK, p - s))),
                            codes[:, s:s + _BLOCK].astype(np.float64) / top])
        cross += m[:, s:s + _BLOCK].astype(np.float64) @ d.T
        gram += d @ d.T
    coef = np.linalg.lstsq(gram, cross.T, rcond=None)[0].T
    coef[:, 1:] /= top
    return coef


def fit_basis(photos: ArrayLike, components: int = DEFAULT_COMPONENTS, bits: int = 8,
              tiles: int = DEFAULT_TILES, max_planes: int = MAX_TILE_PLANES) -> Basis:
    """Per-tile truncated SVDs of the photos, planes shared out by singular values, quantised,
    with refitted coefficients.

    Parameters
    ----------
    photos : (N, H, W, 3) array_like — linear radiance of the N photos (photo units).
    components : int — K, the planes per pixel on average.  With one tile the tile gets K
        planes (at most 3N; fewer if the field's rank is lower: squared singular values under
        10⁻⁶ of the largest are dropped, in every tile).
    bits : 8 or 16 — bits per stored plane value.
    tiles : int — about this many tiles (`tile_grid`); 1 is the global basis.
    max_planes : planes of one tile at most (ignored with one tile).

    Returns
    -------
    Basis
    """
    if components < 1:
        raise ValueError(f"components must be at least 1, got {components}")
    if bits not in BITS:
        raise ValueError(f"bits must be one of {BITS}, got {bits}")
    a = np.asarray(photos, dtype=np.float32)
    n, h, w, _ = a.shape
    full = photo_matrix(a).reshape(3 * n, h, w)
    (rows, cols), (th, tw) = tile_grid(h, w, tiles)
    boxes = [(y, x) for y in range(0, h, th) for x in range(0, w, tw)]
    def tile_matrix(y: int, x: int) -> NDArray[np.float32]:
        return np.ascontiguousarray(full[:, y:y + th, x:x + tw]).reshape(3 * n, -1)

    keep = components if len(boxes) == 1 else max_planes
    eig, pixels = [], []
    for y, x in boxes:
        m = tile_matrix(y, x)
        lam, u = np.linalg.eigh(_gram(m))
        eig.append((np.clip(lam[::-1], 0.0, None), u[:, ::-1][:, :keep].copy()))
        pixels.append(m.shape[1])
    top = max(float(lam[0]) for lam, _ in eig)
    if top <= 0:
        raise ValueError("the photos are all zero: there is nothing to compress")
    # Squared singular values below 10⁻⁶ of a tile's largest are float32 rounding of the Gram
    # matrix (or of the photos), below what 16-bit planes resolve; a tile whose largest is below
    # 10⁻¹² of the image's is black.
    ranks = [int(np.count_nonzero(lam > lam[0] * 1e-6)) if lam[0] > top * 1e-12 else 0
             for lam, _ in eig]
    if len(boxes) == 1:
        ks = [min(components, ranks[0])]
    else:
        ks = allocate([lam[:r] for (lam, _), r in zip(eig, ranks, strict=True)], pixels,
                      components, max_planes)
    out = []
    for (y, x), (lam, u), k in zip(boxes, eig, ks, strict=True):
        m = tile_matrix(y, x)
        hh, ww = min(th, h - y), min(tw, w - x)
        planes = u[:, :k].T.astype(np.float32) @ m
        codes, _, _ = quantise(planes, bits)
        coef = _refit(m, codes, bits)
        out.append(Tile(y, x, codes.reshape(k, hh, ww), coef.reshape(n, 3, k + 1), lam))
    return Basis((h, w), (th, tw), (rows, cols), out, bits, int(components), n)


def basis_coefficients(basis: Basis, weights: ArrayLike) -> list[NDArray[np.float64]]:
    """Per tile, (K_t + 1, 3) — ``a_jc = Σᵢ w_ic C[i, c, j]`` for photo weights (N, 3)."""
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (basis.n_photos, 3):
        raise ValueError(f"weights must be {(basis.n_photos, 3)}, got {w.shape}")
    return [np.einsum("ic,icj->jc", w, t.coefficients) for t in basis.tiles]


def basis_relight(basis: Basis, weights: ArrayLike) -> NDArray[np.float32]:
    """(H, W, 3) float32 — the relit image from the basis: per tile ``a_0 + Σ_j a_j q_j`` (what
    the page draws before exposure, tone mapping and sRGB)."""
    out = np.zeros((*basis.shape, 3), dtype=np.float64)
    for i, (t, a) in enumerate(zip(basis.tiles, basis_coefficients(basis, weights),
                                   strict=True)):
        hh, ww = t.shape
        out[t.y:t.y + hh, t.x:t.x + ww] = np.tensordot(basis.planes(i), a, axes=([0], [0]))
    return out.astype(np.float32)


def energy_kept(basis: Basis) -> float:
    """Fraction of the field's energy ‖A‖² the planes capture (before quantisation)."""
    total = sum(float(np.sum(t.eigenvalues)) for t in basis.tiles)
    kept = sum(float(np.sum(t.eigenvalues[:t.n_planes])) for t in basis.tiles)
    return kept / total if total > 0 else 1.0


def blocks(basis: Basis) -> tuple[NDArray, list[int]]:
    """The planes packed four to a texel into tile-sized blocks of a texture array.

    Block b (four planes of one tile, zero-padded) sits in slice ``b // (rows · cols)`` at grid
    cell ``(b // cols) % rows, b % cols`` (cells of `tile_shape` pixels); tile t's planes
    4g … 4g + 3 are block ``first[t] + g``.  Every block is used, so the texture holds
    Σ_t ⌈K_t / 4⌉ blocks — the mean planes, not the most planes of a tile, times the image.

    Returns
    -------
    codes : (S, rows · h, cols · w, 4) uint8 or uint16 — slice, row (top first), column, plane.
    first : list of int — each tile's first block.
    """
    rows, cols = basis.grid
    th, tw = basis.tile_shape
    n_blocks = [-(-t.n_planes // GROUP) for t in basis.tiles]
    first = np.concatenate([[0], np.cumsum(n_blocks)[:-1]]).astype(int).tolist()
    cells = rows * cols
    slices = max(-(-int(sum(n_blocks)) // cells), 1)
    dtype = np.uint8 if basis.bits == 8 else np.uint16
    out = np.zeros((slices, rows * th, cols * tw, GROUP), dtype=dtype)
    for t, f, nb in zip(basis.tiles, first, n_blocks, strict=True):
        hh, ww = t.shape
        for g in range(nb):
            b = f + g
            s, r, c = b // cells, (b // cols) % rows, b % cols
            part = t.codes[GROUP * g:GROUP * g + GROUP]
            out[s, r * th:r * th + hh, c * tw:c * tw + ww, :len(part)] = part.transpose(1, 2, 0)
    return out, first


def block_origin(basis: Basis, block: int) -> tuple[int, int, int]:
    """(slice, top row, left column) of `block` in the array of `blocks`."""
    rows, cols = basis.grid
    th, tw = basis.tile_shape
    return block // (rows * cols), (block // cols) % rows * th, block % cols * tw


def relative_rmse(estimate: ArrayLike, reference: ArrayLike) -> float:
    """‖estimate − reference‖ / ‖reference‖ over all pixels and channels (linear light)."""
    e = np.asarray(estimate, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    den = float(np.sqrt(np.mean(r * r)))
    return float(np.sqrt(np.mean((e - r) ** 2)) / den) if den > 0 else float("inf")


def resize_photos(photos: Sequence[NDArray] | NDArray, max_pixels: int) -> NDArray[np.float32]:
    """(N, H, W, 3) photos shrunk by area averaging so that H·W ≤ `max_pixels` (unchanged if
    they already fit).  Averaging is linear, so relighting commutes with it."""
    import cv2

    a = np.asarray(photos, dtype=np.float32)
    h, w = a.shape[1:3]
    size = target_size(h, w, max_pixels)
    if size == (h, w):
        return a
    return np.stack([cv2.resize(p, (size[1], size[0]), interpolation=cv2.INTER_AREA)
                     for p in a]).astype(np.float32)


def target_size(height: int, width: int, max_pixels: int) -> tuple[int, int]:
    """(H', W') ≤ (H, W) with the same aspect and H'·W' ≤ `max_pixels`."""
    if max_pixels < 1:
        raise ValueError(f"max pixels must be at least 1, got {max_pixels}")
    if height * width <= max_pixels:
        return height, width
    f = (max_pixels / (height * width)) ** 0.5
    return max(int(height * f), 1), max(int(width * f), 1)
