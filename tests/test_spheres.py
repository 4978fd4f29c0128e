"""Sphere detection, silhouette edges, centres by equation (1), pixel geometry — on exact
analytic renders (tests/sphere_scene.py) whose sphere centres are known."""

import numpy as np
import pytest

from ffls.conventions import angle_between_deg, pixels_to_rays, rays_to_pixels
from ffls.lights.detect import detect_spheres
from ffls.lights.footprint import box_footprint, footprint_from_name, gaussian_footprint
from ffls.lights.percentile import TopK
from ffls.lights.silhouette import silhouette_outline
from ffls.lights.sphere_pixels import intersect_sphere, sphere_pixels, sphere_read_pixels
from ffls.lights.spheres import fit_center
from sphere_scene import Scene, render, spread_lights

DISTORTION = (-0.2, 0.08, 0.001, -0.0005, 0.0)


def _percentile(scene, n=16, ss=4):
    acc = TopK(1)
    for light in spread_lights(n):
        acc.add(render(scene, light, ss=ss)[..., 0])
    return acc.result()


@pytest.fixture(scope="module")
def plain():
    sc = Scene()
    return sc, _percentile(sc)


@pytest.fixture(scope="module")
def distorted():
    sc = Scene(distortion=DISTORTION)
    return sc, _percentile(sc)


def _match(found, truth):
    """Index of the true sphere nearest each found centre."""
    return [int(np.argmin(np.linalg.norm(truth - c, axis=1))) for c in found]


def test_eq1_recovers_an_exact_silhouette_with_distortion():
    K = Scene().K
    C = np.array([0.07, -0.04, 1.3])
    R = 0.025
    edge = silhouette_outline(C, R, K, DISTORTION, n=200)
    # Every silhouette ray satisfies eq. (1): ‖C‖² − R² − (s·C)² = 0.
    s = pixels_to_rays(edge, K, DISTORTION)
    assert np.max(np.abs(C @ C - R * R - (s @ C) ** 2)) < 1e-12
    fitted, res = fit_center(edge, R, K, DISTORTION)
    assert np.linalg.norm(fitted - C) < 1e-7
    assert np.max(np.abs(res)) < 1e-6
    # Without undoing the distortion the same pixels give a different centre.
    wrong, _ = fit_center(edge, R, K, None)
    assert np.linalg.norm(wrong - C) > 1e-3


def test_topk_is_the_kth_largest():
    rng = np.random.default_rng(0)
    stack = rng.random((9, 5, 4)).astype(np.float32)
    acc = TopK(3)
    for img in stack:
        acc.add(img)
    assert np.array_equal(acc.result(), np.sort(stack, axis=0)[-3])


@pytest.mark.parametrize("which", ["plain", "distorted"])
def test_detection_finds_four_spheres_to_a_tenth_of_a_pixel(which, request):
    sc, pct = request.getfixturevalue(which)
    res = detect_spheres(pct, sc.radius, sc.K, sc.distortion)
    assert len(res.spheres) == 4
    truth = sc.centers_camera
    idx = _match([s.center for s in res.spheres], truth)
    assert sorted(idx) == [0, 1, 2, 3]
    for s, j in zip(res.spheres, idx, strict=True):
        px = rays_to_pixels(np.stack([s.center, truth[j]]), sc.K, sc.distortion)
        # Silhouettes alone (eq. 1): a twentieth of a pixel laterally, ~0.3 % in depth.
        assert np.linalg.norm(px[0] - px[1]) < 0.05
        assert abs(np.linalg.norm(s.center) / np.linalg.norm(truth[j]) - 1) < 3e-3
        assert s.edge_residual_px < 0.2
    # The stage frame from the fitted centres is the scene's own frame.
    # (Depth is the weakest: a 0.2 % radius error tilts the stage by ~0.3° here; the shading
    # calibration of ffls.lights fixes it, see tests/test_lights.py.)
    assert np.all(angle_between_deg(res.stage.axes_camera, sc.stage.axes_camera) < 0.6)


def test_hints_override_detection(plain):
    sc, pct = plain
    hints = [[round(v, 0) for v in c] for c in sc.circles()[:3]]  # rough, and only three
    res = detect_spheres(pct, sc.radius, sc.K, sc.distortion, hints=hints)
    assert res.hinted and len(res.spheres) == 3
    # exactly the three hinted spheres (circles() follows centers_camera), each found once
    idx = _match([s.center for s in res.spheres], sc.centers_camera)
    assert sorted(idx) == [0, 1, 2], idx


def test_a_round_object_of_another_size_is_not_a_sphere():
    # A large grey ball in the middle (the "object"): 2.4 × the spheres' image radius.
    sc = Scene(occluders=[((0.0, 0.0, 0.035), 0.06, 0.5)])
    res = detect_spheres(_percentile(sc, n=12), sc.radius, sc.K)
    assert len(res.spheres) == 4
    assert all(s.circle_px[2] < 20 for s in res.spheres)


def test_sphere_pixels_geometry():
    sc = Scene(distortion=DISTORTION)
    C = sc.centers_camera[0]
    sp = sphere_pixels(C, sc.radius, sc.K, sc.distortion, (sc.height, sc.width),
                       box_footprint(4), min_cos_view=0.3)
    assert len(sp) > 200
    assert np.allclose(np.linalg.norm(sp.normals, axis=-1), 1.0)
    assert np.allclose(np.linalg.norm(sp.points - C, axis=-1), sc.radius)
    assert np.all(sp.cos_view >= 0.3)
    # The sub-rays really pass through their pixels' footprints.
    uv = rays_to_pixels(sp.points.reshape(-1, 3), sc.K, sc.distortion).reshape(len(sp), -1, 2)
    centre = np.stack([sp.cols, sp.rows], axis=-1)[:, None, :]
    assert np.allclose(uv - centre, box_footprint(4).offsets[None], atol=1e-6)
    # Moving the sphere keeps the rays and moves the geometry with it.
    moved = sp.moved(C + [1e-4, 0, 0], sc.radius)
    assert np.allclose(moved.rays, sp.rays)
    assert np.allclose(np.linalg.norm(moved.points - C - [1e-4, 0, 0], axis=-1), sc.radius)


def test_intersection_and_footprints():
    t, hit = intersect_sphere(np.array([[0, 0, 1.0], [1.0, 0, 0]]), [0, 0, 2.0], 0.5)
    assert hit.tolist() == [True, False] and t[0] == pytest.approx(1.5)
    g = gaussian_footprint(0.5, 6)
    assert g.weights.sum() == pytest.approx(1.0) and g.reach == pytest.approx(1.0 - 1 / 6)
    assert footprint_from_name("center").offsets.shape == (1, 2)
    assert footprint_from_name("box3").weights.shape == (9,)
    with pytest.raises(ValueError, match="unknown pixel footprint"):
        footprint_from_name("round")


def test_the_matte_leaves_out_what_stands_in_front_of_a_sphere():
    # A small dark ball between the camera and sphere 0, covering part of its disc.
    sc0 = Scene()
    e = np.radians(sc0.elevation_deg)
    to_camera = np.array([np.cos(e), 0.0, np.sin(e)])
    blocker = sc0.centers_stage[0] + 0.06 * to_camera + np.array([0.0, 0.012, 0.0])
    sc = Scene(occluders=[(tuple(blocker), 0.01, 0.04)])
    res = detect_spheres(_percentile(sc, n=12), sc.radius, sc.K)
    assert len(res.spheres) == 4
    k = _match([s.center for s in res.spheres], sc.centers_camera).index(0)
    holes = res.spheres[k].excluded
    # The blocker's image (radius ≈ 6 px) is masked, the other spheres are whole.
    assert 60 < len(holes) < 250
    assert all(len(s.excluded) == 0 for i, s in enumerate(res.spheres) if i != k)
    u, v = rays_to_pixels(sc.stage.points_to_camera(blocker[None]), sc.K)[0]
    assert np.median(np.hypot(np.array(holes)[:, 1] - u, np.array(holes)[:, 0] - v)) < 6
    # … and its pixels are not among the sphere's shading pixels.
    sp = res.pixels()[k]
    assert not set(zip(sp.rows.tolist(), sp.cols.tolist(), strict=True)) & set(holes)


def test_a_large_sphere_is_thinned_to_the_pixel_cap_and_read_where_it_is_fitted():
    # A sphere of ~150 px radius: one ray a pixel, thinned to the cap (`--sphere-pixels`).
    K = np.array([[4000.0, 0, 400], [0, 4000.0, 300], [0, 0, 1]])
    C, R, shape = np.array([0.0, 0.0, 1.0]), 0.0375, (600, 800)
    counts = {}
    for cap in (1000, 4000):
        sp = sphere_pixels(C, R, K, None, shape, max_pixels_one_ray=cap)
        assert sp.rays.shape[1] == 1                    # one ray a pixel
        assert len(sp) <= cap          # the lattice stride is whole: up to the cap
        read = set(zip(*sphere_read_pixels(C, R, K, None, shape, max_pixels_one_ray=cap),
                       strict=True))
        assert set(zip(sp.rows.tolist(), sp.cols.tolist(), strict=True)) <= read
        counts[cap] = len(sp)
    assert counts[4000] > 2.5 * counts[1000]


def test_refine_circle_finds_a_rim_that_darkens_all_round():
    """Every light in front of the sphere (DiLiGenT): the rim darkens towards the edge all
    round, and the profiles' first rule drops it; the circle is found under the relaxed rule,
    as `fit_sphere` does (an 8-bit JPEG of DiLiGenT's ball found no sphere before)."""
    from ffls.lights.silhouette import refine_circle

    h, w, ss = 160, 180, 8
    u0, v0, r0 = 91.3, 77.6, 52.4
    yy, xx = np.mgrid[0:h * ss, 0:w * ss]
    x = (xx + 0.5) / ss - 0.5
    y = (yy + 0.5) / ss - 0.5
    rho2 = ((x - u0) ** 2 + (y - v0) ** 2) / r0 ** 2
    # Lit from the camera: N·V = √(1 − ρ²), 0 at the outline; a dark cloth around.
    fine = np.where(rho2 < 1.0, np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0)), 0.01)
    image = fine.reshape(h, ss, w, ss).mean(axis=(1, 3))
    u, v, r = refine_circle(image, (u0 + 2.5, v0 - 2.0, r0 * 0.95))
    assert abs(u - u0) < 0.1 and abs(v - v0) < 0.1
    # The half-level point of a rim falling to zero lies inside the outline; within a pixel.
    assert r0 - 1.0 < r < r0


def test_the_old_homes_still_export_what_moved_out():
    """`ffls.lights.spheres` and `ffls.lights.detect` were split into rooms of one concept
    each; the public names that moved stay importable from the old modules, the same objects."""
    import importlib

    moved = {
        ("spheres", "footprint"): "Footprint box_footprint gaussian_footprint footprint_from_name",
        ("spheres", "silhouette"): "silhouette_outline outline_circle radial_edges sign_step "
                                   "profile_half_width refine_circle outline_edges",
        ("spheres", "sphere_pixels"): "SpherePixels intersect_sphere cell_offsets cell_span "
                                      "sphere_read_pixels sphere_pixels occluded_pixels "
                                      "ONE_RAY_FROM_PX MAX_CELL_SPAN",
        ("detect", "percentile"): "TopK percentile_image coarse_percentile",
        ("detect", "candidates"): "circle_score find_circles find_candidates HOUGH_PER_ATTEMPT "
                                  "SIZE_RANGE",
        ("detect", "evidence"): "coplanar_evidence plane_screen candidate_record EVIDENCE "
                                "evidence_of assemble_spheres sphere_chroma light_reaches "
                                "screen_spheres drop_spheres limit_spheres PLANE_SLACK "
                                "EDGE_ERROR_PX GLOSSY_EDGE_ERROR_PX GLOSSY_SIZE_SHARE "
                                "SHADING_FAIL_SHARE SHADING_MIN_PHOTOS SCREEN_PHOTOS "
                                "MAX_CHROMA_DIFFERENCE",
    }
    for (old, new), names in moved.items():
        old_mod = importlib.import_module(f"ffls.lights.{old}")
        new_mod = importlib.import_module(f"ffls.lights.{new}")
        for name in names.split():
            assert getattr(old_mod, name) is getattr(new_mod, name), f"{old}.{name}"


def test_a_sphere_without_an_outline_fit_round_trips_through_the_json_cache():
    # A glossy sphere whose centre came from its circle has no edge residual (NaN): the
    # detection cache (`allow_nan=False`, as JSON wants) must still be written, and read back
    # as NaN; any other non-finite figure (a record's) is written as null.
    import json

    from ffls.files import finite_or_none
    from ffls.lights.spheres import Sphere

    s = Sphere(np.array([0.1, -0.2, 1.5]), 0.03, (120.0, 80.0, 20.0), float("nan"), 0)
    text = json.dumps(s.to_dict(), allow_nan=False)
    back = Sphere.from_dict(json.loads(text))
    assert np.isnan(back.edge_residual_px) and np.allclose(back.center, s.center)
    record = {"fit": {"rms": float("inf"), "per": [1.0, float("nan")]}, "ok": (2.0, 3)}
    assert finite_or_none(record) == {"fit": {"rms": None, "per": [1.0, None]}, "ok": [2.0, 3]}
