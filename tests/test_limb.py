"""Each sphere's depth from its silhouette photo by photo (`ffls.lights.limb`)."""

from __future__ import annotations

import numpy as np
import pytest

from ffls.lights.limb import (
    MIN_PHOTOS,
    depth_along,
    limb_intercept,
    outline_ring_pixels,
    photo_depths,
)
from ffls.lights.silhouette import silhouette_outline
from ffls.lights.spheres import Sphere, fit_center, frame_centers
from sphere_scene import Scene, render, spread_lights

K = np.array([[700.0, 0.0, 79.5], [0.0, 700.0, 59.5], [0.0, 0.0, 1.0]])


def test_depth_along_the_line_of_sight_needs_no_more_than_half_the_outline():
    """An exact outline gives the depth exactly.  On half an outline with 0.1 px of noise the
    depth along the known line of sight scatters half as much as eq. (1)'s fit in three
    dimensions, which trades the radius for a shift of the centre towards the arc."""
    c = np.array([0.06, -0.04, 1.3])
    R = 0.025
    z = float(np.linalg.norm(c))
    outline = silhouette_outline(c, R, K, None, n=200)
    assert depth_along(outline, c, R, K) == pytest.approx(z, rel=1e-9)
    upper = outline[outline[:, 1] < np.mean(outline[:, 1])]
    outward = upper - outline.mean(axis=0)
    outward /= np.linalg.norm(outward, axis=1)[:, None]
    rng = np.random.default_rng(0)
    along, free = [], []
    for _ in range(40):
        pts = upper + rng.normal(0, 0.1, len(upper))[:, None] * outward
        along.append(depth_along(pts, c, R, K))
        free.append(np.linalg.norm(fit_center(pts, R, K, initial=c)[0]))
    assert abs(np.mean(along) - z) < 5e-4
    assert np.std(free) > 1.6 * np.std(along)
    # A uniform push outwards is a larger outline: the depth falls as z · (1 − δ/r).
    r_px = 700 * R / np.sqrt(z * z - R * R)
    assert depth_along(upper + 0.05 * outward, c, R, K) == pytest.approx(
        z * (1 - 0.05 / r_px), rel=2e-4)


def test_limb_intercept_is_the_depth_at_no_limb_and_ignores_stray_photos():
    rng = np.random.default_rng(3)
    x = np.linspace(-0.6, 0.9, 14)
    z = 1.5 + 0.015 * x + rng.normal(0, 5e-4, len(x))
    z[[2, 9]] += [0.08, -0.06]  # two photos whose edges met the object
    d0, se, beta = limb_intercept(z, x)
    assert d0 == pytest.approx(1.5, abs=1e-3)
    assert beta == pytest.approx(0.015, abs=2e-3)
    assert 0 < se < 1e-3
    # Too few photos, or all lit alike: the line is not measured.
    assert limb_intercept(z[:MIN_PHOTOS - 1], x[:MIN_PHOTOS - 1]) is None
    assert limb_intercept(z, np.full(len(x), 0.4) + 0.01 * x) is None


@pytest.fixture(scope="module")
def lit_sphere_photos():
    scene = Scene(bounce=False)
    lights = spread_lights(16, theta_max=80)
    images = [render(scene, light, ss=4) for light in lights]
    towards = [scene.stage.directions_to_camera(np.asarray(light["direction"]))
               for light in lights]
    return scene, images, towards


def test_the_limb_pushes_each_photo_s_silhouette_and_the_intercept_undoes_it(lit_sphere_photos):
    """Analytic Lambertian renders (14–16 px spheres): a light towards the camera (l·v > 0)
    puts each photo's silhouette depth too far, one from behind too near; at l·v = 0 the depth
    is within 0.2 % of the truth, and nearer it than the photos' median."""
    scene, images, towards = lit_sphere_photos
    for c in scene.centers_camera:
        depths, limb = photo_depths(images, towards, c, scene.radius, scene.K)
        z = float(np.linalg.norm(c))
        ok = np.isfinite(depths)
        assert ok.sum() >= 12
        slope = np.polyfit(limb[ok], depths[ok] - z, 1)[0]
        assert slope > 2e-3  # metres of depth per unit of l·v
        d0, _, _ = limb_intercept(depths, limb)
        assert abs(d0 - z) < 2e-3 * z
        assert abs(d0 - z) < 0.7 * abs(np.median(depths[ok]) - z)


def test_photo_depths_read_only_the_band_the_driver_reads(lit_sphere_photos):
    """The driver reads each outline's band (`outline_ring_pixels`) and no more: photos known
    only there give the same depths as the whole photos."""
    scene, images, towards = lit_sphere_photos
    circles = scene.circles()
    rows, cols = outline_ring_pixels(circles, (scene.height, scene.width))

    class Band:
        def __init__(self, image):
            self.full = image
            self.shape = image.shape

        def __getitem__(self, key):
            r, c = key
            known = np.zeros(self.shape[:2], bool)
            known[rows, cols] = True
            return np.where(known[r, c][..., None], self.full[r, c], 0.0)

    c = scene.centers_camera[1]
    whole, _ = photo_depths(images[:6], towards[:6], c, scene.radius, scene.K)
    band, _ = photo_depths([Band(im) for im in images[:6]], towards[:6], c, scene.radius,
                           scene.K)
    np.testing.assert_allclose(band, whole, rtol=0, atol=1e-12)


def test_the_plane_takes_the_limb_depths_of_every_sphere_or_of_none():
    centres = np.array([[0.1, 0.0, 1.0], [-0.1, 0.0, 1.0], [0.0, 0.1, 1.2]])
    spheres = [Sphere(c, 0.02, (0.0, 0.0, 10.0), 0.1, 100) for c in centres]
    np.testing.assert_allclose(frame_centers(spheres), centres)
    limbed = [Sphere(c, 0.02, (0.0, 0.0, 10.0), 0.1, 100,
                     limb_depth=(float(np.linalg.norm(c)) + 0.004, 1e-3)) for c in centres]
    half = frame_centers(limbed)
    np.testing.assert_allclose(np.linalg.norm(half, axis=1),
                               np.linalg.norm(centres, axis=1) + 0.002, atol=1e-12)
    # Same lines of sight.
    np.testing.assert_allclose(half / np.linalg.norm(half, axis=1)[:, None],
                               centres / np.linalg.norm(centres, axis=1)[:, None], atol=1e-12)
    np.testing.assert_allclose(frame_centers(limbed[:2] + spheres[2:]), centres)


def test_a_depth_left_at_the_calibration_s_bound_gives_the_plane_to_the_limb_depths(
        lit_sphere_photos):
    """Two spheres start 0.8 R too far — farther than the calibration may move them — and
    their refined depths stop at the bound.  The calibration says so, and the stage's plane
    then takes the mean with the silhouettes' limb depths, which know nothing of the start:
    it tilts less than the plane through the calibrated centres; an unmoved start sets
    neither."""
    from ffls.conventions import stage_frame_from_spheres
    from ffls.lights.calibration import calibrate_spheres
    from ffls.lights.model import LightsParams
    from ffls.lights.spheres import SpheresResult

    scene, images, _ = lit_sphere_photos
    photos = [(im, np.zeros(im.shape[:2], bool)) for im in images]
    true_z = scene.stage.axes_camera[2]

    def start(push: float) -> SpheresResult:
        spheres = []
        for k, c in enumerate(scene.centers_camera):
            moved = c + (push * scene.radius if k < 2 else 0.0) * c / np.linalg.norm(c)
            spheres.append(Sphere(moved, scene.radius, tuple(scene.circles()[k]), 0.05, 200,
                                  moved.copy()))
        return SpheresResult(spheres, stage_frame_from_spheres([s.center for s in spheres]),
                             (scene.height, scene.width), scene.K, np.zeros(5))

    def tilt(z: np.ndarray) -> float:
        return float(np.degrees(np.arccos(min(1.0, abs(float(z @ true_z))))))

    params = LightsParams(bounce=False)
    pushed = calibrate_spheres(start(0.8), photos, params)
    assert pushed.calibration["depth_at_bound"][:2] == [True, True]
    assert pushed.calibration["limb_plane"] is True
    assert all(s.limb_depth is not None for s in pushed.spheres)
    through_centres = stage_frame_from_spheres([s.center for s in pushed.spheres])
    assert tilt(pushed.stage.axes_camera[2]) < 0.6 * tilt(through_centres.axes_camera[2])
    # Started at the truth, nothing stops at the bound and the plane is the shading's.
    exact = calibrate_spheres(start(0.0), photos, params)
    assert not any(exact.calibration["depth_at_bound"])
    assert exact.calibration["limb_plane"] is False
    assert all(s.limb_depth is None for s in exact.spheres)
    assert tilt(exact.stage.axes_camera[2]) < 0.05
