"""A sphere's shadow on the floor it rests on, under a distant or a point light.

The floor is the plane R below the spheres' centres (`floor_plane`).  A shadow's outline is the
sphere's silhouette seen from the light — eq. (1) of the paper (section 5) with the light as the
camera: under a distant light L every floor point X of the outline satisfies ‖(X − C) × L‖ = R
(the cylinder about the line through C along L); under a point light P, X lies on a line from P
tangent to the sphere (the cone, `shadow_outline`).  A lit floor against a shadow is a clean
step, which a glossy sphere's rim is not: `ffls.lights.glossy_fit` fits glossy spheres' centres
and lights to these edges (`shadow_edges`).  Camera frame throughout (`ffls.conventions`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ffls.conventions import rays_to_pixels, tangent_basis

FloatArray = NDArray[np.float64]


def floor_plane(centers: FloatArray, radius: float) -> tuple[FloatArray, float]:
    """The floor the spheres rest on, (n, d) with n·X = d: the plane of the centres (least
    squares) moved R along its normal away from the camera (at the origin); n points up
    (towards the camera's side)."""
    m = centers.mean(axis=0)
    _, _, vt = np.linalg.svd(centers - m)
    n = vt[2]
    if n @ (-m) < 0:
        n = -n
    return n, float(n @ m - radius)


def shadow_outline(center: FloatArray, radius: float, light: FloatArray, n: FloatArray,
                   d: float, count: int = 180, position: FloatArray | None = None
                   ) -> tuple[FloatArray, FloatArray] | None:
    """The edge of a sphere's shadow on the floor under a distant light, or a point light at
    `position`.

    The cylinder of radius R about the line through C along L meets the floor n·X = d in an
    ellipse.  A point light P at distance D from C casts the cone of the lines from P tangent
    to the sphere: they touch it on the circle about C + (R²/D²)(P − C) of radius
    R √(1 − R²/D²) (`light` is then the unit direction from C towards P).  Returns (points
    (count, 3) on the floor, its centre (3,)), camera frame; None when the light is below the
    floor's horizon (n·L < 0.1) or inside the sphere."""
    nl = float(n @ light)
    if nl < 0.1:
        return None
    e1, e2 = tangent_basis(light)
    ang = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
    if position is None:
        Q = center + radius * ring
        t = (d - Q @ n) / nl
        X = Q + t[:, None] * light
        x0 = center + (d - center @ n) / nl * light
        return X, x0
    P = np.asarray(position, dtype=np.float64)
    D = float(np.linalg.norm(P - center))
    if D <= radius * 1.001:
        return None
    q = (radius / D) ** 2
    Q = center + q * (P - center) + radius * np.sqrt(1.0 - q) * ring
    u = Q - P  # from the light through the tangent points, down to the floor
    un = u @ n
    if np.any(un >= 0):
        return None
    X = P + ((d - P @ n) / un)[:, None] * u
    v = center - P
    x0 = P + (d - P @ n) / float(v @ n) * v
    return X, x0


def shadow_edges(image: NDArray, centers: FloatArray, k: int, radius: float, light: FloatArray,
                 n: FloatArray, d: float, K: NDArray, distortion: NDArray | None,
                 reach_px: float = 3.5, position: FloatArray | None = None) -> FloatArray:
    """Sub-pixel points (P, 2) of sphere `k`'s shadow edge in one photo (`radial_edges` along
    rays from the shadow's centre through its predicted outline, `shadow_outline`), where the
    floor there is in view: inside the image, off every sphere's disc (with a 2 px margin
    beyond the profile's reach `reach_px`)."""
    from ffls.lights.silhouette import outline_circle, radial_edges

    got = shadow_outline(centers[k], radius, light, n, d, position=position)
    if got is None:
        return np.zeros((0, 2))
    X, x0 = got
    if np.any(X[:, 2] <= 0) or x0[2] <= 0:
        return np.zeros((0, 2))
    pts = rays_to_pixels(X, K, distortion)
    c0 = rays_to_pixels(x0[None], K, distortion)[0]
    h, w = image.shape
    m = reach_px + 1.0
    ok = (pts[:, 0] > m) & (pts[:, 0] < w - 1 - m) & (pts[:, 1] > m) & (pts[:, 1] < h - 1 - m)
    for c in centers:
        u, v, r = outline_circle(c, radius, K, distortion)
        ok &= np.hypot(pts[:, 0] - u, pts[:, 1] - v) > r + 2.0 + reach_px
    if ok.sum() < 10:
        return np.zeros((0, 2))
    r_mean = float(np.mean(np.linalg.norm(pts - c0, axis=1)))
    if not r_mean > 3.0:
        return np.zeros((0, 2))
    got_pts, _ = radial_edges(image, (c0[0], c0[1], r_mean), center_px=c0, outline=pts[ok],
                              half_width=reach_px, max_rim_falloff=np.inf)
    return got_pts


def shadow_window(center: FloatArray, radius: float, light: FloatArray, n: FloatArray, d: float,
                  K: NDArray, distortion: NDArray | None, margin_px: float = 10.0,
                  position: FloatArray | None = None) -> tuple[float, float, float, float] | None:
    """The image window (r0, r1, c0, c1) holding a sphere's predicted shadow outline
    (`shadow_outline`) and `margin_px` about it — the pixels `shadow_edges` reads with a reach
    below the margin; None when the light casts no shadow on the floor in front of the
    camera."""
    got = shadow_outline(center, radius, light, n, d, position=position)
    if got is None:
        return None
    X, x0 = got
    if np.any(X[:, 2] <= 0) or x0[2] <= 0:
        return None
    pts = rays_to_pixels(np.vstack([X, x0[None]]), K, distortion)
    (c0, r0), (c1, r1) = pts.min(axis=0), pts.max(axis=0)
    return (float(np.floor(r0 - margin_px)), float(np.ceil(r1 + margin_px) + 1),
            float(np.floor(c0 - margin_px)), float(np.ceil(c1 + margin_px) + 1))
