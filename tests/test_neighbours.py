"""Light between spheres that stand close together (`ffls.lights.bounce`): the neighbour's
bounce against an independent quadrature and its far-field limit, and the neighbour's shadow."""

import numpy as np
import pytest

from ffls.conventions import normalize
from ffls.lights.bounce import (
    neighbour_bounce_factor,
    neighbour_shadow,
    neighbours_of,
)


def _brute_force(P, N, center, radius, light, n=40000):
    """∫ (ρ=1) max(0, N_Q·l)/π · cos θ_P cos θ_Q / r² dA over the neighbour, in float64, by a
    uniform random quadrature (a formulation independent of the code under test)."""
    rng = np.random.default_rng(1)
    nq = normalize(rng.normal(size=(n, 3)))
    Q = center + radius * nq
    v = Q - P
    d = np.linalg.norm(v, axis=1)
    cos_p = np.clip(v @ N / d, 0, None)
    cos_q = np.clip(-(nq * v).sum(axis=1) / d, 0, None)
    lit = np.clip(nq @ light, 0, None)
    return float(np.sum(lit / np.pi * cos_p * cos_q / d**2) * 4 * np.pi * radius**2 / n)


def test_neighbour_bounce_matches_an_independent_quadrature():
    # Two 3.5 cm spheres 6.5 cm apart (issue stage A's front pair), points of the first.
    c_a, c_b, r = np.zeros(3), np.array([0.065, 0.0, 0.0]), 0.0175
    rng = np.random.default_rng(0)
    N = normalize(rng.normal(size=(6, 3)) + [1.5, 0, 0])  # mostly facing the neighbour
    P = c_a + r * N
    L = normalize(np.array([[0.0, -1.0, -1.0], [-1.0, -0.3, 0.2], [0.3, -1.0, 0.0]]))
    g = neighbour_bounce_factor(P, N, c_b, r, L)
    assert g.shape == (3, 6)
    ref = np.array([[_brute_force(p, n, c_b, r, light) for p, n in zip(P, N, strict=True)]
                    for light in L])
    assert np.allclose(g, ref, rtol=0.03, atol=2e-4)
    assert g.max() > 0.02  # a few per cent of the direct light: worth modelling


def test_neighbour_bounce_far_field_and_far_side():
    # Far away, a neighbour lit towards the point sends (2/3)(R/D)² of the direct light: its
    # visible hemisphere has radiance ∝ cos θ_Q, and ∫ cos² dΩ over it is 2π/3.
    D, r = 200.0, 1.0
    P, N = np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]])
    g = neighbour_bounce_factor(P, N, np.array([D, 0, 0]), r, np.array([[-1.0, 0, 0]]),
                                n_samples=4000)
    assert g[0, 0] == pytest.approx(2.0 / 3.0 / D**2, rel=0.01)
    # Lit only on its far side, it sends nothing; behind the point's horizon, nothing either.
    far = neighbour_bounce_factor(np.array([[1.0, 0, 0]]), N, np.array([3.0, 0, 0]), r,
                                  np.array([[1.0, 0, 0]]))
    behind = neighbour_bounce_factor(np.array([[1.0, 0, 0]]), N, np.array([-3.0, 0, 0]), r,
                                     np.array([[1.0, 0, 0]]))
    assert far[0, 0] == 0.0 and behind[0, 0] == 0.0


def test_neighbour_shadow_and_reach():
    c_b, r = np.array([0.1, 0.0, 0.0]), 0.02
    P = np.array([[0.0, 0.0, 0.0], [0.0, 0.05, 0.0]])
    towards_b = np.array([[1.0, 0.0, 0.0]])
    away = np.array([[-1.0, 0.0, 0.0]])
    sh = neighbour_shadow(P, np.vstack([towards_b, away]), [(c_b, r)])
    # The light straight behind the neighbour: the first point is in its shadow, the second
    # (5 cm aside, beyond R plus the penumbra's margin) is not; a light on the other side
    # casts no shadow at all.
    assert sh.tolist() == [[True, False], [False, False]]
    centers = np.array([[0, 0, 0], [0.065, 0, 0], [0.5, 0, 0]], dtype=float)
    radii = np.full(3, 0.0175)
    assert [float(c[0]) for c, _ in neighbours_of(centers, radii, 0)] == [0.065]


def test_fits_read_the_light_of_close_neighbours_as_the_renderer_draws_it():
    """Spheres 4 radii apart, rendered with the light they throw on each other by the test
    renderer's own quadrature (`sphere_scene._sphere_bounce`): with the neighbour light modelled
    the true centres give the light within 0.03–0.08° (the first-order model at the pixels' mean
    normals, the shadows' margin); without it (gain 0) 0.11–0.45°."""
    from ffls.conventions import angle_between_deg
    from ffls.lights.footprint import footprint_from_name
    from ffls.lights.model import LightsParams, estimate_light
    from ffls.lights.spheres import Sphere, SpheresResult
    from sphere_scene import Scene, directional, render

    sc = Scene(spread=0.05, sphere_bounce=True)  # centres 0.1 m apart, radius 0.025 m
    spheres = SpheresResult([Sphere(c, sc.radius, (0, 0, 0), 0.0, 0, None, 0.0)
                             for c in sc.centers_camera], sc.stage, (sc.height, sc.width),
                            sc.K, np.zeros(5))
    pixels = spheres.pixels(footprint_from_name("box4"))
    errs = {}
    for gain in (1.0, 0.0):
        params = LightsParams(calibrate=False, sphere_albedo=sc.albedo, neighbour_gain=gain)
        e = []
        for theta, phi in ((20, 30), (50, 120), (70, 250)):
            light = directional(theta, phi)
            img = render(sc, light, ss=6)
            est = estimate_light(img, np.zeros(img.shape[:2], bool), spheres, pixels, params)
            assert est.ok, est.reason
            e.append(angle_between_deg(est.direction, light["direction"]))
        errs[gain] = max(e)
    assert errs[1.0] < 0.1, errs
    assert errs[0.0] > 4 * errs[1.0], errs
