"""Glossy spheres without circle hints (issue 10, item 3): found by their highlights, centred by
their highlights and their shadows on the floor (`ffls.lights.glossy_detect`,
`ffls.lights.glossy_fit`)."""

from __future__ import annotations

import numpy as np
import pytest

from ffls.capture.manifest import load_capture
from ffls.conventions import angle_between_deg, normalize, pixels_to_rays, rays_to_pixels
from ffls.display import luminance
from ffls.imaging.codec import read_exr
from ffls.lights.driver import estimate_capture_lights
from ffls.lights.glossy import glossy_pixels, highlight_candidates, highlight_sigma
from ffls.lights.glossy_detect import choose_by_reflection, log_max_image, reflected_at_peaks
from ffls.lights.glossy_fit import HIGHLIGHT_SIGMA_PX, fit_photo_light, refine_glossy_centres
from ffls.lights.glossy_spheres import _found_about_its_outline, _second_start
from ffls.lights.silhouette import outline_circle
from ffls.lights.spheres import Sphere
from sphere_scene import Scene, directional, render, spread_lights, write_capture

# Four black glossy spheres (albedo 3 %, a sharp Phong lobe) on a grey floor: dark discs whose
# highlights are two or three pixels across, their shadows on the floor clean steps.
SCENE = Scene(width=320, height=240, f=1000.0, albedo=0.03, floor_albedo=0.3, specular=0.5,
              shininess=400.0)


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    folder = tmp_path_factory.mktemp("glossy")
    # Lights up to 60° from the zenith: one 73° from it behind the spheres (128° from the view)
    # puts every highlight within 2 px of the rim, where its centre is off by 0.4–2.6° even at
    # the true centres (`ffls.lights.glossy.highlight_sigma`), 0.97° for the photo.
    truth = write_capture(folder, SCENE, spread_lights(8, seed=1, theta_max=60.0), ss=3)
    text = (folder / "ffls.toml").read_text()
    (folder / "ffls.toml").write_text(text.replace("[spheres]\n", '[spheres]\nkind = "glossy"\n'))
    stack = np.stack([luminance(np.asarray(read_exr(folder / t["image"]), np.float64))
                      for t in truth["lights"]])
    return folder, truth, stack


def test_small_highlights_are_centred_to_a_fraction_of_a_pixel(capture):
    # A highlight of two or three pixels: its centroid is quantised (±0.5 px, 2.7° on a 21 px
    # sphere); the vertex of a quadric fitted to its logarithm is not.
    _, truth, stack = capture
    errs = []
    for j, t in enumerate(truth["lights"]):
        for c in SCENE.centers_camera:
            sp = glossy_pixels(c, SCENE.radius, SCENE.K, None, stack[j].shape)
            y = stack[j][sp.rows, sp.cols]
            hs = highlight_candidates(y, np.zeros(len(y), bool), sp, c, SCENE.radius, SCENE.K)
            if hs and hs[0].normal @ hs[0].view > 0.5:
                errs.append(angle_between_deg(hs[0].direction, t["direction_camera"]))
    assert len(errs) >= 24
    assert np.median(errs) < 0.25


def test_highlights_and_shadows_pin_the_centres(capture):
    # Start 1.5 px off across the line of sight and 2 cm too deep (what a glossy silhouette
    # gives): the fit must come back to the true centres.
    _, _, stack = capture
    true = SCENE.centers_camera
    rng = np.random.default_rng(4)
    start = []
    for c in true:
        uv = rays_to_pixels(c[None], SCENE.K)[0] + rng.uniform(-1.5, 1.5, 2)
        start.append(pixels_to_rays(uv[None], SCENE.K)[0] * (np.linalg.norm(c) + 0.02))
    got, info = refine_glossy_centres(stack, np.array(start), SCENE.radius, SCENE.K)
    assert "refused" not in info
    off_px = [np.linalg.norm(rays_to_pixels(g[None], SCENE.K)[0] - rays_to_pixels(c[None],
                                                                                  SCENE.K)[0])
              for g, c in zip(got, true, strict=True)]
    assert max(off_px) < 0.1
    assert np.max(np.abs(np.linalg.norm(got, axis=1) - np.linalg.norm(true, axis=1))) < 0.002


def test_a_far_start_is_spent_by_fitting_again_about_the_first_result(capture):
    # The fit's weak prior holds each centre near its start.  Started 8 px across and 4 cm too
    # deep (a glossy disc found well off its outline), one fit keeps a little of that start in
    # its depths; fitted again about its own result (the default), it ends where a close start
    # ends, whatever the start.
    _, _, stack = capture
    true = SCENE.centers_camera

    def start(off_px: float, deeper: float) -> np.ndarray:
        rng = np.random.default_rng(4)
        out = []
        for c in true:
            d = rng.normal(size=2)
            uv = rays_to_pixels(c[None], SCENE.K)[0] + off_px * d / np.linalg.norm(d)
            out.append(pixels_to_rays(uv[None], SCENE.K)[0] * (np.linalg.norm(c) + deeper))
        return np.array(out)

    near, far = start(1.5, 0.02), start(8.0, 0.04)
    once, info_once = refine_glossy_centres(stack, far, SCENE.radius, SCENE.K, restarts=0)
    again, info = refine_glossy_centres(stack, far, SCENE.radius, SCENE.K)
    close, _ = refine_glossy_centres(stack, near, SCENE.radius, SCENE.K)
    assert "refused" not in info and "refused" not in info_once

    def depth_error(c: np.ndarray) -> float:
        return float(np.max(np.abs(np.linalg.norm(c, axis=1) - np.linalg.norm(true, axis=1))))

    assert depth_error(once) > depth_error(again) + 1e-4
    assert np.max(np.linalg.norm(again - close, axis=1)) < 5e-5
    assert min(info["moved_px"]) > 6.0  # counted from the given start


def test_glossy_spheres_found_without_hints_give_the_light_within_half_a_degree(capture):
    folder, truth, _ = capture
    data = estimate_capture_lights(load_capture(folder), jobs=1, use_cache=False)
    assert len(data.spheres) == 4  # no sphere missed, nothing else kept
    for s in data.spheres:
        assert np.min(np.linalg.norm(SCENE.centers_camera - np.asarray(s.center), axis=1)) < 1e-3
    assert all(e.ok for e in data.entries)
    errs = [angle_between_deg(e.direction_camera, t["direction_camera"])
            for e, t in zip(data.entries, truth["lights"], strict=True)]
    assert max(errs) < 0.5


def _mirror_pixels(centers: np.ndarray, radius: float, K: np.ndarray, light: np.ndarray
                   ) -> np.ndarray:
    """(K, 2) where each sphere mirrors the distant light `light` (camera frame) to the camera:
    the normal halves the view and the light (fixed point, exact to 1e-12)."""
    out = []
    for c in centers:
        n = normalize(light - normalize(c))
        for _ in range(50):
            n = normalize(light - normalize(c + radius * n))
        out.append(rays_to_pixels((c + radius * n)[None], K)[0])
    return np.array(out)


def test_a_chrome_spheres_inner_ring_loses_to_its_outline_by_the_reflections():
    # Two spheres' best-scored circles are "rings" (0.7 of the outline, a quarter of it
    # higher in the image: what a chrome sphere mirroring the dark room shows), which hold
    # most of the highlights.  Their reflections disagree with the other spheres'; the
    # outlines' agree, and they are chosen, whatever order the alternatives come in.
    rng = np.random.default_rng(3)
    lights = [directional_camera(rng) for _ in range(20)]
    centers = SCENE.centers_camera
    peaks = [_mirror_pixels(centers, SCENE.radius, SCENE.K, L) for L in lights]
    outlines = [outline_circle(c, SCENE.radius, SCENE.K) for c in centers]
    rings = [(u, v - 0.25 * r, 0.7 * r) for u, v, r in outlines]
    held_by_ring = np.mean([np.hypot(p[0, 0] - rings[0][0], p[0, 1] - rings[0][1])
                            < 0.95 * rings[0][2] for p in peaks])
    assert held_by_ring > 0.6  # the ring alone would be taken for the sphere
    groups = [[rings[0], outlines[0]], [outlines[1], rings[1]], [rings[2], outlines[2]],
              [outlines[3]]]
    picks = choose_by_reflection(groups, peaks, SCENE.radius, SCENE.K)
    assert picks == [1, 0, 1, 0]
    # At the true outline every sphere gives the light to a small fraction of a degree (the
    # rough eq. (1) centre of the circle), on the ring tens of degrees off.
    d_out = reflected_at_peaks(outlines[0], peaks, SCENE.radius, SCENE.K)
    d_ring = reflected_at_peaks(rings[0], peaks, SCENE.radius, SCENE.K)
    held = np.isfinite(d_ring[:, 0])
    err_out = [angle_between_deg(d, L) for d, L in zip(d_out, lights, strict=True)]
    err_ring = [angle_between_deg(d, L) for d, L, h in zip(d_ring, lights, held, strict=True)
                if h]
    assert max(err_out) < 0.5 and np.median(err_ring) > 5.0
    # Two spheres that disagree do not say which is wrong: nothing is changed.
    assert choose_by_reflection(groups[:2], peaks, SCENE.radius, SCENE.K) == [0, 0]


def _log_disc(shape, circle, inside, outside=0.0) -> np.ndarray:
    """A log-maximum image: `outside` everywhere, `inside` within the circle (u, v, r)."""
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    cu, cv, r = circle
    return np.where(np.hypot(u - cu, v - cv) <= r, inside, outside)


def test_a_candidate_found_inside_or_around_an_outline_that_is_seen_is_that_sphere():
    # A chrome sphere (outline 25.4 px) whose lower half mirrors the floor a little darker
    # than itself: Hough may find its inner ring (18 px, higher) or a circle about it and its
    # reflection of the floor (29.6 px, 6 px lower; the grid's glossy stage at 24 photos).
    outline = (100.0, 100.0, 25.4)
    image = _log_disc((200, 200), outline, 2.0)
    image = np.where(_log_disc((200, 200), (100.0, 106.0, 29.6), 1.0) > 0, np.maximum(
        image, 0.5), image)  # the floor's reflection, brighter than the floor
    ring, around = (100.0, 94.0, 18.0), (97.0, 106.0, 29.6)
    assert _found_about_its_outline(image, ring, outline)
    assert _found_about_its_outline(image, around, outline)
    # Or a smaller circle astride its upper rim (28 px, 12.7 px higher, on a 35.4 px sphere:
    # the grid's hand-held stage at 24 photos, seed 3, rendered on another machine).
    front = (100.0, 100.0, 35.4)
    astride = (100.0, 87.3, 28.0)
    assert _found_about_its_outline(_log_disc((200, 200), front, 2.0), astride, front)
    # No sphere of that size there: a shiny part 29.6 px across (uniform inside, so no outline
    # is seen where a sphere fitted onto the floor's plane would be), and one 18 px across on
    # the plain floor.  Nor is a circle that does not hold the outline's centre.
    big_part, small_part = _log_disc((200, 200), around, 2.0), _log_disc((200, 200), ring, 2.0)
    assert not _found_about_its_outline(big_part, around, outline)
    assert not _found_about_its_outline(small_part, ring, outline)
    assert not _found_about_its_outline(image, (140.0, 100.0, 29.6), outline)
    assert not _found_about_its_outline(_log_disc((200, 200), astride, 2.0), astride, front)


def directional_camera(rng: np.random.Generator) -> np.ndarray:
    """A distant light above the stage (up to 60° from its zenith), camera frame."""
    stage = SCENE.stage
    theta, phi = np.radians(rng.uniform(5.0, 60.0)), rng.uniform(0.0, 2.0 * np.pi)
    d = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    return normalize(stage.directions_to_camera(d[None])[0])


def _with_shiny_balls(folder, balls: list) -> tuple[Scene, list, list]:
    """The module's glossy stage with shiny balls of the object (stage centre, radius) as
    glossy as the spheres, lit by the module's eight lights; found without hints.  Returns
    the scene, the errors of the accepted photos' lights (degrees) and the candidates."""
    scene = Scene(width=320, height=240, f=1000.0, albedo=0.03, floor_albedo=0.3,
                  specular=0.5, shininess=400.0, glossy=tuple(range(4 + len(balls))),
                  occluders=[(c, rb, 0.03) for c, rb in balls])
    truth = write_capture(folder, scene, spread_lights(8, seed=1, theta_max=60.0), ss=3)
    text = (folder / "ffls.toml").read_text()
    (folder / "ffls.toml").write_text(text.replace("[spheres]\n", '[spheres]\nkind = "glossy"\n'))
    data = estimate_capture_lights(load_capture(folder), jobs=1, use_cache=False)
    assert len(data.spheres) == 4  # no sphere missed, no ball kept
    for s in data.spheres:
        assert np.min(np.linalg.norm(scene.centers_camera - np.asarray(s.center), axis=1)) < 1e-3
    errs = [angle_between_deg(e.direction_camera, t["direction_camera"])
            for e, t in zip(data.entries, truth["lights"], strict=True) if e.ok]
    return scene, errs, data.extra["candidates"]


def test_shiny_parts_of_the_object_are_told_from_the_glossy_spheres(tmp_path):
    # Three shiny balls of the object, as glossy as the spheres: one of 0.6 R on the floor
    # between two spheres (eq. (1) with R puts it 18 R off the plane; started on the plane
    # instead, its disc is 13 px where a sphere would be 22 px), one of radius R on a post
    # 2 R above the table, in the middle, and one the same at the frame's edge, cut by it.
    # The raised one pulls the joint fit of the centres: with the cut one in view too, a real
    # sphere ended 4.3 R off the plane and the ball nearer, so the farthest was a real sphere,
    # and dropping it lost the capture (the rest's fit refused, 6.4 standard errors; stop 16).
    # The candidate without which the others agree is the ball: the four spheres stay, and
    # each ball is rejected with its reason.
    r = SCENE.radius
    scene, errs, candidates = _with_shiny_balls(
        tmp_path, [((0.085, 0.0, -0.4 * r), 0.6 * r), ((0.0, 0.0, 2.0 * r), r),
                   ((0.0, -0.17, 2.0 * r), r)])
    rejected = [c for c in candidates if c["reason"]]
    balls = [rays_to_pixels(scene.stage.points_to_camera(np.array([c]))[0][None], scene.K)[0]
             for c, _, _ in scene.occluders]
    for uv, why in zip(balls, ("size", "plane", "frame"), strict=True):
        near = [c for c in rejected if np.hypot(c["circle_px"][0] - uv[0],
                                                c["circle_px"][1] - uv[1]) < 3.0]
        assert len(near) == 1 and near[0]["evidence"] == why, (uv, rejected)
    assert len(errs) == 8 and max(errs) < 0.5


def test_a_shiny_ball_the_frame_cuts_is_not_taken_for_a_glossy_sphere(tmp_path):
    # A ball of the spheres' size and finish on a post 2 R above the table, at the frame's
    # edge: its disc is cut, eq. (1) put it 12 cm off, the joint fit of the centres refused,
    # and it stayed as a fifth sphere (lights up to 1.19° off).  Its outline and shadow cannot
    # be measured: it is rejected as such, and the four spheres give the lights.
    _, errs, candidates = _with_shiny_balls(tmp_path, [((0.0, -0.17, 2.0 * SCENE.radius),
                                                        SCENE.radius)])
    cut = [c for c in candidates if c["evidence"] == "frame"]
    u, _, rr = cut[0]["circle_px"] if len(cut) == 1 else (np.nan,) * 3
    assert len(cut) == 1 and u - rr < 0  # the ball, reaching past the left edge
    assert len(errs) == 8 and max(errs) < 0.5


def test_glossy_spheres_under_a_hand_held_lamp_are_centred_with_its_distances(tmp_path):
    # A point light 3.7–6.2 stage radii away (0.45–0.75 m from spheres 0.12 m from the stage
    # centre; the grid's hand-held lamp is 3.6–6.4): each sphere sees it from another
    # direction, up to 20° apart, so no distant light agrees with the four highlights.  The
    # distant fit of the centres refused (eq. (1)'s centres stood, centimetres off) or, where
    # it was accepted, bent the centres to fit; fitted with each light's distance, the centres
    # are within 1.5 mm (all about 1 mm too near, 0.09 % of their distance, from wherever the
    # fit starts, the true centres too: a bias of the near model not found yet), the distances
    # within 2 %, and the lights within half a degree.
    rng = np.random.default_rng(7)
    lights = []
    for t in spread_lights(8, seed=1, theta_max=60.0):
        d = np.asarray(t["direction"], dtype=np.float64)
        r = float(rng.uniform(0.45, 0.75))
        lights.append({"type": "point", "intensity": 2.0 * r * r,
                       "position": (r * np.asarray(d)).tolist()})
    truth = write_capture(tmp_path, SCENE, lights, ss=3)
    text = (tmp_path / "ffls.toml").read_text()
    (tmp_path / "ffls.toml").write_text(text.replace("[spheres]\n", '[spheres]\nkind = "glossy"\n'))
    data = estimate_capture_lights(load_capture(tmp_path), jobs=1, use_cache=False)
    assert len(data.spheres) == 4
    for s in data.spheres:
        assert np.min(np.linalg.norm(SCENE.centers_camera - np.asarray(s.center), axis=1)) < 1.5e-3
    refinement = [c["glossy_refinement"] for c in data.extra["candidates"]
                  if c["reason"] is None][0]
    assert refinement["model"] == "near"
    true_d = [float(np.linalg.norm(np.asarray(t["position_camera"])
                                   - SCENE.centers_camera.mean(axis=0))) for t in truth["lights"]]
    np.testing.assert_allclose(refinement["light_distances"], true_d, rtol=0.02)
    assert all(e.ok for e in data.entries)
    errs = [angle_between_deg(e.direction_camera, t["direction_camera"])
            for e, t in zip(data.entries, truth["lights"], strict=True)]
    assert max(errs) < 0.5


@pytest.mark.parametrize("near", [False, True])
def test_a_grazing_lights_shadows_fix_it_where_its_highlights_do_not(near):
    # Lights 10–20° above the floor put every highlight near a rim, where its centre fixes
    # the light poorly (0.08–0.26° off for distant lights, the four spheres' directions
    # weighted by their stated errors); their shadows, long on the floor, fix it.  At the
    # true centres the highlights and shadows together are within 0.06° of the light, and a
    # lamp's distance within 1 %.
    rng = np.random.default_rng(3)
    R, K, C = SCENE.radius, SCENE.K, SCENE.centers_camera
    m = C.mean(axis=0)
    highlight_errs, errs = [], []
    for theta, phi in zip(rng.uniform(70.0, 80.0, 4), rng.uniform(0.0, 360.0, 4), strict=True):
        light = directional(theta, phi)
        d_stage = np.asarray(light["direction"], dtype=np.float64)
        if near:
            light = {"type": "point", "intensity": 0.72, "position": (0.6 * d_stage).tolist()}
            true = normalize(SCENE.stage.points_to_camera(0.6 * d_stage[None])[0] - m)
        else:
            true = SCENE.stage.directions_to_camera(d_stage[None])[0]
        image = luminance(render(SCENE, light, ss=3).astype(np.float64))
        highlights, dirs, weights = [], [], []
        for k, c in enumerate(C):
            sp = glossy_pixels(c, R, K, None, image.shape)
            y = image[sp.rows, sp.cols]
            h = highlight_candidates(y, np.zeros(len(y), bool), sp, c, R, K)[0]
            sigma = highlight_sigma(HIGHLIGHT_SIGMA_PX, K[0, 0] * R / np.linalg.norm(c),
                                    float(h.normal @ h.view))
            highlights.append((k, pixels_to_rays(np.asarray(h.center_px)[None], K)[0], sigma))
            dirs.append(h.direction)
            weights.append(sigma ** -2)
        start = normalize(np.average(dirs, axis=0, weights=weights))
        got = fit_photo_light(lambda windows, image=image: image, C, R, K, None, highlights,
                              start, near=near)
        assert got.refused is None and got.shadow_points > 100
        if near:
            assert got.position is not None
            assert abs(np.linalg.norm(got.position - m) / 0.6 - 1.0) < 0.01
        else:
            assert got.position is None
            highlight_errs.append(angle_between_deg(start, true))
        errs.append(angle_between_deg(got.direction, true))
    assert max(errs) < 0.1
    if not near:
        assert max(highlight_errs) > 0.1  # the case the shadows are for


def test_a_highlights_stated_error_follows_its_error_from_the_centre_to_the_rim():
    # At the true centres, 24 distant lights up to 80° from the zenith: the highlights'
    # errors over their stated errors (`highlight_sigma`, which scales as 1/(r cos θ_v)) have
    # the same RMS where the highlight faces the camera (cos θ_v ≥ 0.9) as half-way to the
    # rim (0.45–0.75).  The 1/cos³ θ_v law it stated before the lobe fit made the second a
    # quarter to a half of the first: the rim's highlights weighed 5–16 times too little.
    R, K, C = SCENE.radius, SCENE.K, SCENE.centers_camera
    cos_v, z = [], []
    for light in spread_lights(24, seed=2, theta_max=80.0):
        image = luminance(render(SCENE, light, ss=3).astype(np.float64))
        true = SCENE.stage.directions_to_camera(np.asarray(light["direction"])[None])[0]
        for c in C:
            sp = glossy_pixels(c, R, K, None, image.shape)
            y = image[sp.rows, sp.cols]
            found = highlight_candidates(y, np.zeros(len(y), bool), sp, c, R, K)
            if not found:
                continue
            h = found[0]
            cv = float(h.normal @ h.view)
            sigma = highlight_sigma(HIGHLIGHT_SIGMA_PX, K[0, 0] * R / np.linalg.norm(c), cv)
            cos_v.append(cv)
            z.append(np.radians(angle_between_deg(h.direction, true)) / sigma)
    cos_v, z = np.array(cos_v), np.array(z)
    facing, half_way = cos_v >= 0.9, (cos_v >= 0.45) & (cos_v < 0.75)
    assert facing.sum() >= 20 and half_way.sum() >= 20
    ratio = np.sqrt(np.mean(z[half_way] ** 2) / np.mean(z[facing] ** 2))
    assert 0.6 < ratio < 1.6, ratio


def test_a_sphere_dropped_by_a_fit_that_did_not_converge_is_fitted_again_on_the_plane(capture):
    # Three spheres refined, the fourth started 7 px across and 4 cm too deep (a chrome
    # sphere found with its reflection of the floor took the grid's joint fit of four to a
    # wrong minimum, and the plane that fit gave it dropped it): started on the three's plane
    # along its line of sight, it is fitted with them and is a sphere again, at its centre.
    # (A shiny ball 2 R above the table so started is refused: the shiny-parts test.)
    _, _, stack = capture
    R, K, true = SCENE.radius, SCENE.K, SCENE.centers_camera

    def record(center: np.ndarray, reason: str | None = None) -> dict:
        circle = [float(x) for x in outline_circle(center, R, K, None)]
        return {"circle_px": circle, "score": 1.0, "reason": reason,
                "sphere_fit": Sphere(center, R, np.array(circle), np.nan, 0)}

    kept = [record(c) for c in true[:3]]
    uv = rays_to_pixels(true[3][None], K)[0] + np.array([5.0, -5.0])
    off = pixels_to_rays(uv[None], K)[0] * (np.linalg.norm(true[3]) + 0.04)
    dropped = record(off, "its centre (...) is 1.3 radii off the plane of the other spheres")
    assert _second_start(stack, dropped, kept, dropped["sphere_fit"], log_max_image(stack), R,
                         K, np.zeros(5), None)
    assert dropped["reason"] is None
    assert np.linalg.norm(np.asarray(dropped["center_camera"]) - true[3]) < 1e-3
    for r, c in zip(kept, true[:3], strict=True):
        assert np.linalg.norm(np.asarray(r["center_camera"]) - c) < 1e-3
