"""RTI captures as input: .lp photos without spheres, the RTI stage frame, --direction."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ffls import conventions as cv
from ffls.capture.manifest import load_capture
from ffls.cli.main import main
from ffls.errors import ManifestError
from ffls.imaging.codec import read_exr
from ffls.lights.lightsfile import read_lights
from rti_scene import dome_normals, hemisphere_lights, render, write_rti_capture


def test_rti_stage_frame_is_minus_y_x_z_of_the_lp_vector():
    v = np.array([[0.3, -0.5, 0.8], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    expect = np.stack([-v[:, 1], v[:, 0], v[:, 2]], axis=1)
    assert np.allclose(cv.rti_to_stage(v), expect)
    # The same through the camera frame and the frame's axes (what lights.json records).
    frame = cv.rti_stage_frame()
    assert np.allclose(frame.directions_to_stage(cv.rti_to_camera(v)), expect)
    assert np.allclose(cv.stage_to_rti(cv.rti_to_stage(v)), v)
    # Right-handed, stage x = image-down (camera +y), y = image-right (camera +x).
    axes = frame.axes_camera
    assert np.allclose(np.cross(axes[0], axes[1]), axes[2])
    assert np.allclose(axes[0], [0, 1, 0]) and np.allclose(axes[1], [1, 0, 0])


def _scene(tmp_path, n=60, lengths=None):
    normals, _ = dome_normals()
    albedo = np.full(normals.shape, 0.6) * [1.0, 0.8, 0.5]
    lights = hemisphere_lights(n)
    images = render(normals, albedo, lights)
    lp = write_rti_capture(tmp_path / "cap", images, lights, lengths)
    return lp, normals, albedo, images.max()


def test_lp_reader_normalises_and_keeps_lengths_as_intensity(tmp_path):
    lengths = np.linspace(0.5, 2.0, 12)
    lp, *_ = _scene(tmp_path, 12, lengths)
    plain = read_lights(lp, stage=cv.rti_stage_frame())
    kept = read_lights(lp, stage=cv.rti_stage_frame(), lp_intensity=True)
    d = np.array([e.direction for e in plain.entries])
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert all(e.irradiance is None for e in plain.entries)
    assert np.allclose([e.irradiance for e in kept.entries], lengths, rtol=1e-6)
    assert np.allclose(d, cv.rti_to_stage(hemisphere_lights(12)), atol=1e-8)


def test_manifest_lights_file_makes_spheres_and_focal_length_optional(tmp_path):
    lp, *_ = _scene(tmp_path, 8)
    root = lp.parent
    (root / "ffls.toml").write_text('[lights]\nfile = "lights.lp"\n[images]\nglob = "*.png"\n')
    cap = load_capture(root)
    assert cap.spheres is None and cap.camera.fx is None
    assert cap.lights_file == lp.resolve()
    (root / "ffls.toml").write_text('[lights]\nfile = "nope.lp"\n[images]\nglob = "*.png"\n')
    with pytest.raises(ManifestError, match="nope.lp"):
        load_capture(root)
    (root / "ffls.toml").write_text('[images]\nglob = "*.png"\n')
    with pytest.raises(ManifestError, match=r"\[camera\]"):
        load_capture(root)


def _truth(normals, albedo, d_stage):
    d_rti = cv.stage_to_rti(d_stage)
    return albedo * np.clip(normals @ d_rti, 0, None)[..., None]


@pytest.mark.slow
def test_folder_with_lp_and_no_spheres_relit_by_the_cli(tmp_path, capsys):
    lp, normals, albedo, top = _scene(tmp_path, 80)
    root = lp.parent
    out = tmp_path / "out"
    # Light from the top of the image: stage −x (stage x is image-down).
    d_top = cv.normalize([-0.6, 0.0, 0.8])
    d_right = cv.normalize([0.0, 0.6, 0.8])
    code = main(["-q", "relight", str(root), "--lights", str(lp), "--cache",
                 str(tmp_path / "cache"), "--direction=" + ",".join(map(str, d_top)),
                 "--direction=" + ",".join(map(str, d_right)), "-o", str(out) + "/"])
    assert code == 0
    assert not (root / ".ffls-cache").exists()  # caches went to --cache
    files = sorted(out.glob("*.exr"))
    assert len(files) == 2
    for f, d in zip(files, sorted([d_top, d_right], key=lambda v: f"{v[0]:+.3f}"), strict=True):
        img = read_exr(f) * top
        truth = _truth(normals, albedo, d)
        rel = np.linalg.norm(img - truth) / np.linalg.norm(truth)
        assert rel < 0.05, (f.name, rel)
    # The dome's upper half is brighter than its lower half under the top light.
    img = read_exr(files[0] if "-0.600" in files[0].name else files[1])
    h = img.shape[0]
    assert img[h // 2 - 8:h // 2 - 2, 20:28].mean() > 1.3 * img[h // 2 + 2:h // 2 + 8, 20:28].mean()
    # `ffls report` takes the same folder.
    html = tmp_path / "r.html"
    assert main(["-q", "report", str(root), "--lights", str(lp), "--cache",
                 str(tmp_path / "cache"), "--subset", "0", "-o", str(html)]) == 0
    assert '<section id="gallery">' in html.read_text()


@pytest.mark.slow
def test_init_with_lights_writes_manifest_and_lights_json_with_axes(tmp_path, capsys):
    lp, normals, albedo, top = _scene(tmp_path, 40)
    root = lp.parent
    assert main(["init", str(root), "--lights", str(lp)]) == 0
    cap = load_capture(root)
    assert cap.lights_file == lp.resolve() and cap.spheres is None
    data = json.loads((root / "lights.json").read_text())
    assert np.allclose(data["stage"]["axes"], cv.RTI_STAGE_AXES_CAMERA)
    d0 = np.array(data["lights"][0]["direction"])
    assert np.allclose(d0, cv.rti_to_stage(hemisphere_lights(40)[0]), atol=1e-8)
    out = tmp_path / "one.exr"
    assert main(["-q", "relight", str(root), "--direction", "0,0,1", "--filter", "linear",
                 "-o", str(out)]) == 0
    truth = _truth(normals, albedo, np.array([0.0, 0.0, 1.0]))
    rel = np.linalg.norm(read_exr(out) * top - truth) / np.linalg.norm(truth)
    assert rel < 0.05
    # No spheres to fit: `ffls lights` says so in one line.
    assert main(["-q", "lights", str(root)]) == 1
    # Maps work on an RTI capture too, and robust filters are refused for maps.
    assert main(["-q", "relight", str(root), "--envmap", "procedural:overcast", "-o",
                 str(tmp_path / "sky.exr")]) == 0
    assert main(["-q", "relight", str(root), "--envmap", "procedural:overcast", "--filter",
                 "robust-hsh", "-o", str(tmp_path / "x.exr")]) == 2
    assert main(["-q", "relight", str(root), "--envmap", "procedural:overcast", "--filter",
                 "kriging", "-o", str(tmp_path / "x.exr")]) == 2


def test_estimated_intensities_recover_a_hand_held_lamps_variation():
    from ffls.relight.field import field_from_images
    from ffls.rti.bases import field_intensities

    normals, _ = dome_normals()
    albedo = np.full(normals.shape, 0.5)
    lights = hemisphere_lights(60)
    truth = np.exp(np.random.default_rng(3).normal(0, 0.3, 60))
    images = render(normals, albedo, lights, truth)
    names = [f"p{i}.png" for i in range(60)]
    from ffls.relight.combine import Lights

    lt = Lights(names, cv.rti_to_stage(lights))
    s = field_intensities(field_from_images(list(images.astype(np.float32)), names), lt)
    # The lamp's variation (spread 0.32 in log) is mostly recovered: what is left of it is
    # the leave-one-out interpolation's own bias (shadows move between neighbouring lights).
    assert np.corrcoef(np.log(s), np.log(truth))[0, 1] > 0.8
    assert np.std(np.log(s / truth)) < 0.6 * np.std(np.log(truth))
