"""The light fits' Levenberg–Marquardt solver (`ffls.lights.lsq`) and the photos known at a few
pixels (`ffls.imaging.windows.PixelImage`) that the sphere calibration reads."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from ffls.imaging.windows import PixelImage, ScatteredPhotos
from ffls.lights.lsq import grouped_jacobian, levenberg_marquardt


def _exp_problem(seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, 400)
    truth = np.array([2.5, -1.3, 0.4])
    y = truth[0] * np.exp(truth[1] * t) + truth[2] + 0.01 * rng.standard_normal(len(t))

    def residual(x):
        return x[0] * np.exp(x[1] * t) + x[2] - y

    def both(x):
        e = np.exp(x[1] * t)
        return residual(x), np.stack([e, x[0] * t * e, np.ones_like(t)], axis=1)

    return residual, both, truth


def test_a_nonlinear_fit_lands_where_minpack_does():
    residual, both, truth = _exp_problem()
    x, r, J = levenberg_marquardt(residual, both, np.array([1.0, -0.5, 0.0]))
    ref = least_squares(residual, [1.0, -0.5, 0.0], jac=lambda x: both(x)[1], method="lm",
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    np.testing.assert_allclose(x, ref.x, rtol=1e-8, atol=1e-10)
    assert np.max(np.abs(x - truth)) < 0.02                 # and near the truth (noise 0.01)
    np.testing.assert_allclose(r, residual(x))              # the residuals and Jacobian
    np.testing.assert_allclose(J, both(x)[1])               # returned are those of x


def test_a_piecewise_linear_shading_fit_recovers_its_light():
    # The one-sphere model: max(0, N·g) + a over normals of a hemisphere.
    rng = np.random.default_rng(1)
    N = rng.normal(size=(2000, 3))
    N /= np.linalg.norm(N, axis=1)[:, None]
    N[:, 2] = np.abs(N[:, 2])
    g_true, a_true = np.array([0.3, -0.5, 0.6]), 0.05
    y = np.maximum(N @ g_true, 0.0) + a_true

    def residual(x):
        return np.maximum(N @ x[:3], 0.0) + x[3] - y

    def both(x):
        on = (N @ x[:3] > 0)[:, None]
        return residual(x), np.concatenate([N * on, np.ones((len(N), 1))], axis=1)

    x, r, _ = levenberg_marquardt(residual, both, np.array([0.2, -0.2, 0.9, 0.0]))
    assert np.degrees(np.arccos(x[:3] @ g_true / np.linalg.norm(x[:3])
                                / np.linalg.norm(g_true))) < 1e-6
    assert abs(x[3] - a_true) < 1e-9 and np.max(np.abs(r)) < 1e-9


def test_a_diverging_model_comes_back_non_finite_for_the_caller_to_reject():
    x, r, _ = levenberg_marquardt(lambda x: np.full(5, np.nan),
                                  lambda x: (np.full(5, np.nan), np.ones((5, 1))),
                                  np.array([1.0]))
    assert not np.all(np.isfinite(r))


def test_a_photo_known_at_a_few_pixels_reads_like_its_full_size_image():
    rng = np.random.default_rng(2)
    h, w = 60, 80
    flat = rng.choice(h * w, size=500, replace=False)
    rows, cols = flat // w, flat % w
    rgb = rng.random((500, 3)).astype(np.float32)
    sat = rng.random(500) > 0.8
    dense = np.zeros((h, w, 3), np.float32)
    dense[rows, cols] = rgb
    image = PixelImage((h, w, 3), rows, cols, rgb)
    # Known pixels, unknown ones (zero) and a mix, in any order.
    probe_r = np.concatenate([rows[::-3], rng.integers(0, h, 200)])
    probe_c = np.concatenate([cols[::-3], rng.integers(0, w, 200)])
    np.testing.assert_array_equal(image[probe_r, probe_c], dense[probe_r, probe_c])
    np.testing.assert_array_equal(np.asarray(image), dense)     # and whole, as an array
    np.testing.assert_array_equal(image[10:20, 5], dense[10:20, 5])
    assert image.shape == (h, w, 3) and image.ndim == 3
    with pytest.raises(IndexError):
        image[np.array([h]), np.array([0])]
    rad, mask = ScatteredPhotos([((h, w), rows, cols, rgb, sat, 1.0, {})])[0]
    assert mask.dtype == np.bool_
    np.testing.assert_array_equal(mask[rows, cols], sat)
    np.testing.assert_array_equal(rad[rows, cols], rgb)


def test_grouped_jacobian_is_the_dense_one_for_unknowns_of_disjoint_rows():
    # Two shared unknowns and three of each of five blocks (a fit of five photos' lights and
    # the spheres' centres): every block's residuals depend on the shared unknowns and on its
    # own, and two residuals on the shared ones only.  Differenced together the columns give
    # the analytic Jacobian as the dense differences do, one bound turning a step back.
    rng = np.random.default_rng(2)
    n_blocks, per = 5, 3
    a = rng.normal(size=(n_blocks, 4, per))
    row_owner = np.r_[np.repeat(np.arange(n_blocks), 4), -1, -1]
    column_owner = np.r_[-1, -1, np.repeat(np.arange(n_blocks), per)]

    def fun(x):
        s, own = x[:2], x[2:].reshape(n_blocks, per)
        rows = [np.sin(a[b] @ own[b]) * s[0] + s[1] ** 2 for b in range(n_blocks)]
        return np.r_[np.concatenate(rows), s[0] * s[1], np.exp(s[0])]

    def analytic(x):
        s, own = x[:2], x[2:].reshape(n_blocks, per)
        J = np.zeros((4 * n_blocks + 2, len(x)))
        for b in range(n_blocks):
            r = slice(4 * b, 4 * b + 4)
            z = a[b] @ own[b]
            J[r, 0] = np.sin(z)
            J[r, 1] = 2 * s[1]
            J[r, 2 + per * b:2 + per * (b + 1)] = (np.cos(z) * s[0])[:, None] * a[b]
        J[-2, :2] = s[1], s[0]
        J[-1, 0] = np.exp(s[0])
        return J

    x = rng.normal(size=2 + n_blocks * per)
    lower, upper = np.full(len(x), -np.inf), np.full(len(x), np.inf)
    upper[5] = x[5]  # at its upper bound: differenced backwards
    J = grouped_jacobian(fun, x, lower, upper, column_owner, row_owner)
    np.testing.assert_allclose(J, analytic(x), atol=2e-6)
    calls = []
    grouped_jacobian(lambda z: calls.append(1) or fun(z), x, lower, upper, column_owner,
                     row_owner)
    assert len(calls) == 1 + 2 + per  # not 1 + 17
