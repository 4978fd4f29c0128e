"""A small highlight's light from the microfacet lobe fitted to its pixels (issue 10, glossy
spheres): exact renders of a rough mirror ball, the highlight near the rim and at the centre."""

from __future__ import annotations

import numpy as np
import pytest

from ffls.conventions import angle_between_deg, normalize, pixels_to_rays
from ffls.lights.glossy import glossy_pixels, highlight_candidates, reflect
from ffls.lights.highlight_lobe import fit_lobe, mirror_normal

K = np.array([[800.0, 0.0, 200.0], [0.0, 800.0, 150.0], [0.0, 0.0, 1.0]])
CENTER = np.array([0.01, -0.005, 1.0])
RADIUS = 0.03  # 24 px in the image
SHAPE = (300, 400)


def _ggx(cos_h: np.ndarray, cos_o: np.ndarray, cos_i: np.ndarray, alpha: float) -> np.ndarray:
    """Walter et al. 2007, written from the angles (independently of the module's form)."""
    th = np.arccos(np.clip(cos_h, -1.0, 1.0))
    D = alpha**2 / (np.pi * np.cos(th) ** 4 * (alpha**2 + np.tan(th) ** 2) ** 2)

    def g1(c):
        t = np.tan(np.arccos(np.clip(c, 1e-6, 1.0)))
        return 2.0 / (1.0 + np.sqrt(1.0 + (alpha * t) ** 2))

    value = D * g1(cos_o) * g1(cos_i) / np.maximum(cos_o, 1e-6)
    return np.where((cos_o > 0) & (cos_i > 0), value, 0.0)


def _render(light: np.ndarray, lobe: str, alpha: float = 0.03, sub: int = 16,
            noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """(H, W) luminance of the ball under a distant light: each pixel the mean of sub × sub
    rays over its square (a box pixel), black behind the ball, a faint diffuse term."""
    u0, v0 = K[:2] @ CENTER / CENTER[2]
    rr, cc = np.mgrid[int(v0) - 30:int(v0) + 31, int(u0) - 30:int(u0) + 31]
    o = (np.arange(sub) + 0.5) / sub - 0.5
    ox, oy = (g.ravel() for g in np.meshgrid(o, o))
    uv = np.stack([cc.ravel()[:, None] + ox, rr.ravel()[:, None] + oy], axis=-1).reshape(-1, 2)
    d = pixels_to_rays(uv, K)
    b = d @ CENTER
    disc = b * b - (CENTER @ CENTER - RADIUS**2)
    hit = disc > 0
    t = b - np.sqrt(np.maximum(disc, 0.0))
    N = normalize(d * t[:, None] - CENTER)
    V = -d
    cos_o, cos_i = np.sum(N * V, axis=1), N @ light
    if lobe == "ggx":
        spec = _ggx(np.sum(N * normalize(V + light), axis=1), cos_o, cos_i, alpha)
    else:  # a Phong lobe about the mirror direction (another shape than the model's)
        spec = np.maximum(np.sum(reflect(V, N) * light, axis=1), 0.0) ** 3000
        spec = spec * 1000.0
    value = np.where(hit, spec + 0.5 * np.maximum(cos_i, 0.0), 0.0)
    img = np.zeros(SHAPE)
    img[rr, cc] = value.reshape(-1, sub * sub).mean(axis=1).reshape(rr.shape)
    if noise:
        img += noise * img.max() * np.random.default_rng(seed).standard_normal(SHAPE)
    return img


def _light_at(cos_view: float, azimuth_deg: float) -> np.ndarray:
    """The light that puts the highlight where the normal sees the camera at `cos_view`."""
    a = np.radians(azimuth_deg)
    v = -normalize(CENTER)
    e1 = normalize(np.cross(v, [0.0, 1.0, 0.0]))
    e2 = np.cross(v, e1)
    s = np.sqrt(1.0 - cos_view**2)
    n = normalize(cos_view * v + s * (np.cos(a) * e1 + np.sin(a) * e2))
    p = CENTER + RADIUS * n
    return reflect(-normalize(p), n)


def _both(img: np.ndarray) -> tuple[float, float, object]:
    sp = glossy_pixels(CENTER, RADIUS, K, None, SHAPE)
    y = img[sp.rows, sp.cols]
    sat = np.zeros(len(y), bool)
    quad = highlight_candidates(y, sat, sp, CENTER, RADIUS, K, None, lobe=False)[0]
    lobe = highlight_candidates(y, sat, sp, CENTER, RADIUS, K, None, lobe=True)[0]
    return quad, lobe, sp


def test_mirror_normal_reflects_the_camera_towards_the_light():
    L = _light_at(0.5, 30.0)
    n = mirror_normal(CENTER, RADIUS, L, -normalize(CENTER))
    p = CENTER + RADIUS * n
    assert angle_between_deg(reflect(-normalize(p), n), L) < 1e-6


@pytest.mark.parametrize("cos_view,azimuth", [(0.38, 35.0), (0.45, 200.0), (0.9, 100.0)])
def test_a_small_highlight_by_its_lobe(cos_view, azimuth):
    L = _light_at(cos_view, azimuth)
    img = _render(L, "ggx", noise=0.002)
    quad, lobe, _ = _both(img)
    assert lobe.pixels <= 12  # the small-highlight path
    e_lobe = angle_between_deg(lobe.direction, L)
    e_quad = angle_between_deg(quad.direction, L)
    # The lobe within a few hundredths of a degree wherever the highlight is; towards the rim
    # the quadric's vertex is off by much more.
    assert e_lobe < 0.1, (e_lobe, e_quad)
    if cos_view < 0.5:
        assert e_quad > 3 * e_lobe, (e_lobe, e_quad)


def test_a_lobe_of_another_shape_is_no_worse_than_the_quadric():
    # A Phong lobe about the mirror direction is not the model's GGX (no 1/cos θ_o, another
    # profile): near the rim the fit then gains less (0.75° against 1.04°), but still gains.
    L = _light_at(0.4, 35.0)
    quad, lobe, _ = _both(_render(L, "phong"))
    e_lobe = angle_between_deg(lobe.direction, L)
    e_quad = angle_between_deg(quad.direction, L)
    assert e_lobe < e_quad and e_lobe < 1.0, (e_lobe, e_quad)


def test_no_fit_from_too_few_pixels_or_a_turn_too_far():
    L = _light_at(0.9, 100.0)
    img = _render(L, "ggx")
    sp = glossy_pixels(CENTER, RADIUS, K, None, SHAPE)
    peak = int(np.argmax(img[sp.rows, sp.cols]))
    r, c = int(sp.rows[peak]), int(sp.cols[peak])
    nan = np.full(SHAPE, np.nan)
    assert fit_lobe(nan, np.zeros(SHAPE, bool), (r, c), (0, 0), CENTER, RADIUS, K, None,
                    L) is None
    ok = fit_lobe(img, np.zeros(SHAPE, bool), (r, c), (0, 0), CENTER, RADIUS, K, None, L)
    assert ok is not None and angle_between_deg(ok.direction, L) < 0.05
    assert 0.02 < ok.alpha < 0.04  # the render's roughness, 0.03
    # Started 10° away the fit ends in a local minimum off the highlight: refused, not a wrong
    # answer.
    far = normalize(L + np.tan(np.radians(10.0)) * normalize(np.cross(L, [0.0, 0.0, 1.0])))
    assert fit_lobe(img, np.zeros(SHAPE, bool), (r, c), (0, 0), CENTER, RADIUS, K, None,
                    far) is None
