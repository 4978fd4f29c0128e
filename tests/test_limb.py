"""Each sphere's depth from its silhouettes in the photos, at l·v = 0 (`ffls.lights.limb`)."""

from __future__ import annotations

import numpy as np
import pytest

from ffls.conventions import rays_to_pixels
from ffls.lights.limb import (
    MIN_PHOTOS,
    depth_along,
    outline_ring_pixels,
    photo_edges,
    silhouette_depth,
)
from ffls.lights.silhouette import silhouette_outline
from ffls.lights.spheres import Sphere, depth_disagreement, fit_center, frame_centers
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


def limb_photos(c: np.ndarray, R: float, n_photos: int, shift_px_per_limb: float,
                noise_px: float, seed: int = 3) -> tuple[list[np.ndarray], np.ndarray]:
    """Edge points of `n_photos` photos, each showing 200° of the outline about another
    direction (the lit side), pulled in by `shift_px_per_limb` × l·v, with noise."""
    rng = np.random.default_rng(seed)
    outline = silhouette_outline(c, R, K, None, n=400)
    centre_px = rays_to_pixels(c[None], K, None)[0]
    outward = outline - centre_px
    outward /= np.linalg.norm(outward, axis=1)[:, None]
    angle = np.arctan2(outward[:, 1], outward[:, 0])
    limb = np.linspace(-0.5, 0.9, n_photos)
    edges = []
    for j, x in enumerate(limb):
        lit = np.cos(angle - 2 * np.pi * j / n_photos) > np.cos(np.radians(100))
        push = -shift_px_per_limb * x + rng.normal(0, noise_px, lit.sum())
        edges.append(outline[lit] + push[:, None] * outward[lit])
    return edges, limb


def test_the_silhouettes_of_all_photos_give_the_depth_at_no_limb_and_the_line_of_sight():
    """Photos whose edges the limb pulls in by 0.08 px per unit of l·v, each showing another
    side of the rim, with 0.05 px of noise and two photos whose edges met the object: from a
    line of sight 0.25 px off, the depth at l·v = 0 is within 0.5 mm of the truth at 1.3 m
    (exact without the noise).
    Each photo's depth along that line of sight (`depth_along`) is off by millimetres, the
    more the more one-sided its arc."""
    c = np.array([0.06, -0.04, 1.3])
    R = 0.025
    z = float(np.linalg.norm(c))
    edges, limb = limb_photos(c, R, 12, shift_px_per_limb=0.08, noise_px=0.05)
    edges[2] = edges[2] + 0.6  # the object's edge, not the sphere's
    edges[7] = edges[7] - 0.5
    off = c + np.array([0.25, 0.0, 0.0]) * z / 700.0  # 0.25 px across the line of sight
    depth, se, per_limb, photos = silhouette_depth(edges, limb, off, R, K)
    assert photos == 12
    assert depth == pytest.approx(z, abs=5e-4)
    assert abs(depth - z) < 3 * se < 5e-3  # the photos' scatter covers the error
    r_px = 700 * R / np.sqrt(z * z - R * R)
    assert per_limb == pytest.approx(z * 0.08 / r_px, rel=0.15)  # too far when lit from front
    along = np.array([depth_along(e, off, R, K) for e in edges])
    along_at_zero = along - per_limb * limb
    assert np.max(np.abs(np.delete(along_at_zero, [2, 7]) - z)) > 3e-3
    # Too few photos, or all lit alike: not measured.
    assert silhouette_depth(edges[:MIN_PHOTOS - 1], limb[:MIN_PHOTOS - 1], off, R, K) is None
    assert silhouette_depth(edges, np.full(len(limb), 0.4), off, R, K) is None
    assert silhouette_depth([None] * 12, limb, off, R, K) is None


@pytest.fixture(scope="module")
def lit_sphere_photos():
    scene = Scene(bounce=False)
    lights = spread_lights(16, theta_max=80)
    images = [render(scene, light, ss=4) for light in lights]
    towards = [scene.stage.directions_to_camera(np.asarray(light["direction"]))
               for light in lights]
    return scene, images, towards


def test_the_limb_pushes_each_photo_s_silhouette_and_all_photos_together_undo_it(
        lit_sphere_photos):
    """Analytic Lambertian renders (14–16 px spheres): a light towards the camera (l·v > 0)
    puts each photo's silhouette depth too far, one from behind too near; the silhouettes of
    all photos at l·v = 0 put it within 0.15 % of the truth (1.5 mm at 1.2 m)."""
    scene, images, towards = lit_sphere_photos
    for c in scene.centers_camera:
        edges, limb = photo_edges(images, towards, c, scene.radius, scene.K)
        depths = np.array([np.nan if e is None else depth_along(e, c, scene.radius, scene.K)
                           for e in edges])
        z = float(np.linalg.norm(c))
        ok = np.isfinite(depths)
        assert ok.sum() >= 12
        slope = np.polyfit(limb[ok], depths[ok] - z, 1)[0]
        assert slope > 2e-3  # metres of depth per unit of l·v
        d0 = silhouette_depth(edges, limb, c, scene.radius, scene.K)[0]
        assert abs(d0 - z) < 1.5e-3 * z


def test_photo_edges_read_only_the_band_the_driver_reads(lit_sphere_photos):
    """The driver reads each outline's band (`outline_ring_pixels`) and no more: photos known
    only there give the same edges as the whole photos."""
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
    whole, _ = photo_edges(images[:6], towards[:6], c, scene.radius, scene.K)
    band, _ = photo_edges([Band(im) for im in images[:6]], towards[:6], c, scene.radius,
                          scene.K)
    assert all(w is not None for w in whole)
    for b, w in zip(band, whole, strict=True):
        np.testing.assert_allclose(b, w, rtol=0, atol=1e-12)


def test_the_plane_weighs_the_shading_s_depth_by_how_far_the_silhouettes_disagree():
    """With three spheres' silhouette depths: a common offset between the two kinds leaves the
    shading's depths (it cannot tilt the plane); a sphere the shading puts 6 mm off while the
    silhouettes agree with the others is brought in line with them; depths that agree
    within the silhouettes' error stay the shading's.  One sphere without a silhouette depth:
    none is used."""
    centres = np.array([[0.1, 0.0, 1.0], [-0.1, 0.0, 1.0], [0.0, 0.1, 1.2], [0.0, -0.1, 0.9]])
    z = np.linalg.norm(centres, axis=1)

    def spheres(limb_offsets, se=2e-4, rms=0.01):
        # Calibrated spheres (eq. (1)'s centre kept beside the shading's, here the same).
        out = [Sphere(c, 0.02, (0.0, 0.0, 12.0), 0.1, 100, silhouette_center=c,
                      limb_depth=None if d is None else (float(zk + d), se))
               for c, zk, d in zip(centres, z, limb_offsets, strict=True)]
        return out, [rms] * len(out)

    common = frame_centers(*spheres([0.004] * 4))
    np.testing.assert_allclose(common, centres, atol=1e-9)
    # The shading puts sphere 2 6 mm too far; the silhouettes have it right.
    pulled = centres.copy()
    pulled[2] *= (z[2] + 0.006) / z[2]
    fixed = frame_centers([Sphere(c, 0.02, (0.0, 0.0, 12.0), 0.1, 100, silhouette_center=c,
                                  limb_depth=(float(zk), 2e-4))
                           for c, zk in zip(pulled, z, strict=True)], [0.01] * 4)
    # To the silhouettes' depths, at the shading's common level (an offset does not tilt).
    moved = np.linalg.norm(fixed, axis=1) - z
    assert np.ptp(moved) < 3e-4  # it was 6 mm
    np.testing.assert_allclose(fixed / np.linalg.norm(fixed, axis=1)[:, None],
                               centres / z[:, None], atol=1e-12)  # the lines of sight stay
    # Agreeing within their 0.2 mm: the shading's depths (0.2 mm on R = 20 mm) stand.
    rng = np.random.default_rng(1)
    agree = frame_centers(*spheres(list(rng.normal(0, 2e-4, 4))))
    np.testing.assert_allclose(np.linalg.norm(agree, axis=1), z, atol=2e-4)
    missing = spheres([0.0, 0.0, 0.0, None])[0]
    missing[2] = Sphere(pulled[2], 0.02, (0.0, 0.0, 12.0), 0.1, 100,
                        silhouette_center=pulled[2], limb_depth=(z[2], 2e-4))
    np.testing.assert_allclose(frame_centers(missing, [0.01] * 4)[2], pulled[2], atol=1e-12)


def test_depth_disagreement_measures_the_excess_error_and_the_common_offset():
    rng = np.random.default_rng(7)
    K = 60
    se = rng.uniform(2e-4, 1e-3, K)
    per_px = rng.uniform(40.0, 160.0, K)  # depth per pixel of radius: z / r
    for tau in (0.0, 0.03):
        d = 0.002 + rng.normal(0, 1, K) * np.sqrt(se ** 2 + (tau * per_px) ** 2)
        t, mu = depth_disagreement(d, se, per_px)
        if tau == 0.0:
            assert t < 0.004
        else:
            assert t == pytest.approx(tau, rel=0.25)
        assert mu == pytest.approx(0.002, abs=4e-4 + 3 * tau * 100 / np.sqrt(K))


def test_the_stage_plane_takes_the_silhouettes_depths_whatever_the_shading_s_start(
        lit_sphere_photos):
    """Two spheres start 0.8 R too far — farther than the calibration may move them — and
    their refined depths stop at the bound.  The calibration says so; the silhouettes'
    depths, which know nothing of the start, are each within 0.15 % of the truth, the same
    from either start, and the plane, which weighs the shading's depths by how far the two
    disagree, tilts less than through the calibrated centres."""
    from ffls.conventions import stage_frame_from_spheres
    from ffls.lights.calibration import calibrate_spheres
    from ffls.lights.model import LightsParams
    from ffls.lights.spheres import SpheresResult

    scene, images, _ = lit_sphere_photos
    photos = [(im, np.zeros(im.shape[:2], bool)) for im in images]
    true_z = scene.stage.axes_camera[2]
    true_depths = np.linalg.norm(scene.centers_camera, axis=1)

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
    pushed_depths = np.array([s.limb_depth[0] for s in pushed.spheres])
    np.testing.assert_allclose(pushed_depths, true_depths, rtol=1.5e-3)
    through_centres = stage_frame_from_spheres([s.center for s in pushed.spheres])
    assert tilt(pushed.stage.axes_camera[2]) < 0.6 * tilt(through_centres.axes_camera[2])
    # Started at the truth, nothing stops at the bound, and the silhouettes say the same.
    exact = calibrate_spheres(start(0.0), photos, params)
    assert not any(exact.calibration["depth_at_bound"])
    assert exact.calibration["limb_plane"] is True
    exact_depths = np.array([s.limb_depth[0] for s in exact.spheres])
    np.testing.assert_allclose(exact_depths, pushed_depths, atol=3e-4)
    # The shading's depths agree with them as well as their own error says: the plane keeps
    # the shading's, as exact as the model is here.
    assert tilt(exact.stage.axes_camera[2]) < 0.05


def test_an_uncalibrated_centre_weighs_in_the_plane_by_its_silhouette_s_depth_error():
    """A sphere the calibration did not refine (no ``silhouette_center``: its centre is
    eq. (1)'s) has the silhouette's depth error z σᵣ / r, not the share of its radius a
    calibrated centre is given: a 5 px sphere 1.2 m away weighs a fraction of a 12 px one's
    in the plane (`frame_weights`), and its depth keeps eq. (1)'s."""
    from ffls.lights.spheres import frame_centers_and_variances, frame_weights

    far = np.array([0.0, -0.3, 1.2])
    near = [np.array([0.2, 0.1, 0.5]), np.array([-0.2, 0.1, 0.5]), np.array([0.0, 0.15, 0.45])]
    spheres = ([Sphere(far, 0.015, (0.0, 0.0, 5.0), 0.09, 120)]
               + [Sphere(c, 0.015, (0.0, 0.0, 12.0), 0.06, 300, silhouette_center=c)
                  for c in near])
    rms = [0.02, 0.013, 0.013, 0.013]
    centers, var = frame_centers_and_variances(spheres, rms)
    np.testing.assert_allclose(centers[0], far, atol=1e-12)
    sigma_sil = np.linalg.norm(far) * 0.09 / np.sqrt(120) / 5.0
    assert np.sqrt(var[0]) == pytest.approx(sigma_sil, rel=1e-9)  # 2.0 mm, not 0.3 mm
    w = frame_weights(spheres, rms)
    assert w.max() == 1.0 and w[0] < 0.1 * w[1:].min()
    np.testing.assert_allclose(frame_centers(spheres, rms), centers)
