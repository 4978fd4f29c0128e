"""A thinned large sphere's pixels read as the means of their lattice cells (issue 10, 12 MP).

`ffls.lights.sphere_pixels.sphere_pixels` keeps at most ``one_ray_pixels`` pixels of a sphere of
64 px radius or more, on an image-anchored lattice; with ``cell_samples`` > 1 each stands for
its cell, read as the mean of ``cell_samples``² samples over it (`SpherePixels.read`).
"""

from __future__ import annotations

import numpy as np

from ffls.conventions import angle_between_deg, pixels_to_rays
from ffls.lights.model import LightsParams, estimate_light, fit_pixels
from ffls.lights.sphere_pixels import (
    cell_offsets,
    intersect_sphere,
    sphere_pixels,
    sphere_read_pixels,
)
from ffls.lights.spheres import Sphere, SpheresResult
from sphere_scene import Scene, directional, render

K12 = np.array([[7000.0, 0, 1999.5], [0, 7000.0, 1499.5], [0, 0, 1]])
SHAPE12 = (3000, 4000)


def test_cells_tile_the_lattice_without_sharing_a_sample():
    for stride, samples in ((14, 5), (9, 5), (4, 5), (2, 5), (14, 1), (1, 5)):
        off = cell_offsets(stride, samples)
        h = (stride - 1) // 2
        assert np.all(np.abs(off) <= h)
        assert len(off) == min(samples, 2 * h + 1) ** 2
        assert len({tuple(o) for o in off.tolist()}) == len(off)
        # Neighbouring lattice pixels (one stride apart) never read the same sample.
        assert 2 * h < stride


def test_a_cells_samples_all_see_the_sphere_and_are_read_by_the_calibration():
    c = np.array([0.1, -0.05, 1.8])
    sp = sphere_pixels(c, 0.06, K12, None, SHAPE12, cell_samples=5)
    assert sp.cells is not None and sp.samples_per_pixel == 25 and 500 < len(sp) <= 1000
    rows, cols = sp.samples
    t, hit = intersect_sphere(pixels_to_rays(np.stack([cols, rows], -1).astype(float), K12,
                                             None), c, 0.06)
    assert hit.all()
    rays = pixels_to_rays(np.stack([cols, rows], -1).astype(float), K12, None)
    normals = (rays * t[:, None] - c) / 0.06
    assert np.min(-np.einsum("ij,ij->i", normals, rays)) >= 0.2
    # The cell is centred on its pixel (the one ray the model casts).
    assert np.allclose(sp.cells.mean(axis=1), np.stack([sp.rows, sp.cols], -1))
    # What the calibration reads (with its 2 px margin) holds every sample.
    r2, c2 = sphere_read_pixels(c, 0.06, K12, None, SHAPE12, grow_px=2.0, cell_samples=5)
    assert set(zip(rows.tolist(), cols.tolist(), strict=True)) <= set(
        zip(r2.tolist(), c2.tolist(), strict=True))
    # Read: the mean of the samples (and a mask: any of them).
    img = np.random.default_rng(0).random(SHAPE12).astype(np.float32)
    assert np.allclose(sp.read(img), img[sp.cells[..., 0], sp.cells[..., 1]].mean(axis=1))
    mask = img > 0.999
    assert np.array_equal(sp.read(mask, any_of=True),
                          mask[sp.cells[..., 0], sp.cells[..., 1]].any(axis=1))
    # A sample on a pixel that does not show the sphere is read as its cell's own pixel: the
    # cell stays, its mean over what shows the sphere; a hidden lattice pixel drops its cell.
    hidden = (int(sp.cells[10, 3, 0]), int(sp.cells[10, 3, 1]))
    sp_ex = sphere_pixels(c, 0.06, K12, None, SHAPE12, cell_samples=5, excluded=[hidden])
    assert len(sp_ex) == len(sp)
    assert hidden not in set(zip(*(a.tolist() for a in sp_ex.samples), strict=True))
    expected = sp.cells[10].copy()
    expected[3] = (sp.rows[10], sp.cols[10])
    assert np.array_equal(sp_ex.cells[10], expected)
    assert np.array_equal(np.delete(sp_ex.cells, 10, axis=0), np.delete(sp.cells, 10, axis=0))
    own = (int(sp.rows[10]), int(sp.cols[10]))
    sp_own = sphere_pixels(c, 0.06, K12, None, SHAPE12, cell_samples=5, excluded=[own])
    assert len(sp_own) == len(sp) - 1
    # One sample: the pixel itself, as before.
    one = sphere_pixels(c, 0.06, K12, None, SHAPE12)
    assert one.cells is None and np.array_equal(one.read(img), img[one.rows, one.cols])


def test_cell_means_average_a_noisy_photos_pixels_the_lattice_would_skip():
    """Spheres of 71 px radius thinned to 150 pixels (a 10-pixel stride), photos with 3 %
    per-pixel noise: read one pixel a cell, the lights scatter by the noise of 150 pixels;
    read as cell means (3 × 3 samples: a cell spans at most r/16, 4 px here), by that of up
    to 9 times as many."""
    sc = Scene(width=640, height=480, f=3400.0)
    spheres = SpheresResult([Sphere(c, sc.radius, (0, 0, 0), 0.0, 0) for c in sc.centers_camera],
                            sc.stage, (sc.height, sc.width), sc.K, np.zeros(5))
    rng = np.random.default_rng(3)
    lights = [directional(theta, phi) for theta, phi in
              ((10, 30), (35, 120), (50, 200), (60, 300), (25, 250), (45, 10))]
    images = []
    for light in lights:
        img = render(sc, light, ss=2)
        scale = float(np.percentile(img[img > 0], 99))
        images.append(img + rng.normal(0.0, 0.03 * scale, img.shape).astype(img.dtype))
    errs = {}
    for samples in (1, 5):
        params = LightsParams(calibrate=False, one_ray_pixels=150, cell_samples=samples,
                              bounce=False)
        pixels = fit_pixels(spheres, params)
        assert all(len(p) <= 150 for p in pixels)
        e = [angle_between_deg(estimate_light(img, np.zeros(img.shape[:2], bool), spheres,
                                              pixels, params).direction, light["direction"])
             for img, light in zip(images, lights, strict=True)]
        errs[samples] = float(np.median(e))
    # Measured: 0.139° → 0.067° (fewer pixels at the rim, where a cell does not fit, keep it
    # from the 1/3 of pure noise).
    assert errs[5] < 0.5 * errs[1], errs
    assert errs[5] < 0.1, errs
