"""The object under single distant lights of unit irradiance (``ffls relight --direction``).

The linear methods of `ffls.relight.smooth` and `ffls.rti.kriging` (the default) give one
N-vector of weights per direction and the image is their weighted sum of the photos, each
divided by its irradiance (one pass over the field, `ffls.relight.combine.relight_field`).
Methods named in `ffls.rti.bases.ROBUST_METHODS` fit every pixel on its own (reweighting
shadows and highlights) and evaluate that fit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.errors import UsageError
from ffls.relight.combine import Lights, relight_field
from ffls.relight.field import ReflectanceField
from ffls.relight.smooth import DIRECTION_METHODS
from ffls.relight.weights import light_weights_for

DEFAULT_DIRECTION_METHOD = "kriging"  # the best measured (docs/benchmarks.md, RTI)


def parse_direction(text: str) -> NDArray[np.float64]:
    """``"X,Y,Z"`` (stage frame, any length > 0) → (3,) unit vector; `UsageError` otherwise."""
    try:
        v = np.array([float(t) for t in text.split(",")])
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise UsageError(f"--direction must be X,Y,Z (three numbers, not all 0), got '{text}'")
    return v / np.linalg.norm(v)


def _levels(field: ReflectanceField, index: NDArray[np.int64], lights: Lights,
            irradiance: NDArray[np.float64] | None,
            max_pixels: int = 50000) -> NDArray[np.float64]:
    """(N,) `ffls.rti.kriging.photo_levels` of the photos (divided by their irradiance), from the
    mean of RGB over an evenly spaced subset of at most `max_pixels` pixels."""
    from ffls.rti.bases import field_values
    from ffls.rti.kriging import photo_levels

    step = max(1, field.n_pixels // max_pixels)
    grey = sum(field_values(field, index, c)[:, ::step] for c in range(3)) / 3
    if irradiance is not None:
        grey = grey / np.asarray(irradiance, dtype=np.float32)[:, None]
    return photo_levels(grey, lights.directions)


def direction_photo_weights(field: ReflectanceField, lights: Lights,
                            directions: Sequence[ArrayLike], method: str,
                            light_size_deg: float = 0.0,
                            use_irradiance: bool = True) -> NDArray[np.float64]:
    """(K, N_field, 3) weights of every photo of the field for K single lights (RGB equal)."""
    from ffls.rti.kriging import KRIGING_METHODS, disc_kriging_weights

    if method not in DIRECTION_METHODS + KRIGING_METHODS:
        raise UsageError(f"--filter {method} is not linear in the photos; expected one of "
                         f"{DIRECTION_METHODS + KRIGING_METHODS}")
    index = field.index_of(lights.images)
    out = np.zeros((len(directions), field.n_images, 3))
    irradiance = lights.irradiance if use_irradiance else None
    levels = _levels(field, index, lights, irradiance) if method in KRIGING_METHODS else None
    for k, d in enumerate(directions):
        if levels is not None:
            w = disc_kriging_weights(lights.directions, levels, d, light_size_deg)
        else:
            w = light_weights_for(lights.directions, d, method, light_size_deg)
        if irradiance is not None:
            w = w / irradiance
        out[k, index] = w[:, None]
    return out


def render_directions(field: ReflectanceField, lights: Lights, directions: Sequence[ArrayLike],
                      method: str = DEFAULT_DIRECTION_METHOD, light_size_deg: float = 0.0,
                      use_irradiance: bool = True) -> NDArray[np.float32]:
    """(K, H, W, 3) float32 — the object under K distant lights of unit irradiance.

    Parameters
    ----------
    field : the capture's reflectance field.
    lights : the accepted photos, their stage-frame directions and irradiances.
    directions : K stage-frame directions.
    method : a linear method (`ffls.relight.smooth.DIRECTION_METHODS`,
        `ffls.rti.kriging.KRIGING_METHODS`) or a robust per-pixel
        fit (`ffls.rti.bases.ROBUST_METHODS`).
    light_size_deg : radius of a disc light of constant radiance (0: a point light).
    """
    from ffls.rti import bases

    if method in bases.ROBUST_METHODS:
        irr = lights.irradiance if use_irradiance else None
        return bases.render_robust(field, lights, directions, method, light_size_deg, irr)
    w = direction_photo_weights(field, lights, directions, method, light_size_deg,
                                use_irradiance)
    images = relight_field(field, w)
    return images if images.ndim == 4 else images[None]
