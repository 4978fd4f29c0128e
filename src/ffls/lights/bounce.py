"""The light a sphere gets from its surroundings besides the lamp (see `ffls.lights.model`).

* The floor bounce's shape: the view factor of the lit floor from each pixel's footprint, less
  the sphere's own shadow (first order), and the light the sphere itself throws on the floor
  around its foot and gets back (second order).
* Neighbouring spheres, when two stand close together: the light each throws on the other's
  facing side (`neighbour_bounce_factor`) and the shadow each casts on the other under a low
  light from that side (`neighbour_shadow`); spheres more than `NEIGHBOUR_REACH` radii apart
  are left out.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ffls.conventions import normalize, tangent_basis
from ffls.lights.sphere_pixels import SpherePixels

FloatArray = NDArray[np.float64]


def _floor_kernel(P: FloatArray, N: FloatArray, X: FloatArray, up: FloatArray) -> NDArray:
    """(M, Q) max(0, N·(X − P)) max(0, (P − X)·up) / |X − P|⁴: the form-factor kernel (times
    π) between surface points P (M, 3) with unit normals N and floor points X (Q, 3).

    With v = X − P: ‖v‖² = ‖X‖² − 2 P·X + ‖P‖², N·v = N·X − N·P, −v·up = P·up − X·up — two
    (M, 3) × (3, Q) products instead of (M, Q) arrays per component (the light fits call this
    a score of times a photo).  In single precision, about the points' own centre (so that
    ‖X − P‖², a few centimetres squared, is not the difference of two metres squared): the
    (M, Q) passes are the light fits' largest cost at 12 MP, and the kernel's sums are used to
    a few parts in 10⁴ (the floor bounce is a few per cent of a sphere's light).
    """
    o = P.mean(axis=0)
    p = (P - o).astype(np.float32)
    x = (X - o).astype(np.float32)
    n = np.asarray(N, dtype=np.float32)
    u = np.asarray(up, dtype=np.float32)
    r2 = p @ (-2.0 * x.T)
    r2 += (p * p).sum(axis=1)[:, None]
    r2 += (x * x).sum(axis=1)[None, :]
    k = n @ x.T
    k -= (n * p).sum(axis=1)[:, None]
    np.maximum(k, 0.0, out=k)
    h = (p @ u)[:, None] - (x @ u)[None, :]
    np.maximum(h, 0.0, out=h)
    k *= h
    # A floor point on the surface point itself (the contact point, in the second order's
    # table): 0/0 there, where the kernel's integral has no weight.
    np.maximum(r2, 1e-18, out=r2)
    r2 *= r2
    k /= r2
    return k


def bounce_factor(
    sp: SpherePixels,
    up: NDArray,
    center: NDArray | None = None,
    radius: float | None = None,
    light: NDArray | None = None,
    n_rings: int = 6,
    n_sectors: int = 16,
) -> FloatArray:
    """(M,) how much of the lit floor each pixel's footprint sees (the floor bounce's shape).

    The view factor of the whole floor plane below from a surface point with normal N is
    (1 − N·up)/2 (the sphere-to-plane form factor, Sillion & Puech 1994).  When `light` is
    given, the part of the floor in the sphere's own shadow sends nothing back, and its form
    factor is subtracted: the shadow of a sphere resting on the floor under a light from L
    is the ellipse where the cylinder of radius R about the axis through C along L meets the
    floor (semi-axes R/(L·up) along L's horizontal direction and R across), integrated by
    equal-area samples, dF = max(0, N·(x − P)) ((P − x)·up) / (π |x − P|⁴) dA.  The shadow is
    what the lower half of a sphere sees most of, so a uniform floor overstates the bounce
    there by up to a half.

    Parameters
    ----------
    sp : SpherePixels; up : (3,) — camera frame.
    center, radius : the sphere (needed with `light`).
    light : (3,) unit direction towards the light from the sphere, camera frame, optional.
    """
    up = np.asarray(up, dtype=np.float64)
    uniform = np.einsum("ms,s->m", 0.5 * (1.0 - sp.normals @ up), sp.weights)
    if light is None or center is None or radius is None:
        return uniform
    L = normalize(light)
    lu = float(L @ up)
    if lu <= 0.02:
        return uniform  # a light at the horizon lights no floor (and the factor is unused)
    C = np.asarray(center, dtype=np.float64)
    S0 = C - (radius / lu) * L  # shadow centre on the floor plane (x − C)·up = −R
    horizontal = L - lu * up
    u1 = normalize(horizontal) if np.linalg.norm(horizontal) > 1e-9 else tangent_basis(up)[0]
    u2 = np.cross(up, u1)
    a, b = radius / lu, radius
    rho = np.sqrt((np.arange(n_rings) + 0.5) / n_rings)
    phi = 2 * np.pi * (np.arange(n_sectors) + 0.5) / n_sectors
    rr, pp = np.meshgrid(rho, phi, indexing="ij")
    X = (S0[None] + (a * rr * np.cos(pp)).reshape(-1, 1) * u1[None]
         + (b * rr * np.sin(pp)).reshape(-1, 1) * u2[None])          # (Q, 3)
    dA = np.pi * a * b / X.shape[0]
    P = np.einsum("msk,s->mk", sp.points, sp.weights)                # (M, 3)
    N = normalize(np.einsum("msk,s->mk", sp.normals, sp.weights))
    shadow = _floor_kernel(P, N, X, up).sum(axis=1, dtype=np.float64) * (dA / np.pi)
    return np.maximum(uniform - shadow, 0.0)


def _fibonacci_sphere(n: int) -> FloatArray:
    """(n, 3) unit vectors spread evenly over the sphere (equal areas)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _second_bounce_at(points: FloatArray, normals: FloatArray, up: FloatArray, C: FloatArray,
                      radius: float, L: FloatArray, n_sphere: int, n_angles: int,
                      n_radii: int, reach: float) -> FloatArray:
    """(P,) `second_bounce_factor` at surface points (P, 3) with unit normals (P, 3)."""
    e1, e2 = tangent_basis(up)
    # The floor: polar about the contact point T.
    x, w = np.polynomial.legendre.leggauss(n_radii)
    s, ws = (x + 1.0) / 2.0, w / 2.0
    rho = reach * radius * s**2
    d_rho = 2.0 * reach * radius * s * ws
    phi = 2.0 * np.pi * (np.arange(n_angles) + 0.5) / n_angles
    T = C - radius * up
    X = (T[None, None] + rho[None, :, None] * (np.cos(phi)[:, None, None] * e1
                                               + np.sin(phi)[:, None, None] * e2)).reshape(-1, 3)
    dA_x = np.broadcast_to(rho * d_rho * (2.0 * np.pi / n_angles), (n_angles, n_radii)).ravel()
    # The floor's irradiance from the sphere's lit side, per unit radiance scale.
    n_y = _fibonacci_sphere(n_sphere)
    lit = np.maximum(n_y @ L, 0.0)
    keep = lit > 0
    n_y, lit = n_y[keep], lit[keep]
    Y = C[None] + radius * n_y
    dA_y = 4.0 * np.pi * radius * radius / n_sphere
    V = X[:, None, :] - Y[None]                                       # (Q, Y, 3) sphere → floor
    r2 = np.einsum("qyk,qyk->qy", V, V)
    cos_y = np.maximum(np.einsum("qyk,yk->qy", V, n_y), 0.0)
    cos_x = np.maximum(-(V @ up), 0.0)
    E_floor = (lit[None] * cos_y * cos_x / (r2 * r2)).sum(axis=1) * dA_y  # (Q,)
    return _floor_kernel(points, normals, X, up) @ (E_floor * dA_x) / np.pi**2


# The second order's table: G over (height N·up, azimuth from the light's side, the light's
# angle from the zenith).  A sphere tangent to a plane looks the same at every size, so the
# table is the same for every sphere and capture: computed once per light angle, on demand.
SECOND_GRID = (25, 13)        # nodes in N·up ∈ [−1, 1] and in azimuth ∈ [0, π]
SECOND_THETA_STEP = 2.0       # degrees between the light-angle nodes, 0…90


@functools.lru_cache(maxsize=64)
def _second_bounce_table(theta_index: int) -> FloatArray:
    """(n_z, n_a) G for a unit sphere at the origin on the floor z = −1, lit from
    `theta_index` × `SECOND_THETA_STEP` degrees off the zenith, towards +x."""
    n_z, n_a = SECOND_GRID
    th = np.radians(min(theta_index * SECOND_THETA_STEP, 90.0))
    up = np.array([0.0, 0.0, 1.0])
    L = np.array([np.sin(th), 0.0, np.cos(th)])
    z = np.linspace(-1.0, 1.0, n_z)
    a = np.linspace(0.0, np.pi, n_a)
    zz, aa = np.meshgrid(z, a, indexing="ij")
    sin_z = np.sqrt(np.maximum(1.0 - zz**2, 0.0))
    nodes = np.stack([sin_z * np.cos(aa), sin_z * np.sin(aa), zz], axis=-1).reshape(-1, 3)
    table = _second_bounce_at(nodes, nodes, up, np.zeros(3), 1.0, L, 200, 24, 12, 4.0)
    table.flags.writeable = False
    return table.reshape(n_z, n_a)


def second_bounce_factor(
    sp: SpherePixels,
    up: NDArray,
    light: NDArray,
) -> FloatArray:
    """(M,) the light a sphere throws on the floor at its foot and gets back, per unit albedos.

    The lit side of a sphere resting on the floor lights the floor around its contact point,
    and that floor lights the sphere's lower half again: the second order of the floor
    bounce, ρ_floor ρ_sphere times

        G_p = 1/π² ∫_floor ∫_sphere max(0, n_y·L) k(y, x) k(x, p) dA_y dA_x,
        k(a, b) = cos θ_a cos θ_b / |a − b|²

    (the radiosity kernel; Cohen & Wallace, *Radiosity and Realistic Image Synthesis*, 1993,
    ch. 2), in units of the sphere's direct radiance scale (ρ_sphere E / π).  A low light
    lights the sphere's lower side, which faces the floor: on a floor of albedo 0.3 under a
    light 73° from the zenith the sphere's bottom is then 2.5 % brighter than the first order
    says, and a κ fitted without it comes out 0.35 for 0.3 (directions 0.4° off).  With the
    light high, the sphere's lower half is dark and the term vanishes.  A convex sphere and a
    plane see each other wherever both cosines are positive, so no visibility test is needed.

    Quadrature (`_second_bounce_at`): the sphere by 200 equal-area points; the floor in polar
    coordinates about the contact point out to 4 radii, radius ρ = 4 R s² over 12
    Gauss–Legendre nodes in s (dense where the kernel peaks, under the sphere), 24 angles.  G
    depends on a pixel only through its normal — its height N·up and its azimuth from the
    light's side (symmetric about the vertical plane through the light) — and on the light's
    angle from the zenith, not on the sphere's size: it is tabulated once (`SECOND_GRID`,
    every `SECOND_THETA_STEP`°) and interpolated (bilinear in the normal, linear in the
    light).  Against a 40-fold finer quadrature at every pixel: 0.0003 mean and 0.004
    largest error on values up to 0.1.

    Parameters
    ----------
    sp : SpherePixels; up : (3,) — camera frame.
    light : (3,) unit direction towards the light from the sphere, camera frame.
    """
    up = normalize(np.asarray(up, dtype=np.float64))
    L = normalize(np.asarray(light, dtype=np.float64))
    horizontal = L - float(L @ up) * up
    h = normalize(horizontal) if np.linalg.norm(horizontal) > 1e-9 else tangent_basis(up)[0]
    b = np.cross(up, h)
    n_z, n_a = SECOND_GRID
    theta = float(np.degrees(np.arccos(np.clip(L @ up, -1.0, 1.0))))
    ft = min(theta, 90.0) / SECOND_THETA_STEP
    it = min(int(ft), int(90.0 / SECOND_THETA_STEP) - 1)
    tt = ft - it
    table = (1.0 - tt) * _second_bounce_table(it) + tt * _second_bounce_table(it + 1)
    N = normalize(np.einsum("msk,s->mk", sp.normals, sp.weights))
    fz = (np.clip(N @ up, -1.0, 1.0) + 1.0) / 2.0 * (n_z - 1)
    fa = np.arctan2(np.abs(N @ b), N @ h) / np.pi * (n_a - 1)
    iz = np.minimum(fz.astype(int), n_z - 2)
    ia = np.minimum(fa.astype(int), n_a - 2)
    tz, ta = fz - iz, fa - ia
    return ((1 - tz) * (1 - ta) * table[iz, ia] + tz * (1 - ta) * table[iz + 1, ia]
            + (1 - tz) * ta * table[iz, ia + 1] + tz * ta * table[iz + 1, ia + 1])


class BounceShapes:
    """`bounce_factor` of each sphere, computed once for lights within `tol_deg` of one another.

    The shadow part moves with the light, but over a degree (the single-sphere fits, the joint
    fit and its second pass of one photo) it moves the bounce by about 10⁻³ of itself, far
    below the bounce's own model error; the integral was the light fits' largest cost at
    12 MP.  A tolerance of 1° against 0.25° moved the lights of 40 photos by at most 0.0011°
    (median 0.0002°) at 12 MP and 0.0008° at 400 × 300, and saves a sixth of the photos' time
    at 12 MP.  One instance per photo (a handful of spheres, a few lights each).
    """

    def __init__(self, tol_deg: float = 1.0) -> None:
        self.cos_tol = float(np.cos(np.radians(tol_deg)))
        self._known: list[tuple[SpherePixels, FloatArray, FloatArray]] = []
        self._second: list[tuple[SpherePixels, FloatArray, FloatArray]] = []

    def get(self, sp: SpherePixels, up: NDArray, center: NDArray | None, radius: float | None,
            light: NDArray | None) -> FloatArray:
        """`bounce_factor(sp, up, center, radius, light)`, reused when already known."""
        if light is None or center is None or radius is None:
            return bounce_factor(sp, up)
        L = normalize(np.asarray(light, dtype=np.float64))
        for held, L0, F in self._known:
            if held is sp and float(L0 @ L) >= self.cos_tol:
                return F
        F = bounce_factor(sp, up, center, radius, L)
        self._known.append((sp, L, F))
        return F

    def second(self, sp: SpherePixels, up: NDArray, light: NDArray) -> FloatArray:
        """`second_bounce_factor(sp, up, light)`, reused when already known."""
        L = normalize(np.asarray(light, dtype=np.float64))
        for held, L0, G in self._second:
            if held is sp and float(L0 @ L) >= self.cos_tol:
                return G
        G = second_bounce_factor(sp, up, L)
        self._second.append((sp, L, G))
        return G


# The fits model the light of a neighbour closer than this many of its radii (`neighbours_of`):
# there it reaches a few per cent of the facing rim's light ((2/3)(R/d)² ρ, the far-field form
# factor: 2 % at 5 R).  Farther, the first-order model errs by as much as it corrects: at 10
# radii (the default virtual stage's spheres stand 8.3 apart) the generalisation grid's medians
# rose in 12 rows and the bright floor's max went from 0.48° to 0.57° (docs/benchmarks.md,
# stop 10).  Most stages have no sphere so near, and pay nothing.
NEIGHBOUR_REACH = 5.0
NEIGHBOUR_SAMPLES = 400


def neighbours_of(centers: NDArray, radii: NDArray, k: int, reach: float = NEIGHBOUR_REACH,
                  senders: NDArray | None = None) -> list[tuple[FloatArray, float]]:
    """The spheres close enough to sphere `k` to light it: (centre (3,), radius) of every other
    sphere whose centre is within `reach` of its radii of sphere k's (camera frame), among
    `senders` ((K,) bool, default all: the matte ones — a glossy sphere, black or chrome, sends
    next to no diffuse light)."""
    c = np.asarray(centers, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)
    send = np.ones(len(c), bool) if senders is None else np.asarray(senders, bool)
    return [(c[j], float(r[j])) for j in range(len(c))
            if j != k and send[j] and np.linalg.norm(c[j] - c[k]) < reach * r[j]]


def neighbour_bounce_factor(
    points: NDArray,
    normals: NDArray,
    center: NDArray,
    radius: float,
    lights: NDArray,
    n_samples: int = NEIGHBOUR_SAMPLES,
) -> FloatArray:
    """(J, M) the light another diffuse sphere, lit by each of J lights, throws on M surface
    points of this one, per unit albedo of the other sphere and per unit direct irradiance.

    A neighbour B of albedo ρ under a light from l has radiance (ρ/π) E max(0, N_Q · l) at
    its point Q; the irradiance it gives a point P of normal N is the integral over B's
    surface of that radiance times the form-factor kernel cos θ_P cos θ_Q / |Q − P|² dA
    (Sillion & Puech 1994), which, both spheres convex and apart, needs no other visibility
    test than the two cosines.  Relative to the direct term E max(0, N·l), the factor here is

        G(P) = (1/π) Σ_Q max(0, N·ω) max(0, −N_Q·ω) max(0, N_Q·l) / |Q − P|² ΔA,

    ω = (Q − P)/|Q − P|, over `n_samples` equal-area points Q of B (Fibonacci), ΔA = 4πR²/n.
    Two 3.5 cm spheres of albedo 0.8, 6.5 cm apart (issue stage A's front pair), light each
    other's facing rims by up to 7 % of their direct light; left out, it stood in the shading
    calibration's residuals as a bright crescent on those sides.

    Parameters
    ----------
    points, normals : (M, 3) — this sphere's surface points and unit normals, camera frame.
    center : (3,), radius : float — the neighbour, camera frame, capture units.
    lights : (J, 3) unit — directions towards each light (a near light's from this sphere).
    """
    kernel = _neighbour_kernel(points, normals, center, radius, n_samples)   # (M, Q)
    nq = _fibonacci_sphere(n_samples).astype(np.float32)
    lit = np.maximum(nq @ np.asarray(lights, dtype=np.float32).T, 0.0)    # (Q, J)
    return (kernel @ lit).T.astype(np.float64)


# The kernels of the last few sphere pairs: the photos of a capture share their geometry, so each
# photo's neighbour light is one (M, Q) × (Q,) product (`neighbour_bounce_factor`).
_KERNELS: dict[bytes, NDArray[np.float32]] = {}
_KERNELS_KEPT = 32


def _neighbour_kernel(points: NDArray, normals: NDArray, center: NDArray, radius: float,
                      n_samples: int) -> NDArray[np.float32]:
    """(M, Q) cos θ_P cos θ_Q / |Q − P|² ΔA/π between M surface points and the neighbour's
    `n_samples` Fibonacci points (`neighbour_bounce_factor`), remembered for the pair."""
    P = np.ascontiguousarray(points, dtype=np.float64)
    N = np.ascontiguousarray(normals, dtype=np.float64)
    c = np.ascontiguousarray(center, dtype=np.float64)
    key = hashlib.blake2b(P.tobytes() + N.tobytes() + c.tobytes()
                          + np.array([radius, n_samples], np.float64).tobytes(),
                          digest_size=16).digest()
    hit = _KERNELS.get(key)
    if hit is not None:
        return hit
    # As `_floor_kernel`: (M, 3) × (3, Q) products about the points' own centre, in single
    # precision (the term is a few per cent of the light).
    o = P.mean(axis=0)
    p = (P - o).astype(np.float32)
    n = N.astype(np.float32)
    nq = _fibonacci_sphere(n_samples).astype(np.float32)                   # (Q, 3)
    q = (c - o).astype(np.float32) + np.float32(radius) * nq
    d2 = p @ (-2.0 * q.T)
    d2 += (p * p).sum(axis=1)[:, None]
    d2 += (q * q).sum(axis=1)[None, :]
    np.maximum(d2, 1e-18, out=d2)
    kernel = n @ q.T                                                      # N·v, v = Q − P
    kernel -= (n * p).sum(axis=1)[:, None]
    np.maximum(kernel, 0.0, out=kernel)
    cos_q = p @ nq.T                                                      # −N_Q·v
    cos_q -= (nq * q).sum(axis=1)[None, :]
    np.maximum(cos_q, 0.0, out=cos_q)
    kernel *= cos_q
    kernel /= d2 * d2                                  # cos θ_P cos θ_Q / |v|² (|v|² twice)
    kernel *= np.float32(4.0 * radius**2 / n_samples)  # ΔA / π
    if len(_KERNELS) >= _KERNELS_KEPT:
        _KERNELS.clear()
    _KERNELS[key] = kernel
    return kernel


def neighbour_light_shapes(
    pixels: Sequence[SpherePixels | None],
    centers: NDArray,
    radii: NDArray,
    origin: NDArray,
    direction: NDArray,
    inverse_distance: float,
    albedo: float,
    reach: float = NEIGHBOUR_REACH,
    senders: NDArray | None = None,
) -> tuple[list[FloatArray | None], list[NDArray[np.bool_] | None]]:
    """Per sphere, what its neighbours do to its pixels under one light (None for both: no
    neighbour within `reach`, as on most stages).

    Returns
    -------
    light : per sphere (Mₖ,) float — the light the neighbours send each pixel, per unit of
        the sphere's own direct scale: the shape `ffls.lights.joint.fit_joint` adds to its
        model (``neighbour_light``); the neighbours' albedo is `albedo`
        (``LightsParams.sphere_albedo``).
    shadowed : per sphere (Mₖ,) bool — pixels a neighbour hides from the light
        (`neighbour_shadow`), which the fit leaves out.

    The light is seen from each sphere as in the near-light model, towards d + w (O − Cₖ);
    `pixels` may hold None for a sphere not fitted (it gets None); `senders` as in
    `neighbours_of`.
    """
    C = np.asarray(centers, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    light: list[FloatArray | None] = []
    shadowed: list[NDArray[np.bool_] | None] = []
    for k, sp in enumerate(pixels):
        near_by = [] if sp is None else neighbours_of(C, r, k, reach, senders)
        if not near_by:
            light.append(None)
            shadowed.append(None)
            continue
        towards = normalize(d + inverse_distance * (np.asarray(origin, float) - C[k]))[None]
        n = normalize(sp.mean_normals)
        points = C[k] + r[k] * n
        h = np.zeros(len(n))
        for c_b, r_b in near_by:
            h += neighbour_bounce_factor(points, n, c_b, r_b, towards)[0]
        light.append(albedo * h)
        shadowed.append(neighbour_shadow(points, towards, near_by)[0])
    return light, shadowed


# A neighbour's shadow is widened by this angle (degrees) about the light's direction: the
# light's own size (the paper's 10 cm light at 2 m: 1.4°) and the error of the direction the
# shadow is cast from.
SHADOW_MARGIN_DEG = 3.0


def neighbour_shadow(
    points: NDArray,
    lights: NDArray,
    neighbours: list[tuple[FloatArray, float]],
    margin_deg: float = SHADOW_MARGIN_DEG,
) -> NDArray[np.bool_]:
    """(J, M) whether a neighbouring sphere stands between each of M surface points and each of
    J lights (its shadow, widened by `margin_deg` for the penumbra): the ray P + t l, t > 0,
    passes within R_B + t tan(margin) of a neighbour's centre.

    Two spheres side by side shadow each other's facing sides under a low light from that side:
    a band of the lit side goes dark, which the model would read as a shifted sphere (issue
    stage A's front pair).  Those pixels are left out of the fits rather than modelled, as the
    penumbra of an area light is not known.

    Parameters
    ----------
    points : (M, 3) — surface points, camera frame; lights : (J, 3) unit — towards each light.
    neighbours : (centre (3,), radius) of the other spheres (`neighbours_of`).
    """
    P = np.asarray(points, dtype=np.float64)
    L = np.asarray(lights, dtype=np.float64)
    out = np.zeros((len(L), len(P)), dtype=bool)
    tan_m = np.tan(np.radians(margin_deg))
    for c_b, r_b in neighbours:
        v = np.asarray(c_b, dtype=np.float64)[None] - P                  # (M, 3) P → C_B
        t = L @ v.T                                                      # (J, M) along l
        miss2 = np.maximum((v * v).sum(axis=1)[None] - t * t, 0.0)        # (J, M) ⊥ distance²
        out |= (t > 0) & (miss2 < (r_b + np.maximum(t, 0.0) * tan_m) ** 2)
    return out
