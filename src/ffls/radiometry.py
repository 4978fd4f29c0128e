"""Pixel values → linear radiance, with a saturation mask (paper section 4).

The linear combination of photographs must be done on radiance (Masselus et al. 2002, §4):
8-bit and 16-bit pixels go through the inverse camera response, float and RAW files are linear
already.  Saturated pixels are marked so that sphere fits can leave them out.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ffls.io import DecodedImage, read_image

# A pixel is saturated when any channel reaches this fraction of full scale.
SATURATION_FRACTION = 0.995


@dataclass
class LinearImage:
    """A photo as linear radiance.

    Attributes
    ----------
    radiance : (H, W, 3) float32 — linear, in the units of the capture (relative exposure 1).
    saturated : (H, W) bool — pixels where any channel clipped at the sensor's white level.
    """

    radiance: NDArray[np.float32]
    saturated: NDArray[np.bool_]


def srgb_to_linear(values: NDArray) -> NDArray[np.float32]:
    """IEC 61966-2-1 sRGB decoding of values in [0, 1]."""
    v = np.asarray(values, dtype=np.float32)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(values: NDArray) -> NDArray[np.float32]:
    """IEC 61966-2-1 sRGB encoding of linear values (clipped to [0, 1])."""
    v = np.clip(np.asarray(values, dtype=np.float32), 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055).astype(np.float32)


def saturation_mask(decoded: DecodedImage) -> NDArray[np.bool_]:
    """(H, W) True where any channel is at or above `SATURATION_FRACTION` of full scale."""
    if not np.isfinite(decoded.white_level):
        return np.zeros(decoded.shape, dtype=bool)
    limit = SATURATION_FRACTION * decoded.white_level
    return np.any(decoded.pixels >= limit, axis=-1)


def linearize(decoded: DecodedImage, response: str = "linear") -> LinearImage:
    """Turn decoded pixel values into linear radiance.

    Parameters
    ----------
    decoded : DecodedImage
    response : str — ``"linear"`` or ``"srgb"`` for integer images; ignored for float and RAW.

    Returns
    -------
    LinearImage
    """
    saturated = saturation_mask(decoded)
    if decoded.linear:
        radiance = decoded.pixels.astype(np.float32, copy=False)
        if np.isfinite(decoded.white_level):
            radiance = radiance / np.float32(decoded.white_level)
        return LinearImage(radiance, saturated)
    scaled = decoded.pixels.astype(np.float32) / np.float32(decoded.white_level)
    if response == "srgb":
        radiance = srgb_to_linear(scaled)
    elif response == "linear":
        radiance = scaled
    else:
        raise ValueError(f"unknown response {response!r}")
    return LinearImage(radiance, saturated)


def load_radiance(path: str | os.PathLike[str], response: str = "linear") -> LinearImage:
    """Read a photo and return it as linear radiance with its saturation mask."""
    return linearize(read_image(path), response)
