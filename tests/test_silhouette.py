"""The half-level edge detector and its blur correction (`ffls.lights.silhouette`)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from ffls.lights.silhouette import radial_edges

# Bilinear sampling of the profile spreads an edge by 1/6 px² on average over sub-pixel
# positions, a pixel's box by 1/12 px².
SAMPLING_VARIANCE = 1 / 6 + 1 / 12


def disc_image(radius: float, centre: tuple[float, float], rim_bright: bool, sigma: float,
               ss: int = 12) -> np.ndarray:
    """A disc integrated over each pixel's square (ss × ss samples), then blurred by a
    Gaussian of `sigma` px: uniform, or dimming inwards as 1 − δ/r from the rim — a sphere's
    lit rim at l·v = 0."""
    size = int(2 * radius + 24)
    offsets = (np.arange(ss) + 0.5) / ss - 0.5
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    image = np.zeros((size, size))
    for dy in offsets:
        for dx in offsets:
            d = np.hypot(xx + dx - centre[0], yy + dy - centre[1])
            level = d / radius if rim_bright else 1.0
            image += np.where(d < radius, level, 0.0)
    image /= ss * ss
    return gaussian_filter(image, sigma) if sigma > 0 else image


def median_radius_error(image: np.ndarray, centre: tuple[float, float], radius: float,
                        corrected: bool) -> float:
    pts, _ = radial_edges(image, (centre[0], centre[1], radius), blur_corrected=corrected)
    assert len(pts) > 40
    return float(np.median(np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1])) - radius)


@pytest.mark.parametrize("radius", [8.0, 15.0, 30.0])
@pytest.mark.parametrize("rim_bright", [False, True])
def test_the_blur_correction_takes_the_half_level_point_back_to_the_outline(radius, rim_bright):
    """A blurred disc's half-level crossing lies inside its outline by σ²/(2r) (curvature),
    and by σ²/r more when the rim is its brightest part (the inside level's slope leaking
    across the blurred edge); with σ = 0.7 px, 0.01–0.13 px.  Corrected by `blur_shift`, with
    σ² measured on the profiles themselves, the edge is within a hundredth of a pixel."""
    sigma = 0.7
    centre = (radius + 12.3, radius + 11.7)
    image = disc_image(radius, centre, rim_bright, sigma)
    variance = sigma ** 2 + SAMPLING_VARIANCE
    expected = -variance * ((1.0 / radius if rim_bright else 0.0) + 0.5 / radius)
    raw = median_radius_error(image, centre, radius, corrected=False)
    assert raw == pytest.approx(expected, rel=0.3)
    corrected = median_radius_error(image, centre, radius, corrected=True)
    assert abs(corrected) < 0.015
    assert abs(corrected) < 0.15 * abs(raw) + 0.002  # the pixel grid's phase: ~0.002 px


def test_a_sharp_edge_is_unbiased_over_sub_pixel_positions():
    """Without blur beyond the pixel's own square, one disc's edge moves with where it falls
    on the pixel grid by up to a hundredth of a pixel; over sub-pixel positions the plain
    crossing lies σ²/(2r) inside (σ² the box's and the bilinear sampling's), and the corrected
    one on the outline."""
    radius = 15.0
    raw, corrected = [], []
    for fx, fy in [(0.0, 0.0), (0.25, 0.5), (0.5, 0.25), (0.75, 0.75), (0.4, 0.6), (0.1, 0.9)]:
        centre = (27.0 + fx, 26.0 + fy)
        image = disc_image(radius, centre, rim_bright=False, sigma=0.0)
        raw.append(median_radius_error(image, centre, radius, corrected=False))
        corrected.append(median_radius_error(image, centre, radius, corrected=True))
    assert np.mean(raw) == pytest.approx(-SAMPLING_VARIANCE / (2 * radius), abs=0.003)
    assert abs(np.mean(corrected)) < 0.003
