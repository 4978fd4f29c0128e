"""Level-and-pattern kriging on the sphere of light directions (ffls.rti.kriging)."""

from __future__ import annotations

import numpy as np

from ffls.rti.kriging import (
    joint_intensities,
    kriging_loo_weights,
    kriging_weights,
    level_kriging_weights,
    photo_levels,
)
from rti_scene import dome_normals, hemisphere_lights

LIGHTS = hemisphere_lights(60, 12)
QUERIES = hemisphere_lights(15, 25, seed=4)


def test_weights_reproduce_constants_and_the_photos_at_their_directions():
    w = kriging_weights(LIGHTS, QUERIES)
    assert np.allclose(w.sum(axis=1), 1.0)
    assert np.allclose(kriging_weights(LIGHTS, LIGHTS[[3, 40]]), np.eye(60)[[3, 40]], atol=1e-9)


def test_closed_form_leave_one_out_equals_solving_without_the_photo():
    loo = kriging_loo_weights(LIGHTS)
    for i in (0, 17, 59):
        others = np.r_[0:i, i + 1:60]
        assert np.allclose(loo[i, others], kriging_weights(LIGHTS[others], LIGHTS[i:i + 1])[0],
                           atol=1e-9)
        assert loo[i, i] == 0.0


def test_levels_of_scaled_copies_are_the_scales():
    # Photos that are one pattern times a gain each: u = 1/s makes every leave-one-out
    # residual 0, so the smallest eigenvector gives the gains exactly (up to their mean).
    rng = np.random.default_rng(1)
    pattern = rng.uniform(0.1, 1.0, 500)
    s = np.exp(rng.normal(0, 0.5, 60))
    got = joint_intensities(s[:, None] * pattern[None], LIGHTS)
    assert np.allclose(got, s / np.exp(np.log(s).mean()), rtol=1e-6)


def _scene(lights, gains):
    """(N, P) radiance of a Lambertian dome with a Blinn-Phong highlight (exponent 40)."""
    n = dome_normals(32, 40)[0].reshape(-1, 3)
    lam = np.clip(lights @ n.T, 0, None)
    h = lights + np.array([0.0, 0.0, 1.0])
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    spec = np.clip(h @ n.T, 0, None) ** 40 * (lam > 0)
    return gains[:, None] * (0.6 * lam + 0.8 * spec)


def test_held_out_photos_of_a_glossy_scene_are_predicted_within_a_bound():
    # Known truth: a glossy dome under 60 lights with a hand-held lamp's gains (±30 %).  Each
    # photo is predicted from the 59 others (levels from those only), compared after its best
    # scale; its own image is never used.  Kriging of the level-normalised photos stays within
    # 8 % (median; 5.3 % measured) and beats the 6-nearest inverse-distance blend.
    from ffls.relight.smooth import direction_weights

    gains = np.exp(np.random.default_rng(7).normal(0, 0.3, 60))
    x = _scene(LIGHTS, gains)
    err_k, err_idw = [], []
    for i in range(0, 60, 3):
        others = np.r_[0:i, i + 1:60]
        lv = photo_levels(x[others], LIGHTS[others])
        for w, errs in ((level_kriging_weights(LIGHTS[others], lv, LIGHTS[i:i + 1])[0], err_k),
                        (direction_weights(LIGHTS[others], LIGHTS[i:i + 1], "idw")[0] / lv,
                         err_idw)):
            p = w @ x[others]
            p *= (p @ x[i]) / (p @ p)
            errs.append(np.linalg.norm(p - x[i]) / np.linalg.norm(x[i]))
    assert np.median(err_k) < 0.08
    assert np.median(err_k) < np.median(err_idw)


def test_level_weights_render_a_photo_at_its_own_direction_and_a_lambertian_scene_unscaled():
    gains = np.ones(60)
    x = _scene(LIGHTS, gains)
    lv = photo_levels(x, LIGHTS)
    assert np.allclose(level_kriging_weights(LIGHTS, lv, LIGHTS[5:6])[0], np.eye(60)[5],
                       atol=1e-9)
    # A matte scene under new directions, no scale: within 3 % of the truth (1 % measured).
    n = dome_normals(32, 40)[0].reshape(-1, 3)
    matte = np.clip(LIGHTS @ n.T, 0, None)
    lvm = photo_levels(matte, LIGHTS)
    truth = np.clip(QUERIES @ n.T, 0, None)
    pred = level_kriging_weights(LIGHTS, lvm, QUERIES) @ matte
    rel = np.linalg.norm(pred - truth, axis=1) / np.linalg.norm(truth, axis=1)
    assert np.median(rel) < 0.03
