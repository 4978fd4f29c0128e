"""The percentile image: each pixel's high percentile of the photos' luminance.

Masselus et al. 2002, section 5 singles each sphere out with a matte; ffls finds the spheres in
a per-pixel high percentile over the photos, where every visible side of a sphere is lit in some
photo: a running k-th largest value (`TopK`, `percentile_image`), and for a large photo set
coarse to fine, the candidates found on a reduced decode and the full resolution read only in
windows about them, by a pool of processes (`coarse_percentile`, issue 10).  The candidates
themselves are `ffls.lights.candidates`.

(H, W) float32 linear luminance in the photos' pixels; circles (u, v, r) in full-resolution
pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ffls.errors import CaptureError, FflsError
from ffls.lights.candidates import circle_score, find_candidates
from ffls.lights.silhouette import refine_circle
from ffls.progress import ProgressCallback


class TopK:
    """Running k-th largest value per pixel over a stream of images (O(k) images of memory).

    The k-th largest of n photos is the (1 − k/n) percentile: every side of a sphere lit by
    some photo shows, while a single glint or hot pixel (k ≥ 2) does not.
    """

    def __init__(self, k: int = 2) -> None:
        self.k = max(1, int(k))
        self._top: NDArray[np.float32] | None = None
        self.count = 0

    def add(self, image: NDArray) -> None:
        x = np.asarray(image, dtype=np.float32)[None]
        if self._top is None:
            self._top = np.full((self.k,) + x.shape[1:], -np.inf, dtype=np.float32)
        elif self._top.shape[1:] != x.shape[1:]:
            raise ValueError(f"image size {x.shape[1:]} differs from {self._top.shape[1:]}")
        if self.k == 1:
            # The maximum (NaN wins, as in the sort below): no 12-MP sort per photo.
            np.maximum(self._top[0], x[0], out=self._top[0])
        else:
            stack = np.concatenate([self._top, x])
            stack.sort(axis=0)
            self._top = stack[1:]
        self.count += 1

    def result(self) -> NDArray[np.float32]:
        """(H, W) the k-th largest value seen (the largest when fewer than k images)."""
        if self._top is None:
            raise ValueError("no images")
        k = min(self.k, self.count)
        return np.ascontiguousarray(self._top[self.k - k])



def percentile_image(
    paths: Sequence[Path],
    load: Callable[[Path], NDArray],
    max_photos: int = 48,
    progress: ProgressCallback | None = None,
    k: int = 1,
) -> tuple[NDArray[np.float32], list[str]]:
    """Per-pixel high percentile of the luminance of up to `max_photos` evenly spread photos.

    Parameters
    ----------
    paths : the photos; load : path → (H, W) luminance (may raise `FflsError`: skipped).

    Returns
    -------
    image : (H, W) float32 — the k-th largest value per pixel.
    skipped : list of str — messages for photos that could not be read.

    Notes
    -----
    k = 1 (the maximum) by default: each point of a sphere's rim is then seen under the photo
    that lights it best, which keeps the rim bright all round.  With 16 photos the second
    largest already leaves the rim dim enough to bias the silhouette centres by 0.2 px
    (measured on tests/sphere_scene.py), against 0.02 px for the maximum; a stray bright pixel
    only costs a few edge points, which the robust centre fit discounts.
    """
    n = len(paths)
    if n == 0:
        raise CaptureError("no photos")
    pick = sorted(set(np.linspace(0, n - 1, min(n, max_photos)).round().astype(int).tolist()))
    acc = TopK(k)
    skipped = []
    for i, idx in enumerate(pick):
        try:
            acc.add(load(paths[idx]))
        except (FflsError, ValueError) as exc:
            skipped.append(str(exc))
        if progress:
            progress(i + 1, len(pick))
    if acc.count == 0:
        raise CaptureError(f"none of the photos could be read ({skipped[0]})")
    return acc.result(), skipped


def coarse_percentile(
    paths: Sequence[Path],
    response,
    reference,
    full_shape: tuple[int, int],
    factor: int,
    max_photos: int = 48,
    progress: ProgressCallback | None = None,
    hints: Sequence[Sequence[float]] | None = None,
    jobs: int = 1,
) -> tuple[NDArray[np.float32], list | None]:
    """The percentile image of a large photo set, read coarse to fine (issue 10: 12 MP speed).

    The photos are decoded at 1/`factor` (`ffls.imaging.windows.decode_reduced`), the
    candidates found and screened there (`find_candidates`); then the same photos are read
    again at full resolution in windows around the surviving candidates only
    (`ffls.imaging.windows.load_radiance_windows`), and each window's percentile replaces the
    upsampled coarse one, so that the silhouettes are fitted at full resolution.  The photos
    are read by `jobs` processes (each keeps the maximum of its share; k = 1).

    Returns
    -------
    percentile : (H, W) float32 — full size: full-resolution inside the windows, the coarse
        percentile upsampled elsewhere (for the overview figure).
    candidates : list of (circle (u, v, r) full-resolution pixels, score, reason), or None
        with `hints`.
    """
    import cv2

    from ffls.imaging.windows import circle_window, clip_window

    n = len(paths)
    pick = sorted(set(np.linspace(0, n - 1, min(n, max_photos)).round().astype(int).tolist()))
    chosen = [paths[i] for i in pick]
    jobs = max(1, min(int(jobs), len(chosen)))
    chunks = [chosen[j::jobs] for j in range(jobs)]
    done = [0]

    def tick(count: int) -> None:
        done[0] += count
        if progress:
            progress(done[0], 2 * len(chosen))

    parts = _map(_max_reduced, [(c, factor, response, reference) for c in chunks], jobs, tick)
    images = [im for im, _ in parts if im is not None]
    if not images:
        skipped = [m for _, msgs in parts for m in msgs]
        raise CaptureError(f"none of the photos could be read ({skipped[0] if skipped else '?'})")
    small = images[0]
    for im in images[1:]:
        if im.shape == small.shape:
            np.maximum(small, im, out=small)

    def up(c):  # reduced pixel → full pixel (pixel centres at integers, blocks of `factor`)
        return (factor * (c[0] + 0.5) - 0.5, factor * (c[1] + 0.5) - 0.5, factor * c[2])

    if hints:
        found = None
        circles = [tuple(float(x) for x in c) for c in hints]
    else:
        found = [(up(c), s, r) for c, s, r in find_candidates(small, min_radius=3.0)]
        circles = [c for c, _, r in found if r is None]
    h, w = full_shape
    pct = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR).astype(np.float64)
    if not circles:
        return pct, found
    # Windows reach past the ring `circle_score` reads (1.35 r + 2) and the edge profiles
    # (± 15 px about the outline).
    boxes = [clip_window(circle_window(u, v, r, reach=1.4, pad=18), (h, w))
             for u, v, r in circles]
    parts = _map(_max_windows, [(c, boxes, response, reference, (h, w)) for c in chunks], jobs,
                 tick)
    for k, box in enumerate(boxes):
        crops = [part[k] for part in parts if part[k] is not None]
        if box is None or not crops:
            continue
        top = crops[0]
        for c in crops[1:]:
            np.maximum(top, c, out=top)
        r0, r1, c0, c1 = box
        pct[r0:r1, c0:c1] = top
    if found is not None:
        # Re-fit each surviving circle at full resolution (the Hough circle was coarse).
        refined = []
        for c, sc, reason in found:
            if reason is None:
                rc = refine_circle(pct, c)
                if rc is None:
                    reason = "no clean silhouette at full resolution"
                else:
                    c, sc = rc, circle_score(pct, rc)["score"]
            refined.append((c, sc, reason))
        found = refined
    return pct, found


def _max_reduced(task) -> tuple[NDArray[np.float32] | None, list[str]]:
    """Worker: the maximum luminance of photos decoded at 1/factor, and the read errors."""
    from ffls.imaging.windows import load_reduced_luminance

    paths, factor, response, reference = task
    acc, skipped = None, []
    for p in paths:
        try:
            lum = load_reduced_luminance(p, factor, response, reference)
        except (FflsError, ValueError) as exc:
            skipped.append(str(exc))
            continue
        if acc is None:
            acc = lum.astype(np.float32, copy=True)
        elif lum.shape == acc.shape:
            np.maximum(acc, lum, out=acc)
    return acc, skipped


def _max_windows(task) -> list[NDArray[np.float32] | None]:
    """Worker: the maximum luminance of photos in each full-resolution window."""
    from ffls.imaging.windows import load_luminance_windows

    paths, boxes, response, reference, shape = task
    tops: list[NDArray[np.float32] | None] = [None] * len(boxes)
    for p in paths:
        try:
            crops = load_luminance_windows(p, boxes, response, reference, shape)
        except (FflsError, ValueError):
            continue
        for k, crop in enumerate(crops):
            if crop is None:
                continue
            if tops[k] is None:
                tops[k] = crop.astype(np.float32, copy=True)
            else:
                np.maximum(tops[k], crop, out=tops[k])
    return tops


def _map(fn, tasks: list, jobs: int, tick: Callable[[int], None] | None = None) -> list:
    """`fn` over `tasks` (each a tuple whose first item is a list of photos), in `jobs`
    processes when more than one; `tick(len(photos))` as each finishes."""
    if jobs <= 1 or len(tasks) <= 1:
        out = []
        for t in tasks:
            out.append(fn(t))
            if tick:
                tick(len(t[0]))
        return out
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(fn, t) for t in tasks]
        out = []
        for t, fut in zip(tasks, futures, strict=True):
            out.append(fut.result())
            if tick:
                tick(len(t[0]))
    return out
