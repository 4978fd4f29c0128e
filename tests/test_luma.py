"""Reading a colour JPEG by its luma alone (`ffls.imaging.luma`) and the light fits on it.

Known truth: JPEGs written here from known codes (JFIF luma of them), and analytic sphere
captures (`sphere_scene`) whose lights are known, read both by their luma and in colour.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ffls.capture.manifest import load_capture
from ffls.conventions import angle_between_deg
from ffls.imaging.luma import (
    JFIF_LUMA,
    LINEARITY_TOLERANCE,
    check_luma,
    decode_luma,
    gather_luminance,
    jpeg_frame,
)
from ffls.imaging.windows import gather_radiance
from ffls.lights.driver import estimate_capture_lights, prepare_spheres
from ffls.lights.model import LightsParams
from sphere_scene import Scene, spread_lights, write_capture


def _write_jpeg(path, rgb_codes, quality=95):
    cv2.imwrite(str(path), np.ascontiguousarray(rgb_codes[..., ::-1]),
                [cv2.IMWRITE_JPEG_QUALITY, quality])
    return path


def _smooth_colour(h=96, w=128, seed=0):
    rng = np.random.default_rng(seed)
    small = rng.uniform(30, 220, (6, 8, 3)).astype(np.float32)
    return np.clip(cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC), 0, 255
                   ).round().astype(np.uint8)


def test_the_frame_header_tells_a_colour_jpeg(tmp_path):
    colour = _write_jpeg(tmp_path / "c.jpg", _smooth_colour())
    cv2.imwrite(str(tmp_path / "g.jpg"), _smooth_colour()[..., 0])
    cv2.imwrite(str(tmp_path / "p.png"), _smooth_colour())
    assert jpeg_frame(np.fromfile(colour, np.uint8)) == (8, 3)
    assert jpeg_frame(np.fromfile(tmp_path / "g.jpg", np.uint8)) == (8, 1)
    assert jpeg_frame(np.fromfile(tmp_path / "p.png", np.uint8)) is None
    assert jpeg_frame(np.fromfile(colour, np.uint8)[:40]) is None  # cut before the frame
    assert decode_luma(colour) is not None
    assert decode_luma(tmp_path / "g.jpg") is None  # greyscale: read in colour, as before
    assert decode_luma(tmp_path / "p.png") is None


def test_decoded_luma_is_the_jfif_luma_of_the_colours(tmp_path):
    path = _write_jpeg(tmp_path / "c.jpg", _smooth_colour())
    luma, meta = decode_luma(path)
    rgb = cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    from_colour = rgb.astype(np.float64) @ np.array(JFIF_LUMA)
    assert luma.shape == rgb.shape[:2]
    # The stored Y′ against Y′ of the decoded (chroma-upsampled, rounded) colours.
    assert np.percentile(np.abs(luma - from_colour), 99) < 1.5
    assert meta["channels"] == 3 and meta["bit_depth"] == 8


@pytest.fixture(scope="module")
def neutral_capture(tmp_path_factory):
    folder = tmp_path_factory.mktemp("neutral-jpg")
    truth = write_capture(folder, Scene(), spread_lights(10), encoding="jpg", ss=3)
    return folder, truth


def _errors(data, truth):
    by_name = {t["image"]: t for t in truth["lights"]}
    return {e.image: angle_between_deg(e.direction_camera, by_name[e.image]["direction_camera"])
            for e in data.entries if e.ok}


def test_luma_reading_gives_the_colour_readings_lights(neutral_capture):
    folder, truth = neutral_capture
    cap = load_capture(folder)
    spheres = prepare_spheres(cap, use_cache=False)
    luma = estimate_capture_lights(cap, spheres, LightsParams(), jobs=1, use_cache=False)
    colour = estimate_capture_lights(cap, spheres, LightsParams(jpeg_luma=False), jobs=1,
                                     use_cache=False)
    reading = luma.extra["photo_reading"]
    assert reading["mode"] == "jpeg-luma", reading
    assert reading["level_spread"] <= LINEARITY_TOLERANCE
    assert 245 < reading["luma_clip_code"] <= 255
    assert colour.extra["photo_reading"]["mode"] == "colour"
    e_luma, e_colour = _errors(luma, truth), _errors(colour, truth)
    assert e_luma.keys() == e_colour.keys() and len(e_luma) >= 9
    for e_l, e_c in zip(luma.entries, colour.entries, strict=True):
        if e_l.ok:
            assert angle_between_deg(e_l.direction_camera, e_c.direction_camera) < 0.05
            assert e_l.irradiance == pytest.approx(e_c.irradiance, rel=0.01)
    assert np.median(list(e_luma.values())) < 0.5


def test_a_channel_clipped_under_a_coloured_light_is_saturated_read_by_luma(tmp_path):
    """A warm light clips red while the luma is still below white: the luma's clip level,
    measured on unclipped photos, marks every sample a channel clipped in."""
    scene = Scene()
    lights = spread_lights(6)
    for light in lights[3:]:
        light["exposure"] = 4.0  # these three photos clip on the spheres' lit sides
    write_capture(tmp_path, scene, lights, encoding="jpg", ss=3, tint=(1.0, 0.62, 0.35))
    cap = load_capture(tmp_path)
    spheres = prepare_spheres(cap, use_cache=False)
    from ffls.lights.driver import pixel_union
    from ffls.lights.model import fit_pixels

    rows, cols = pixel_union(fit_pixels(spheres, LightsParams()))
    photos = sorted((tmp_path / "images").glob("*.jpg"))
    check = check_luma(photos[:3], rows, cols, "srgb")
    assert check.usable, check
    assert check.chroma_ratio > 1.2  # red over luma, measured on the unclipped photos
    clipped_any = 0
    for p in photos[3:]:
        _, r, c, _, sat_colour, _, _ = gather_radiance(p, rows, cols, "srgb")
        _, r2, c2, _, sat_luma, _, _ = gather_luminance(p, rows, cols, "srgb", None,
                                                        check.clip_code)
        assert np.array_equal(r, r2) and np.array_equal(c, c2)
        luma = decode_luma(p)[0][r, c]
        clipped_any += int(sat_colour.sum())
        # Red clipped, luma below white: a plain luma threshold would miss them.
        assert np.any(sat_colour & (luma < 250))
        assert np.all(sat_luma[sat_colour])
    assert clipped_any > 50


def test_chroma_that_changes_with_level_keeps_the_colour_reading(tmp_path):
    """Dark pixels blue (a sky's fill), bright ones warm (the lamp): the linearised luma is not
    proportional to the luminance, so the photos are read in colour."""
    h, w = 64, 256
    level = np.linspace(0.02, 0.9, w, dtype=np.float32)[None, :, None].repeat(h, 0)
    warm = np.array([1.0, 0.75, 0.45], np.float32)
    blue = np.array([0.25, 0.45, 1.0], np.float32)
    rows, cols = np.meshgrid(np.arange(8, h - 8), np.arange(8, w - 8), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    from ffls.display import linear_to_srgb

    def photo(name, linear):
        codes = np.round(linear_to_srgb(np.clip(linear, 0, 1)) * 255).astype(np.uint8)
        return _write_jpeg(tmp_path / name, codes, quality=98)

    neutral = [photo(f"n{i}.jpg", level * (0.7 + 0.1 * i) * np.ones(3, np.float32))
               for i in range(3)]
    mixed = [photo(f"m{i}.jpg", level * (0.7 + 0.1 * i) * warm + 0.04 * blue) for i in range(3)]
    ok = check_luma(neutral, rows, cols, "srgb")
    assert ok.usable and ok.level_spread < 0.3 * LINEARITY_TOLERANCE, ok
    bad = check_luma(mixed, rows, cols, "srgb")
    assert not bad.usable and bad.level_spread > LINEARITY_TOLERANCE
    assert "departs from the luminance" in bad.reason
    # A response curve per channel is never read by its luma.
    assert not check_luma(neutral, rows, cols, "response.json").usable
