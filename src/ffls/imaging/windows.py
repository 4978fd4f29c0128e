"""Reading only the pixels a fit needs: windows of a photo, and reduced photos for detection.

A 12-megapixel JPEG decodes in tens of milliseconds, but turning all of it into float linear
radiance (`ffls.imaging.linear.linearize`) costs several times that, and the light fits look
at a few percent of the pixels (the spheres).  `load_radiance_windows` decodes the whole file
(JPEG cannot do otherwise) and linearises only the windows asked for; `load_reduced_luminance`
decodes a JPEG at a quarter of its size (the DCT's own scaling, `cv2.IMREAD_REDUCED_COLOR_4`)
or area-averages any other format, for finding the spheres.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ffls.imaging.codec import ImageReadError, read_image
from ffls.imaging.decoded import DecodedImage
from ffls.imaging.linear import Exposure, LinearImage, linearize

# A window: (row0, row1, col0, col1), half-open, in full-resolution pixels.
Window = tuple[int, int, int, int]

JPEG_SUFFIXES = {".jpg", ".jpeg"}


def clip_window(window: Sequence[float], shape: tuple[int, int]) -> Window | None:
    """`window` (r0, r1, c0, c1) clipped to an image of `shape` (H, W); None if empty."""
    h, w = shape
    r0, r1, c0, c1 = (int(round(x)) for x in window)
    r0, c0 = max(0, r0), max(0, c0)
    r1, c1 = min(h, r1), min(w, c1)
    if r1 <= r0 or c1 <= c0:
        return None
    return r0, r1, c0, c1


def circle_window(u: float, v: float, r: float, reach: float = 1.25, pad: float = 4.0
                  ) -> tuple[float, float, float, float]:
    """The window (r0, r1, c0, c1) around an image circle (u, v, r): `reach` radii and `pad`
    pixels each side."""
    half = reach * r + pad
    return (np.floor(v - half), np.ceil(v + half) + 1, np.floor(u - half), np.ceil(u + half) + 1)


def load_radiance_windows(
    path: str | os.PathLike[str],
    windows: Sequence[Sequence[float]],
    response="linear",
    reference_exposure: Exposure | None = None,
) -> LinearImage:
    """A photo as linear radiance inside `windows` only (zero elsewhere), full size.

    The result has the photo's full (H, W) so that pixel indices keep their meaning; outside
    the windows the radiance is 0 and nothing is saturated.  The full-size arrays are
    allocated zeroed (`numpy.zeros`: pages the windows do not touch are never written), and
    the per-pixel work — linearisation, the saturation mask, the exposure scale, non-finite
    values set to NaN — is done on the windows alone.  `RadianceWindows` reads more windows
    of the same decoding later.

    Parameters
    ----------
    path : the photo; windows : (r0, r1, c0, c1) boxes, full-resolution pixels (clipped).
    response, reference_exposure : as `ffls.imaging.linear.load_radiance`.

    Returns
    -------
    LinearImage — ``radiance`` (H, W, 3) float32, ``saturated`` (H, W) bool; ``metadata`` the
    decoder's.

    Raises
    ------
    ImageReadError, ResponseFileError
    """
    photo = RadianceWindows(path, response, reference_exposure)
    photo.read(windows)
    return photo.image


class RadianceWindows:
    """A photo decoded once and linearised window by window, as `load_radiance_windows`.

    ``image`` is the `LinearImage` of what has been read so far (zero radiance and nothing
    saturated elsewhere); `read` linearises more windows into it (a window read before is
    skipped), so a fit may ask for pixels it only knows it needs after a first look (a glossy
    sphere's shadow, once its highlight gave the light: `ffls.lights.driver`).

    Parameters
    ----------
    path : the photo; response, reference_exposure : as `ffls.imaging.linear.load_radiance`.

    Raises
    ------
    ImageReadError, ResponseFileError
    """

    def __init__(self, path: str | os.PathLike[str], response="linear",
                 reference_exposure: Exposure | None = None) -> None:
        self._decoded, self._bgr = _decode_as_stored(Path(path))
        self._response, self._reference = response, reference_exposure
        h, w = self._decoded.shape
        self.image = LinearImage(np.zeros((h, w, 3), dtype=np.float32),
                                 np.zeros((h, w), dtype=bool), 1.0,
                                 dict(self._decoded.metadata))
        self._done: set[Window] = set()

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the photo."""
        return tuple(self._decoded.shape)

    def read(self, windows: Sequence[Sequence[float]]) -> LinearImage:
        """Linearise `windows` (r0, r1, c0, c1; full-resolution pixels, clipped) into
        ``image``, and return it."""
        decoded, image = self._decoded, self.image
        for win in windows:
            box = clip_window(win, decoded.shape)
            if box is None or box in self._done:
                continue
            self._done.add(box)
            r0, r1, c0, c1 = box
            pixels = decoded.pixels[r0:r1, c0:c1]
            if self._bgr:
                pixels = _to_rgb(pixels)
            crop = replace(decoded, pixels=pixels,
                           saturated=None if decoded.saturated is None
                           else decoded.saturated[r0:r1, c0:c1])
            lin = linearize(crop, self._response, self._reference)
            rad = lin.radiance
            if not np.all(np.isfinite(rad)):
                rad = np.where(np.isfinite(rad), rad, np.nan).astype(np.float32)
            image.radiance[r0:r1, c0:c1] = rad
            image.saturated[r0:r1, c0:c1] = lin.saturated
            image.exposure_scale = lin.exposure_scale
        return image


def load_luminance_windows(
    path: str | os.PathLike[str],
    boxes: Sequence[Window | None],
    response="linear",
    reference_exposure: Exposure | None = None,
    shape: tuple[int, int] | None = None,
) -> list[NDArray[np.float32] | None]:
    """Linear luminance of a photo in each of `boxes` (clipped windows; None entries stay
    None), for a percentile image read in windows.

    Raises
    ------
    ImageReadError — also when the photo is not of `shape` (H, W).
    """
    from ffls.display import luminance

    decoded, bgr = _decode_as_stored(Path(path))
    if shape is not None and decoded.shape != tuple(shape):
        raise ImageReadError(f"photo is {decoded.shape[1]}×{decoded.shape[0]} px, the others "
                             f"{shape[1]}×{shape[0]}", Path(path))
    out: list[NDArray[np.float32] | None] = []
    for box in boxes:
        if box is None:
            out.append(None)
            continue
        r0, r1, c0, c1 = box
        pixels = decoded.pixels[r0:r1, c0:c1]
        crop = replace(decoded, pixels=_to_rgb(pixels) if bgr else pixels,
                       saturated=None if decoded.saturated is None
                       else decoded.saturated[r0:r1, c0:c1])
        out.append(luminance(linearize(crop, response, reference_exposure).radiance))
    return out


def gather_radiance(
    path: str | os.PathLike[str],
    rows: NDArray[np.intp],
    cols: NDArray[np.intp],
    response="linear",
    reference_exposure: Exposure | None = None,
) -> tuple[tuple[int, int], NDArray, NDArray, NDArray[np.float32], NDArray[np.bool_], float, dict]:
    """The linear radiance of a photo at (`rows`, `cols`) only, compact (what a worker process
    sends back): ``(shape, rows, cols, radiance (N, 3), saturated (N,), exposure_scale,
    metadata)``, out-of-image pixels dropped; `PixelImage` reads it as a full-size image.

    What the light fits read of a photo is each sphere's pixel set (`SpherePixels`, thinned to
    a few thousand on a large sphere); these are gathered from the decoded file, linearised,
    saturation-tested and scaled alone.
    """
    decoded, bgr = _decode_as_stored(Path(path))
    h, w = decoded.shape
    r = np.asarray(rows, dtype=np.intp).ravel()
    c = np.asarray(cols, dtype=np.intp).ravel()
    ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    r, c = r[ok], c[ok]
    pixels = decoded.pixels[r, c][None]  # (1, N, 3)
    if bgr:
        pixels = pixels[..., ::-1]
    crop = replace(decoded, pixels=np.ascontiguousarray(pixels),
                   saturated=None if decoded.saturated is None else decoded.saturated[r, c][None])
    lin = linearize(crop, response, reference_exposure)
    rad = lin.radiance[0]
    if not np.all(np.isfinite(rad)):
        rad = np.where(np.isfinite(rad), rad, np.nan).astype(np.float32)
    return (h, w), r, c, rad, lin.saturated[0], lin.exposure_scale, dict(decoded.metadata)


class PixelIndex:
    """Where each of a set of known pixels sits, for the photos gathered at those pixels.

    The sorted flat indices are made once for all the photos of a `ScatteredPhotos` (the
    calibration gathers two dozen photos at the same pixels and reads each a score of times),
    and the lookup of a query — a sphere's samples, asked of every photo — is remembered.

    Parameters
    ----------
    shape : (H, W); rows, cols : (P,) int — the known pixels (unique).
    """

    # Queries remembered: each sphere's samples and a few subsets of them.
    MEMO = 64

    def __init__(self, shape: tuple[int, int], rows: NDArray, cols: NDArray) -> None:
        self.shape = (int(shape[0]), int(shape[1]))
        self.flat = np.asarray(rows, dtype=np.int64) * self.shape[1] + np.asarray(cols, np.int64)
        self._order = np.argsort(self.flat, kind="stable")
        self._sorted = self.flat[self._order]
        self._memo: dict[tuple, tuple[NDArray, NDArray, NDArray, NDArray]] = {}

    def lookup(self, rows: NDArray, cols: NDArray) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        """(positions in the known pixels' own order, found) of the query pixels (any equal
        shapes).  Raises IndexError for a pixel outside the image."""
        key = (rows.shape, rows.dtype.str, hash(rows.tobytes()), hash(cols.tobytes()))
        hit = self._memo.get(key)
        if hit is not None and np.array_equal(hit[0], rows) and np.array_equal(hit[1], cols):
            return hit[2], hit[3]
        r, c = (k.astype(np.int64) for k in np.broadcast_arrays(rows, cols))
        h, w = self.shape
        r = np.where(r < 0, r + h, r)
        c = np.where(c < 0, c + w, c)
        if np.any((r < 0) | (r >= h) | (c < 0) | (c >= w)):
            raise IndexError("pixel index out of the image")
        flat = r * w + c
        n = len(self._sorted)
        if n:
            at = np.minimum(np.searchsorted(self._sorted, flat), n - 1)
            found = self._sorted[at] == flat
            pos = self._order[at]
        else:
            found = np.zeros(flat.shape, dtype=bool)
            pos = np.zeros(flat.shape, dtype=np.intp)
        if len(self._memo) >= self.MEMO:
            self._memo.pop(next(iter(self._memo)))
        self._memo[key] = (rows.copy(), cols.copy(), pos, found)
        return pos, found


class PixelImage:
    """A full-size image known at a few pixels (zero elsewhere), read at pixel indices.

    ``image[rows, cols]`` with integer arrays looks the pixels up (`PixelIndex`: a binary
    search in the sorted flat indices, shared by the photos gathered at the same pixels);
    anything else — slices, ``np.asarray``, ufuncs — sees the full-size array, made on first
    use.  The light fits read a photo only at its spheres' pixels, and a zeroed 12-MP float
    image costs 15 ms to make: the sphere calibration reads each of its photos a score of
    times.

    Parameters
    ----------
    shape : (H, W) or (H, W, C); rows, cols : (P,) int — the known pixels (unique).
    values : (P,) or (P, C) — their values.
    index : PixelIndex, optional — of (H, W), `rows`, `cols` (made when omitted).
    """

    def __init__(self, shape: tuple[int, ...], rows: NDArray, cols: NDArray,
                 values: NDArray, index: PixelIndex | None = None) -> None:
        self.shape = tuple(int(x) for x in shape)
        self._index = index if index is not None else PixelIndex(self.shape[:2], rows, cols)
        self._values = np.asarray(values)
        self._dense: NDArray | None = None

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def dtype(self) -> np.dtype:
        return self._values.dtype

    def dense(self) -> NDArray:
        """The full-size array (zero at the pixels not known)."""
        if self._dense is None:
            out = np.zeros(self.shape, dtype=self._values.dtype)
            out.reshape((-1,) + self.shape[2:])[self._index.flat] = self._values
            self._dense = out
        return self._dense

    def __array__(self, dtype=None, copy=None) -> NDArray:
        out = self.dense()
        return out if dtype is None else out.astype(dtype)

    def __getitem__(self, key):
        if (isinstance(key, tuple) and len(key) == 2 and self._dense is None
                and all(isinstance(k, np.ndarray) and k.dtype.kind in "iu" for k in key)):
            pos, found = self._index.lookup(*key)
            if not len(self._values):
                return np.zeros(found.shape + self.shape[2:], self._values.dtype)
            vals = self._values[pos]
            mask = found.reshape(found.shape + (1,) * (vals.ndim - found.ndim))
            return np.where(mask, vals, np.zeros((), dtype=self._values.dtype))
        return self.dense()[key]


class ScatteredPhotos(Sequence):
    """Photos read at a few pixels (`gather_radiance`), as (radiance (H, W, 3), saturated
    (H, W)) `PixelImage` pairs, made on access.

    A full-size image per photo held at once costs more than the photos: 24 zeroed 12-MP
    images are 3.5 GB that the first write of each page must back (transparent huge pages
    make a scattered write touch all of them) — 0.8 s a photo on the 2-core machine.  Read at
    their pixels, the images are never made.  Photos gathered at the same pixels share one
    `PixelIndex`.
    """

    def __init__(self, gathered: Sequence[tuple]) -> None:
        self._gathered = list(gathered)
        self._index: list[PixelIndex] = []
        made: list[tuple[PixelIndex, NDArray, NDArray]] = []
        for g in self._gathered:
            shape, rows, cols = (int(g[0][0]), int(g[0][1])), g[1], g[2]
            same = [idx for idx, r, c in made if idx.shape == shape and
                    np.array_equal(r, rows) and np.array_equal(c, cols)]
            if not same:
                same = [PixelIndex(shape, rows, cols)]
                made.append((same[0], rows, cols))
            self._index.append(same[0])

    def __len__(self) -> int:
        return len(self._gathered)

    def __getitem__(self, index: int) -> tuple[PixelImage, PixelImage]:
        (h, w), rows, cols, radiance, saturated = self._gathered[index][:5]
        idx = self._index[index]
        return (PixelImage((h, w, 3), rows, cols, radiance, idx),
                PixelImage((h, w), rows, cols, saturated, idx))


def _to_rgb(bgr: NDArray) -> NDArray:
    """BGR → RGB copy (OpenCV's, several times faster than a reversed-stride numpy copy)."""
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(bgr), cv2.COLOR_BGR2RGB)


def _decode_as_stored(p: Path) -> tuple[DecodedImage, bool]:
    """`ffls.imaging.codec.read_image`, but an 8/16-bit colour photo stays in OpenCV's BGR
    order (the flip to RGB, a full copy of 36 MB at 12 MP, costs more than the decoding;
    `load_radiance_windows` flips the windows only).  Returns the image and whether it is BGR.
    """
    import cv2

    from ffls.imaging.codec import LDR_SUFFIXES, MAX_PIXELS, _declared_size, read_exif

    suffix = p.suffix.lower()
    if suffix not in LDR_SUFFIXES or not p.is_file():
        return read_image(p), False
    buf = np.fromfile(p, dtype=np.uint8)
    size = _declared_size(buf) if buf.size else None
    if buf.size == 0 or (size is not None and size[0] * size[1] > MAX_PIXELS):
        return read_image(p), False  # its own error message
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION)
    except cv2.error:
        img = None
    if img is None or img.ndim != 3 or img.shape[2] != 3 or img.dtype not in (np.uint8,
                                                                               np.uint16):
        return read_image(p), False  # grey, alpha, float: the general path
    white = 255.0 if img.dtype == np.uint8 else 65535.0
    meta = read_exif(p) if suffix in {".jpg", ".jpeg", ".tif", ".tiff"} else {}
    meta["channels"] = 3
    meta["bit_depth"] = 8 if img.dtype == np.uint8 else 16
    return DecodedImage(img, p, linear=False, white_level=white, metadata=meta), True


def reduced_factor(shape: tuple[int, int], min_size: int = 800) -> int:
    """The reduction (1, 2, 4 or 8) that keeps the larger side of an (H, W) image at least
    `min_size` pixels: detection needs no more, and a JPEG decodes that much smaller for free."""
    big = max(shape)
    for f in (8, 4, 2):
        if big / f >= min_size:
            return f
    return 1


def decode_reduced(path: str | os.PathLike[str], factor: int) -> DecodedImage:
    """Decode a photo at 1/`factor` of its size (each side), values as stored.

    JPEG: OpenCV's reduced decoding (the IDCT at a smaller scale: about a block average, done
    in the decoder, several times faster than a full decode).  Other formats: a full decode,
    then the mean of each `factor` × `factor` block (``cv2.INTER_AREA``).  The image is
    ``ceil(H/factor) × ceil(W/factor)`` for JPEG and ``floor`` for the others; use
    `reduced_factor` and the returned shape, never assume one.
    """
    import cv2

    p = Path(path)
    if factor > 1 and p.suffix.lower() in JPEG_SUFFIXES:
        flag = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                8: cv2.IMREAD_REDUCED_COLOR_8}[factor]
        buf = np.fromfile(p, dtype=np.uint8)
        try:
            img = cv2.imdecode(buf, flag | cv2.IMREAD_IGNORE_ORIENTATION)
        except cv2.error:
            img = None
        if img is None:
            raise ImageReadError("cannot decode image (corrupt, truncated or unsupported)", p)
        from ffls.imaging.codec import read_exif

        meta = read_exif(p)
        meta.update(channels=3, bit_depth=8)
        return DecodedImage(np.ascontiguousarray(img[..., ::-1]), p, linear=False,
                            white_level=255.0, metadata=meta)
    decoded = read_image(p)
    if factor == 1:
        return decoded
    h, w = decoded.shape
    small = cv2.resize(decoded.pixels, (w // factor, h // factor), interpolation=cv2.INTER_AREA)
    sat = None
    if decoded.saturated is not None:
        sat = cv2.resize(decoded.saturated.astype(np.uint8), (w // factor, h // factor),
                         interpolation=cv2.INTER_NEAREST).astype(bool)
    return replace(decoded, pixels=small, saturated=sat)


def load_reduced_luminance(path: str | os.PathLike[str], factor: int, response="linear",
                           reference_exposure: Exposure | None = None) -> NDArray[np.float32]:
    """(h, w) linear luminance of a photo decoded at 1/`factor` (`decode_reduced`)."""
    from ffls.display import luminance

    return luminance(linearize(decode_reduced(path, factor), response,
                               reference_exposure).radiance)
