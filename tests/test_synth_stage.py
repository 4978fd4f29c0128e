"""Varied virtual stages (`ffls.synth.stage.StageSpec`): the truth they claim is what renders.

Tiny renders (160×120, a few photos), shared by a module-scoped fixture.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from ffls import conventions as cv
from ffls.capture.manifest import load_capture
from ffls.cli.main import main as cli_main
from ffls.imaging.codec import read_exr
from ffls.synth import SynthConfig, read_truth, render_capture, scene
from ffls.synth.stage import DEFAULT_POSITIONS, Decoy, StageSpec, decoy_preset, make_stage

W, H = 160, 120


def luminance(rgb: np.ndarray) -> np.ndarray:
    return rgb @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)


def coverage(K: np.ndarray, center: np.ndarray, radius: float, sub: int = 6) -> np.ndarray:
    """(H, W) fraction of each pixel's sub × sub rays that hit the sphere (camera frame)."""
    offs = (np.arange(sub) + 0.5) / sub - 0.5
    cov = np.zeros((H, W))
    jj, ii = np.mgrid[0:H, 0:W]
    for dy in offs:
        for dx in offs:
            rays = cv.pixels_to_rays(np.stack([ii + dx, jj + dy], axis=-1).reshape(-1, 2), K)
            t = rays @ center
            cov += (center @ center - t * t < radius**2).reshape(H, W)
    return cov / sub**2


def mirror_point(center: np.ndarray, radius: float, to_light: np.ndarray) -> np.ndarray:
    """(3,) camera-frame point of a sphere where a distant light's mirror highlight is: the
    normal halves the directions to the light and to the camera (at the origin)."""
    n = cv.normalize(to_light + cv.normalize(-center))
    for _ in range(50):
        p = center + radius * n
        n = cv.normalize(to_light + cv.normalize(-p))
    return center + radius * n


# --------------------------------------------------------------------------------------------
# No rendering
# --------------------------------------------------------------------------------------------


def test_default_stage_is_the_fixed_stage():
    spec = StageSpec()
    assert spec.is_default and spec.finishes == ("matte",) * 4
    assert spec.sphere_positions == DEFAULT_POSITIONS
    assert np.array_equal(spec.sphere_centers_stage(), scene.SPHERE_CENTERS_STAGE)
    assert np.array_equal(scene.object_shift(spec), np.zeros(3))
    assert make_stage() == spec
    # The fixed stage's hash, from before StageSpec existed: default renders stay cached.
    assert scene.scene_fingerprint() == scene.scene_fingerprint(spec) == "ea1ae4c1bef678f4"


def test_varied_stage_geometry():
    spec = make_stage(elevation_deg=45.0, focal_mm=24.0, spheres=5, radius=0.03,
                      placement="front", decoys=("yellow-top",))
    c = scene.sphere_centers_stage(spec)
    assert c.shape == (5, 3) and np.allclose(c.mean(axis=0), 0, atol=1e-15)
    assert np.all(c[:, 2] == 0) and scene.floor_z(spec) == -0.03
    # The front pair stands between the object and the camera.
    base = scene.object_parts(spec)[0].vertices
    assert np.all(c[-2:, 0] - 0.03 > base[:, 0].max())
    cam = scene.camera_position_stage(spec)
    assert cam[1] == 0 and np.degrees(np.arctan2(cam[2], cam[0])) == pytest.approx(45.0)
    assert scene.focal_mm_equivalent(400, 300, spec) == pytest.approx(24.0)
    # The framing distance puts everything inside a 4:3 image, with ≈ 10 % to spare.
    K = scene.intrinsics(400, 300, spec)
    frame = scene.stage_frame(spec)
    pts = np.concatenate([p.vertices for p in scene.object_parts(spec)]
                         + [cc + 0.03 * scene.fibonacci_sphere(500) for cc in c]
                         + [d + 0.03 * scene.fibonacci_sphere(500)
                            for d in spec.decoy_centers_stage()])
    uv = cv.rays_to_pixels(frame.points_to_camera(pts), K)
    assert uv.min() > 0 and uv[:, 0].max() < 400 and uv[:, 1].max() < 300
    spare = min(uv[:, 0].min(), 399 - uv[:, 0].max(), uv[:, 1].min(), 299 - uv[:, 1].max())
    assert spare < 0.1 * 300
    # The true frame is what the sphere centres give back.
    rebuilt = cv.stage_frame_from_spheres(scene.sphere_centers_camera(spec))
    assert np.allclose(rebuilt.axes_camera, frame.axes_camera, atol=1e-12)
    assert np.allclose(rebuilt.origin_camera, frame.origin_camera, atol=1e-12)


def test_stage_rejects_impossible_stages():
    with pytest.raises(ValueError, match="1 to 6"):
        make_stage(spheres=7)
    with pytest.raises(ValueError, match="overlap"):
        StageSpec(sphere_positions=((0.3, 0.2), (0.3, 0.25)))
    with pytest.raises(ValueError, match="base"):
        StageSpec(sphere_positions=((0.05, 0.0),))
    with pytest.raises(ValueError, match="finish"):
        make_stage(finishes=("matte", "gold", "matte", "matte"))
    with pytest.raises(ValueError, match="decoy"):
        decoy_preset("blue-ball", 0.06)


# --------------------------------------------------------------------------------------------
# Rendered
# --------------------------------------------------------------------------------------------

STAGE = make_stage(elevation_deg=50.0, focal_mm=35.0, spheres=3, radius=0.045,
                   finishes=("matte", "chrome", "black"), decoys=("yellow-top", "white-ball"))
# A highlight on both glossy spheres, well inside their discs.
GLOSSY_DIR = cv.direction_from_angles(35.0, 20.0)


@pytest.fixture(scope="module")
def varied(tmp_path_factory):
    out = tmp_path_factory.mktemp("stage")
    cam = scene.camera_position_stage(STAGE)
    flash = render_capture(out / "flash", SynthConfig(
        light="point", layout="custom", directions=(tuple(cam),),
        distances=(float(np.linalg.norm(cam)),), spp=16, direct_only=True, stage=STAGE,
        width=W, height=H, seed=3))
    sun = render_capture(out / "sun", SynthConfig(
        light="directional", layout="custom", directions=(tuple(GLOSSY_DIR),), spp=32,
        direct_only=True, stage=STAGE, width=W, height=H, seed=4))
    return flash, sun


def test_truth_records_the_stage(varied):
    flash, _ = varied
    truth = read_truth(flash)
    cap = load_capture(flash)
    assert cap.spheres.radius == truth["sphere_radius"] == 0.045
    assert np.allclose(cap.camera.K, truth["K"])
    assert truth["camera_elevation_deg"] == 50.0
    assert truth["focal_mm_35"] == pytest.approx(35.0)
    assert truth["K"][0][0] == pytest.approx(W * 35.0 / 36.0)
    assert [s["finish"] for s in truth["spheres"]] == ["matte", "chrome", "black"]
    assert [s["kind"] for s in truth["spheres"]] == ["matte", "glossy", "glossy"]
    assert [d["kind"] for d in truth["decoys"]] == ["yellow-top", "white-ball"]
    assert truth["decoys"][1]["radius"] == pytest.approx(0.7 * 0.045)
    assert truth["floor_z_stage"] == -0.045
    assert len(truth["lights"][0]["sphere_shadowed_fraction"]) == 3
    assert all(s["visible_fraction"] > 0.99 for s in truth["spheres"])  # nothing in front
    assert StageSpec(**{**truth["stage_spec"], "decoys": STAGE.decoys,
                        "sphere_positions": tuple(map(tuple,
                                                      truth["stage_spec"]["sphere_positions"])),
                        "sphere_finishes": tuple(truth["stage_spec"]["sphere_finishes"])}) == STAGE
    json.dumps(truth, allow_nan=False)


def test_spheres_and_decoys_render_where_the_truth_projects_them(varied):
    """A light at the camera lights every visible point: the rendered discs are the
    silhouettes; their centroids match K's analytic silhouettes of the recorded centres."""
    flash, _ = varied
    truth = read_truth(flash)
    K = np.array(truth["K"])
    lum = luminance(read_exr(flash / truth["lights"][0]["image"]))
    jj, ii = np.mgrid[0:H, 0:W]
    objects = [(s["center_camera"], s["radius"], s["finish"]) for s in truth["spheres"]]
    objects += [(d["center_camera"], d["radius"], d["kind"]) for d in truth["decoys"]]
    checked = 0
    for center, radius, what in objects:
        c = np.array(center)
        cov = coverage(K, c, radius)
        if what in ("chrome", "black"):
            # A glossy ball's disc is not uniformly bright; its silhouette is checked by the
            # sun capture's highlight below.
            continue
        near = coverage(K, c, 1.2 * radius, sub=1) > 0  # not the gold ball's highlight
        level = np.percentile(lum[cov > 0.99], 90)
        # Lit by the flash, radiance ∝ n·v: above half the peak is the disc's inner part
        # (radius ≈ √¾ R), concentric with the silhouette — and it leaves out the blue arch
        # under the yellow top (its albedo is < ½ of the yellow's).
        rendered = ((lum / level * near) > 0.5).astype(float)
        want = np.array([(cov * ii).sum(), (cov * jj).sum()]) / cov.sum()
        got = np.array([(rendered * ii).sum(), (rendered * jj).sum()]) / rendered.sum()
        assert np.hypot(*(got - want)) < 0.5, (what, got, want)
        assert abs(rendered.sum() - 0.75 * cov.sum()) < 0.15 * cov.sum(), what
        checked += 1
    assert checked == 3  # the matte sphere and both decoys


def test_glossy_highlight_is_where_the_mirror_law_puts_it(varied):
    _, sun = varied
    truth = read_truth(sun)
    K = np.array(truth["K"])
    L = np.array(truth["lights"][0]["direction_camera"])
    lum = luminance(read_exr(sun / truth["lights"][0]["image"]))
    for s in truth["spheres"]:
        if s["kind"] != "glossy":
            continue
        c = np.array(s["center_camera"])
        disc = coverage(K, c, s["radius"], sub=2) > 0.99
        want = cv.rays_to_pixels(mirror_point(c, s["radius"], L), K)
        peak = np.unravel_index(np.argmax(np.where(disc, lum, -np.inf)), lum.shape)
        # The highlight: pixels within half the peak, their luminance-weighted centroid.
        j0, i0 = peak
        win = (slice(max(j0 - 3, 0), j0 + 4), slice(max(i0 - 3, 0), i0 + 4))
        patch = lum[win] * disc[win]
        patch = np.where(patch > 0.5 * patch.max(), patch, 0.0)
        jj, ii = np.mgrid[win]
        got = np.array([(patch * ii).sum(), (patch * jj).sum()]) / patch.sum()
        assert np.hypot(*(got - want)) < 0.75, (s["finish"], got, want)
        # Brighter than a matte sphere's peak ρE/π ≈ 0.38 ever gets (the black ball's 4 %
        # reflection, spread over a pixel at this size, is the dimmer one).
        assert lum[peak] > 1.2 * scene.SPHERE_ALBEDO * scene.DEFAULT_IRRADIANCE / np.pi
        # Elsewhere the black ball is nearly black.
        if s["finish"] == "black":
            assert np.median(lum[disc]) < 0.05


def test_visible_fraction_sees_a_ball_in_front_of_a_sphere(tmp_path):
    """A 9 cm ball at (0, −0.21) hides the lower part of the back-left sphere (what the first
    white-ball decoy did): the truth says how much, from rays to the camera."""
    ball = Decoy("big", (0.0, -0.21, 0.09), 0.09, (0.8, 0.8, 0.8))
    out = render_capture(tmp_path / "hidden", SynthConfig(
        layout="fibonacci", count=1, width=48, height=36, spp=1,
        stage=dataclasses.replace(StageSpec(), decoys=(ball,))))
    seen = [s["visible_fraction"] for s in read_truth(out)["spheres"]]
    assert 0.5 < seen[0] < 0.9 and seen[1:] == [1.0, 1.0, 1.0]


def test_cli_synth_stage_options(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = cli_main(["synth", str(out), "--layout", "fibonacci", "1", "--size", "48x36",
                   "--spp", "2", "--elevation", "40", "--focal", "50", "--spheres", "2",
                   "--sphere-radius", "0.04", "--sphere-finish", "chrome,matte",
                   "--decoy", "red-ball", "--ambient", "0.01", "--format", "jpg",
                   "--jpeg-quality", "80", "-q"])
    assert rc == 0
    truth = read_truth(out)
    assert truth["camera_elevation_deg"] == 40.0 and truth["jpeg_quality"] == 80
    assert truth["ambient_radiance"] == 0.01 and truth["decoys"][0]["kind"] == "red-ball"
    assert [s["finish"] for s in truth["spheres"]] == ["chrome", "matte"]
    assert (out / "images" / "0000.jpg").is_file()
    capsys.readouterr()
    assert cli_main(["synth", str(tmp_path / "bad"), "--spheres", "9", "-q"]) != 0
    err = capsys.readouterr().err
    assert "1 to 6" in err and "Traceback" not in err


def test_room_light_adds_its_radiance_without_the_emitter_choice_noise(tmp_path):
    """A room light doubles nothing but its own radiance: rendered in the same pass, Mitsuba's
    choice of one emitter per sample made the moving light's share a binomial draw (18 %
    per-pixel noise on the spheres at 32 spp).  Two seeds of the same photo must differ on a
    sphere by about what they differ without the room light, and the room light must add a
    small positive radiance (a constant environment, 0.01)."""
    def sphere_image(ambient: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
        config = SynthConfig(layout="fibonacci", count=1, width=W, height=H, spp=8,
                             seed=seed, stage=dataclasses.replace(StageSpec(),
                                                                  ambient=ambient))
        out = render_capture(tmp_path / f"a{ambient}-{seed}", config)
        truth = read_truth(out)
        c = np.array(truth["spheres"][2]["center_camera"])
        inside = coverage(np.array(truth["K"]), c, truth["sphere_radius"], sub=2) > 0.99
        return luminance(read_exr(out / "images" / "0000.exr")[..., :3]), inside

    first, inside = sphere_image(0.0, 1)
    lit = inside & (first > 0.1 * first[inside].max())

    def noise(ambient: float) -> tuple[float, float]:
        a, b = sphere_image(ambient, 1)[0][lit], sphere_image(ambient, 2)[0][lit]
        return float(np.std(a - b) / np.mean(a + b) * 2), float(np.mean(a))

    plain, level = noise(0.0)
    roomy, roomy_level = noise(0.01)
    assert roomy < 1.3 * plain
    assert 0.0 < roomy_level - level < 0.05 * level
