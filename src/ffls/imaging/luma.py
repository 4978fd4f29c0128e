"""Reading a colour JPEG's luma alone, for fits that need luminance only (issue 10: 12-MP speed).

A colour JPEG stores Y′CbCr, its Y′ the JFIF luma of the gamma-encoded codes,
Y′ = 0.299 R′ + 0.587 G′ + 0.114 B′ (ITU-T T.871, section 7).  Decoding Y′ alone skips the
chroma's inverse DCT, its upsampling and the colour conversion.  On the 2-core machine a
4000 × 3000 JPEG decodes in 24 ms as luma against 117 ms in colour (OpenCV and Pillow alike,
medians of 5 × 20 photos).  The light fits of matte spheres read one luminance a pixel, so
for them the luma is all a photo has to give.

The luma reading departs from the colour one (Rec. 709 luminance of the linearised colours) in
two ways.  `check_luma` measures both on a few of the capture's photos, read both ways at the
spheres' pixels, before the luma reading is used:

* **Linearity.**  The linearised luma, T(Y′) with T the code → radiance transfer, is the
  luminance itself for a neutral pixel (R′ = G′ = B′ = Y′).  For a coloured one it is the
  luminance times a factor that depends on the chroma and, for the sRGB curve (not a pure
  power law), a little on the level.  The shading fits need radiance proportional to the
  light: a constant factor does not matter, a level-dependent one would.  It is measured as
  the spread of T(Y′) / luminance between brightness bins (`level_spread`).
* **Saturation.**  Y′ reaches full scale only when every channel does, so a coloured pixel
  clips in one channel while its luma is still below white.  The luma's clip level is lowered
  to ``SATURATION_FRACTION`` · white / ρ, with ρ the largest R′G′B′ maximum over Y′ seen on
  the spheres (`clip_code`).  A colour-saturated sample below that level lowers it further.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ffls.imaging.linear import SATURATION_FRACTION, Exposure

# JFIF luma weights of gamma-encoded R′G′B′ (ITU-T T.871 / ISO 10918-5, section 7).
JFIF_LUMA = (0.299, 0.587, 0.114)

# The linearised luma may depart from the luminance, between brightness bins, by at most this
# share of it: under the 1.7 % an 8-bit code is worth at mid-grey once linearised (2.2 / 128).
LINEARITY_TOLERANCE = 0.01

# Samples darker than this luma code do not enter the checks: one code is 3 % of their value.
MIN_CHECK_CODE = 32

# ρ is measured on the samples at or above this luma code when there are enough of them.
RHO_MIN_CODE = 128

JPEG_SUFFIXES = {".jpg", ".jpeg"}

# Start-of-frame markers (ISO 10918-1, table B.1): SOF0–SOF15 but DHT, JPG and DAC.
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def jpeg_frame(buf: NDArray[np.uint8]) -> tuple[int, int] | None:
    """(sample precision in bits, number of components) from a JPEG's frame header; None when
    the bytes are not a JPEG or the header is not found in them."""
    data = memoryview(np.ascontiguousarray(buf).data).cast("B")
    n = len(data)
    if n < 4 or data[0] != 0xFF or data[1] != 0xD8:
        return None
    i = 2
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length
            i += 2
            continue
        length = (data[i + 2] << 8) | data[i + 3]
        if marker in _SOF:
            if i + 10 > n:
                return None
            return int(data[i + 4]), int(data[i + 9])
        if marker == 0xDA or length < 2:  # scan data before any frame header
            return None
        i += 2 + length
    return None


def decode_luma(path: str | os.PathLike[str]) -> tuple[NDArray[np.uint8], dict[str, Any]] | None:
    """The luma plane Y′ (H, W) uint8 of an 8-bit, three-component JPEG, and the photo's
    metadata (as `ffls.imaging.windows` gives it: EXIF, ``channels`` 3, ``bit_depth`` 8).

    None for anything else (greyscale, CMYK, 12-bit, not a JPEG, unreadable): the caller reads
    it in colour, whose errors name the problem.
    """
    import cv2

    from ffls.imaging.codec import MAX_PIXELS, _declared_size, read_exif

    p = Path(path)
    if p.suffix.lower() not in JPEG_SUFFIXES or not p.is_file():
        return None
    buf = np.fromfile(p, dtype=np.uint8)
    if jpeg_frame(buf) != (8, 3):
        return None
    size = _declared_size(buf)
    if size is None or size[0] * size[1] > MAX_PIXELS:
        return None
    try:
        luma = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
    except cv2.error:
        return None
    if luma is None or luma.ndim != 2 or luma.dtype != np.uint8:
        return None
    meta = read_exif(p)
    meta["channels"] = 3
    meta["bit_depth"] = 8
    return luma, meta


def linearize_luma(codes: NDArray[np.uint8], path: str | os.PathLike[str], metadata: dict,
                   response: str, reference_exposure: Exposure | None = None,
                   clip_code: float = 256.0
                   ) -> tuple[NDArray[np.float32], NDArray[np.bool_], float]:
    """Luma codes (N,) of a photo → (linear values (N,), saturated (N,), exposure scale) by
    `ffls.imaging.linear.linearize`, the colour reading's own transfer and exposure rule; the
    transfer must be one for all channels (``"srgb"``, ``"auto"``, ``"linear"``).  A code at or
    above `clip_code` is saturated."""
    from ffls.imaging.decoded import DecodedImage
    from ffls.imaging.linear import linearize

    if response not in ("srgb", "auto", "linear"):
        raise ValueError(f"the luma reading needs one transfer for all channels, not {response!r}")
    codes = np.asarray(codes, dtype=np.uint8).reshape(1, -1, 1)
    decoded = DecodedImage(codes, Path(path), linear=False, white_level=255.0,
                           metadata=metadata, saturated=codes[..., 0] >= clip_code)
    lin = linearize(decoded, response, reference_exposure)
    return lin.radiance[0, :, 0], lin.saturated[0], lin.exposure_scale


def gather_luminance(
    path: str | os.PathLike[str],
    rows: NDArray[np.intp],
    cols: NDArray[np.intp],
    response: str,
    reference_exposure: Exposure | None,
    clip_code: float,
) -> tuple[tuple[int, int], NDArray, NDArray, NDArray[np.float32], NDArray[np.bool_], float,
           dict] | None:
    """A photo's linear luma at (`rows`, `cols`), as `ffls.imaging.windows.gather_radiance`
    returns its radiance but one value a pixel: ``(shape, rows, cols, luminance (N,),
    saturated (N,), exposure_scale, metadata)``, out-of-image pixels dropped.

    A sample is saturated when its luma code is at or above `clip_code` (`check_luma`).  None
    when the photo is not an 8-bit colour JPEG (`decode_luma`).
    """
    got = decode_luma(path)
    if got is None:
        return None
    luma, meta = got
    h, w = luma.shape
    r = np.asarray(rows, dtype=np.intp).ravel()
    c = np.asarray(cols, dtype=np.intp).ravel()
    ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    r, c = r[ok], c[ok]
    lum, saturated, scale = linearize_luma(luma[r, c], path, meta, response,
                                           reference_exposure, clip_code)
    return (h, w), r, c, lum, saturated, scale, meta


@dataclass(frozen=True)
class LumaCheck:
    """Whether a capture's photos may be read by their luma (`check_luma`).

    Attributes
    ----------
    usable : bool.
    clip_code : float — luma codes at or above this are saturated (`gather_luminance`).
    chroma_ratio : float — ρ, the largest max(R′, G′, B′) / Y′ on the spheres (99.5th
        percentile of the samples at or above `RHO_MIN_CODE`).
    level_spread : float — the spread of the linearised luma over the luminance between
        brightness bins, relative to its median (≤ `LINEARITY_TOLERANCE` to be usable).
    photos : int — photos read both ways.
    reason : str or None — why it is not usable.
    """

    usable: bool
    clip_code: float
    chroma_ratio: float
    level_spread: float
    photos: int
    reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"mode": "jpeg-luma" if self.usable else "colour",
                "luma_clip_code": float(self.clip_code), "chroma_ratio": float(self.chroma_ratio),
                "level_spread": float(self.level_spread), "photos_checked": int(self.photos),
                "reason": self.reason}


def not_usable(reason: str) -> LumaCheck:
    return LumaCheck(False, float("nan"), float("nan"), float("nan"), 0, reason)


def level_spread(luma_codes: NDArray, ratio: NDArray, bins: int = 8) -> float:
    """Spread (max − min) of the median of `ratio` over `bins` brightness bins of equal counts
    of `luma_codes`, relative to the overall median.  A level-independent factor gives 0 and
    quantisation noise averages out within a bin; a transfer that is not proportional does
    not."""
    if len(ratio) < 4 * bins:
        return float("nan")
    order = np.argsort(luma_codes, kind="stable")
    medians = [np.median(ratio[part]) for part in np.array_split(order, bins)]
    return float((max(medians) - min(medians)) / np.median(ratio))


def check_luma(
    paths: list[Path],
    rows: NDArray[np.intp],
    cols: NDArray[np.intp],
    response: Any,
    reference_exposure: Exposure | None = None,
) -> LumaCheck:
    """Read `paths` in colour and by their luma at (`rows`, `cols`) (the spheres' pixels) and
    say whether the luma reading may stand for the colour one (module docstring).

    Parameters
    ----------
    paths : a few photos of the capture, spread over its lights.
    rows, cols : (N,) int — the pixels the fits read.
    response : the capture's ``[camera] response``.
    """
    from ffls.display import luminance
    from ffls.imaging.windows import gather_radiance

    if not (isinstance(response, str) and response in ("srgb", "auto", "linear")):
        return not_usable("the response curve is not one transfer for all channels")
    codes_all, ratio_all, rho_all, clipped_luma = [], [], [], []
    read = 0
    for p in paths:
        got = decode_luma(p)
        if got is None:
            return not_usable(f"{Path(p).name} is not an 8-bit colour JPEG")
        luma = got[0]
        shape, r, c, rgb, sat, scale, _ = gather_radiance(p, rows, cols, response,
                                                          reference_exposure)
        if tuple(shape) != luma.shape:
            return not_usable(f"{Path(p).name}: its luma and colour planes differ in size")
        y = luma[r, c].astype(np.float64)
        codes = _colour_codes(rgb * np.float32(scale), response)  # (N, 3) R′G′B′, 0–255
        lum_colour = luminance(rgb).astype(np.float64)
        lum_luma = linearize_luma(luma[r, c], p, {}, response)[0].astype(np.float64) / scale
        bright = (y >= MIN_CHECK_CODE) & ~sat
        rho_all.append(np.stack([y[bright], codes[bright].max(axis=1) / y[bright]]))
        clipped_luma.append(y[sat])
        keep = bright & (lum_colour > 0)
        codes_all.append(y[keep])
        ratio_all.append(lum_luma[keep] / lum_colour[keep])
        read += 1
    if not read:
        return not_usable("no photo to check")
    y_rho = np.concatenate(rho_all, axis=1)
    # ρ where clipping can happen: at half scale and above, where a code's rounding moves it by
    # 0.8 % at most (at code 32 by 3 %, which would lower the clip level for nothing).
    upper = y_rho[1, y_rho[0] >= RHO_MIN_CODE]
    rho_v = upper if len(upper) >= 100 else y_rho[1]
    rho = float(np.percentile(rho_v, 99.5)) if len(rho_v) else 1.0
    clip = SATURATION_FRACTION * 255.0 / max(rho, 1.0)
    seen = np.concatenate(clipped_luma)
    if len(seen):
        # Any sample a channel clipped in is saturated read by its luma too.
        clip = min(clip, float(seen.min()))
    spread = level_spread(np.concatenate(codes_all), np.concatenate(ratio_all))
    if not np.isfinite(spread):
        return LumaCheck(False, clip, rho, spread, read,
                         "too few lit sphere pixels to compare the two readings")
    if spread > LINEARITY_TOLERANCE:
        return LumaCheck(False, clip, rho, spread, read,
                         f"the linearised luma departs from the luminance by {100 * spread:.1f} % "
                         "between levels (coloured light or spheres)")
    return LumaCheck(True, clip, rho, spread, read)


def _colour_codes(linear: NDArray, response: str) -> NDArray[np.float64]:
    """Linear values (fraction of full scale) → the 8-bit codes they came from (0–255)."""
    from ffls.display import linear_to_srgb

    v = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    if response in ("srgb", "auto"):
        v = linear_to_srgb(v).astype(np.float64)
    return 255.0 * v
