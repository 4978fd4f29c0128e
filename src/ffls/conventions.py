"""Coordinate conventions of ffls — the only module where these formulas live.

Everything here is written down in ``docs/conventions.md`` and tested by round trips in
``tests/test_conventions.py``.  Summary:

*Camera frame* (OpenCV)
    x right, y down, z forward (the viewing direction).  Pixel (column i, row j) has its centre at
    image coordinates (u, v) = (i, j); its ray is ``normalize(K⁻¹ [u, v, 1])`` after undoing lens
    distortion (OpenCV's k1 k2 p1 p2 k3 model).

*Stage frame*
    Origin at the scene centre (centroid of the sphere centres unless the manifest overrides it);
    z = unit normal of the least-squares plane through the sphere centres, on the camera's side;
    x = direction of the camera centre seen from the origin, projected onto that plane;
    y = z × x (so +y is the camera's right).  With fewer than three spheres z falls back to the
    manifest's ``up`` or to the camera's image-up (−y of the camera frame).

*Environment maps* live in the stage frame.  Lat-long texel (row r, col c) of an H×W map has
    u = (c + 0.5)/W, v = (r + 0.5)/H, θ = πv from +z and direction
    d = (sin θ cos 2πu, −sin θ sin 2πu, cos θ).  The centre column faces −x (away from the
    camera, i.e. the camera's view direction), the top row is the zenith and +y (camera right)
    is at u = 0.75.  Other layouts follow skylibs' ``EnvironmentMap`` under the axis map
    stage (x, y, z) = skylibs (z, x, y).

*Hemisphere pictures* use the equal-area concentric disc of Shirley & Chiu (1997): seen from
    above with the camera at the bottom, disc coordinate a (right) is stage +y, b (up) is stage −x,
    and radius r = sqrt(1 − cos θ).

*RTI ``.lp`` frame*: x right, y up, z towards the camera, i.e. camera (x, −y, −z).  A capture
    given by an ``.lp`` alone has the stage frame stage = (−y, x, z) of the ``.lp`` vector.

*Units*: lengths in the capture's unit (metres by default), radiance linear, angles in degrees at
    every interface (files, CLI, reports) and radians inside formulas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# --------------------------------------------------------------------------------------------
# Vectors and angles
# --------------------------------------------------------------------------------------------


def normalize(vectors: ArrayLike, axis: int = -1) -> FloatArray:
    """Scale vectors to unit length along `axis` (zero vectors stay zero).

    Parameters
    ----------
    vectors : (..., 3) array_like
    """
    v = np.asarray(vectors, dtype=np.float64)
    norm = np.linalg.norm(v, axis=axis, keepdims=True)
    return np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)


def tangent_basis(direction: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors (e1, e2) that make a unit `direction` d a right-handed orthonormal frame
    (e1, e2, d): e1 = normalize(d × a), e2 = d × e1, with a the x axis unless d lies within
    about 26° of it (|d_x| ≥ 0.9), then the y axis.  The light fits turn a direction by small
    angles along e1 and e2; the figures draw circles about d with them.

    Parameters
    ----------
    direction : (3,) array_like — unit vector (not normalised here).
    """
    d = np.asarray(direction, dtype=np.float64)
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = normalize(np.cross(d, helper))
    return e1, np.cross(d, e1)


def angle_between_deg(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Angle in degrees between direction vectors, accurate also for tiny angles.

    Uses ``atan2(|a × b|, a · b)``, which unlike ``arccos`` keeps full precision near 0° and 180°.

    Parameters
    ----------
    a, b : (..., 3) array_like — need not be unit length.

    Returns
    -------
    (...) float — degrees in [0, 180].
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    return np.degrees(np.arctan2(cross, dot))


def direction_from_angles(theta_deg: ArrayLike, phi_deg: ArrayLike) -> FloatArray:
    """Stage-frame unit vector from zenith angle θ and azimuth φ (degrees).

    θ is measured from stage +z (the zenith), φ from stage +x (the camera's direction) towards
    +y (the camera's right): ``(sin θ cos φ, sin θ sin φ, cos θ)``.  These are the angles of the
    paper's table 1 (φ = 0 is the camera direction).

    Returns
    -------
    (..., 3) float — unit vectors, stage frame.
    """
    t = np.radians(np.asarray(theta_deg, dtype=np.float64))
    p = np.radians(np.asarray(phi_deg, dtype=np.float64))
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)


def angles_from_direction(direction_stage: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Inverse of `direction_from_angles`: (θ, φ) in degrees, φ in (−180, 180]."""
    d = normalize(direction_stage)
    theta = np.degrees(np.arccos(np.clip(d[..., 2], -1.0, 1.0)))
    phi = np.degrees(np.arctan2(d[..., 1], d[..., 0]))
    return theta, phi


# --------------------------------------------------------------------------------------------
# Camera: pixels ↔ rays (OpenCV pinhole + Brown–Conrady distortion k1 k2 p1 p2 k3)
# --------------------------------------------------------------------------------------------


def intrinsic_matrix(fx: float, fy: float, cx: float, cy: float) -> FloatArray:
    """The 3×3 camera matrix K of OpenCV (pixels; centre of pixel (0, 0) at (0, 0))."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _distortion5(distortion: ArrayLike | None) -> FloatArray | None:
    if distortion is None:
        return None
    d = np.zeros(5)
    given = np.asarray(distortion, dtype=np.float64).ravel()[:5]
    d[: given.size] = given
    return None if not np.any(d) else d


def distort_normalized(xy: ArrayLike, distortion: ArrayLike | None) -> FloatArray:
    """Apply OpenCV's lens distortion to normalized image coordinates.

    Parameters
    ----------
    xy : (N, 2) array_like — ideal normalized coordinates (x/z, y/z), camera frame.
    distortion : (5,) array_like or None — k1, k2, p1, p2, k3 (shorter lists are zero-padded).

    Returns
    -------
    (N, 2) float — distorted normalized coordinates (OpenCV ``projectPoints`` model).
    """
    xy = np.asarray(xy, dtype=np.float64)
    d = _distortion5(distortion)
    if d is None:
        return xy.copy()
    k1, k2, p1, p2, k3 = d
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def undistort_normalized(
    xy_distorted: ArrayLike, distortion: ArrayLike | None, iterations: int = 50
) -> FloatArray:
    """Invert `distort_normalized` by Newton iteration on the 2×2 Jacobian.

    OpenCV's ``undistortPoints`` stops after a few fixed-point steps and leaves errors of
    ~0.01 px at the image corners for strong barrel distortion; sphere centres need better.
    """
    target = np.asarray(xy_distorted, dtype=np.float64)
    d = _distortion5(distortion)
    if d is None:
        return target.copy()
    xy = target.copy()
    eps = 1e-7
    for _ in range(iterations):
        f = distort_normalized(xy, d) - target
        if np.max(np.abs(f), initial=0.0) < 1e-14:
            break
        fx = (distort_normalized(xy + [eps, 0.0], d) - distort_normalized(xy - [eps, 0.0], d)) / (
            2 * eps
        )
        fy = (distort_normalized(xy + [0.0, eps], d) - distort_normalized(xy - [0.0, eps], d)) / (
            2 * eps
        )
        det = fx[..., 0] * fy[..., 1] - fy[..., 0] * fx[..., 1]
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        dx = (f[..., 0] * fy[..., 1] - fy[..., 0] * f[..., 1]) / det
        dy = (fx[..., 0] * f[..., 1] - f[..., 0] * fx[..., 1]) / det
        xy = xy - np.stack([dx, dy], axis=-1)
    return xy


def pixels_to_rays(
    pixels: ArrayLike, K: ArrayLike, distortion: ArrayLike | None = None
) -> FloatArray:
    """Unit rays, camera frame, through image points.

    Parameters
    ----------
    pixels : (N, 2) array_like — (u, v) image coordinates in pixels; pixel (i, j) centre = (i, j).
    K : (3, 3) array_like — camera matrix.
    distortion : (5,) array_like or None — OpenCV k1 k2 p1 p2 k3.

    Returns
    -------
    (N, 3) float — unit vectors, camera frame (x right, y down, z forward).
    """
    uv = np.asarray(pixels, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * (uv[..., 1] - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    xy = undistort_normalized(np.stack([x, y], axis=-1), distortion)
    return normalize(np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1))


def rays_to_pixels(
    rays_camera: ArrayLike, K: ArrayLike, distortion: ArrayLike | None = None
) -> FloatArray:
    """Project camera-frame points or ray directions (z > 0) to image coordinates.

    Parameters
    ----------
    rays_camera : (N, 3) array_like — points or directions, camera frame.
    K : (3, 3) array_like — camera matrix.
    distortion : (5,) array_like or None — OpenCV k1 k2 p1 p2 k3.

    Returns
    -------
    (N, 2) float — (u, v) in pixels.
    """
    r = np.asarray(rays_camera, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    xy = r[..., :2] / r[..., 2:3]
    xy = distort_normalized(xy, distortion)
    u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
    v = K[1, 1] * xy[..., 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


# --------------------------------------------------------------------------------------------
# Stage frame
# --------------------------------------------------------------------------------------------

CAMERA_IMAGE_UP = np.array([0.0, -1.0, 0.0])  # camera frame: image-up is −y
CAMERA_IMAGE_DOWN = -CAMERA_IMAGE_UP


@dataclass(frozen=True)
class StageFrame:
    """The stage frame, expressed in camera coordinates.

    Attributes
    ----------
    origin_camera : (3,) float — scene centre, camera frame, capture units.
    axes_camera : (3, 3) float — rows are the stage x, y, z unit axes in camera coordinates
        (a rotation matrix: ``axes_camera @ v_camera`` gives stage components).
    """

    origin_camera: FloatArray
    axes_camera: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_camera", np.asarray(self.origin_camera, float).copy())
        object.__setattr__(self, "axes_camera", np.asarray(self.axes_camera, float).copy())

    def points_to_stage(self, points_camera: ArrayLike) -> FloatArray:
        """(N, 3) camera-frame points → (N, 3) stage-frame points."""
        return (np.asarray(points_camera, float) - self.origin_camera) @ self.axes_camera.T

    def points_to_camera(self, points_stage: ArrayLike) -> FloatArray:
        """(N, 3) stage-frame points → (N, 3) camera-frame points."""
        return np.asarray(points_stage, float) @ self.axes_camera + self.origin_camera

    def directions_to_stage(self, directions_camera: ArrayLike) -> FloatArray:
        """(N, 3) camera-frame directions → stage frame (rotation only)."""
        return np.asarray(directions_camera, float) @ self.axes_camera.T

    def directions_to_camera(self, directions_stage: ArrayLike) -> FloatArray:
        """(N, 3) stage-frame directions → camera frame (rotation only)."""
        return np.asarray(directions_stage, float) @ self.axes_camera

    @property
    def camera_center_stage(self) -> FloatArray:
        """(3,) the camera's optical centre in stage coordinates."""
        return self.points_to_stage(np.zeros(3))

    def to_dict(self) -> dict:
        """The ``stage`` object of ``lights.json``: origin and x, y, z axes, camera frame."""
        return {
            "origin": [float(c) for c in self.origin_camera],
            "axes": [[float(c) for c in row] for row in self.axes_camera],
        }

    @classmethod
    def from_dict(cls, data: dict) -> StageFrame:
        return cls(np.asarray(data["origin"], float), np.asarray(data["axes"], float))


def stage_frame_from_spheres(
    centers_camera: ArrayLike,
    origin_camera: ArrayLike | None = None,
    up_camera: ArrayLike | None = None,
    weights: ArrayLike | None = None,
) -> StageFrame:
    """Build the stage frame from the sphere centres (see module docstring).

    Parameters
    ----------
    centers_camera : (K, 3) array_like — sphere centres, camera frame, K ≥ 1.
    origin_camera : (3,) array_like, optional — manifest override of the scene centre.
    up_camera : (3,) array_like, optional — manifest ``up``; used for z when K < 3 (or the
        centres are collinear), and to break the tie when the plane contains the camera.
    weights : (K,) array_like, optional — each centre's weight in the plane's fit (the
        inverse variance of its distance from the plane): the plane through the weighted
        mean minimising the weighted sum of squared distances.  Default: equal.  The scene
        centre stays the plain mean.

    Returns
    -------
    StageFrame
    """
    centers = np.atleast_2d(np.asarray(centers_camera, dtype=np.float64))
    origin = centers.mean(axis=0) if origin_camera is None else np.asarray(origin_camera, float)
    fallback_up = normalize(CAMERA_IMAGE_UP if up_camera is None else np.asarray(up_camera, float))
    z = fallback_up
    if len(centers) >= 3:
        w = (np.ones(len(centers)) if weights is None
             else np.asarray(weights, dtype=np.float64).reshape(-1))
        if w.shape != (len(centers),) or not np.all(np.isfinite(w)) or np.any(w < 0) \
                or not w.sum() > 0:
            raise ValueError("stage plane weights must be K finite non-negative numbers")
        mean = (w[:, None] * centers).sum(axis=0) / w.sum()
        centred = np.sqrt(w)[:, None] * (centers - mean)
        _, s, vt = np.linalg.svd(centred, full_matrices=True)
        # Collinear centres leave the plane undetermined: keep the fallback up.
        if s[1] > 1e-9 * max(s[0], 1e-300):
            z = vt[2]
    to_camera = -origin
    side = float(np.dot(z, to_camera))
    if abs(side) < 1e-12:
        side = float(np.dot(z, fallback_up))
    if side < 0:
        z = -z
    x = to_camera - np.dot(to_camera, z) * z
    if np.linalg.norm(x) < 1e-9 * max(np.linalg.norm(to_camera), 1e-300):
        # Camera straight above the stage: let +x point to the bottom of the image.
        x = CAMERA_IMAGE_DOWN - np.dot(CAMERA_IMAGE_DOWN, z) * z
    x = normalize(x)
    y = np.cross(z, x)
    return StageFrame(origin, np.stack([x, y, z]))


# --------------------------------------------------------------------------------------------
# Environment maps: lat-long and the skylibs axis map
# --------------------------------------------------------------------------------------------


def latlong_to_direction(u: ArrayLike, v: ArrayLike) -> FloatArray:
    """Stage-frame unit direction of lat-long coordinates (u, v) ∈ [0, 1]².

    d = (sin θ cos 2πu, −sin θ sin 2πu, cos θ) with θ = πv (``docs/conventions.md``).
    """
    u = np.asarray(u, dtype=np.float64)
    theta = np.pi * np.asarray(v, dtype=np.float64)
    phi = 2 * np.pi * u
    s = np.sin(theta)
    return np.stack([s * np.cos(phi), -s * np.sin(phi), np.cos(theta)], axis=-1)


def direction_to_latlong(direction_stage: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Inverse of `latlong_to_direction`: u ∈ [0, 1), v ∈ [0, 1]."""
    d = normalize(direction_stage)
    v = np.arccos(np.clip(d[..., 2], -1.0, 1.0)) / np.pi
    u = np.mod(np.arctan2(-d[..., 1], d[..., 0]) / (2 * np.pi), 1.0)
    return u, v


def latlong_texel_uv(height: int, width: int) -> tuple[FloatArray, FloatArray]:
    """(H, W) u and v of every texel centre of an H×W lat-long map."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    return np.broadcast_to(u, (height, width)), np.broadcast_to(v[:, None], (height, width))


def stage_to_skylibs(direction_stage: ArrayLike) -> FloatArray:
    """Stage (x, y, z) → skylibs world (x, y, z): stage (x, y, z) = skylibs (z, x, y)."""
    d = np.asarray(direction_stage, dtype=np.float64)
    return np.stack([d[..., 1], d[..., 2], d[..., 0]], axis=-1)


def skylibs_to_stage(direction_skylibs: ArrayLike) -> FloatArray:
    """Inverse of `stage_to_skylibs`."""
    d = np.asarray(direction_skylibs, dtype=np.float64)
    return np.stack([d[..., 2], d[..., 0], d[..., 1]], axis=-1)


# --------------------------------------------------------------------------------------------
# RTI light-position frame (.lp files)
# --------------------------------------------------------------------------------------------


def camera_to_rti(direction_camera: ArrayLike) -> FloatArray:
    """Camera frame (x right, y down, z forward) → RTI frame (x right, y up, z to the camera)."""
    d = np.asarray(direction_camera, dtype=np.float64)
    return d * np.array([1.0, -1.0, -1.0])


def rti_to_camera(direction_rti: ArrayLike) -> FloatArray:
    """Inverse of `camera_to_rti` (the same flip)."""
    return camera_to_rti(direction_rti)


# The stage frame of a capture given by an ``.lp`` file alone (no spheres): the camera looks
# straight down the stage's z, so z = the RTI z (towards the camera), x = image-down (camera +y)
# and y = image-right (camera +x) — the stage frame's rule for a camera straight above the stage.
RTI_STAGE_AXES_CAMERA = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def rti_stage_frame() -> StageFrame:
    """The stage frame of an RTI capture: origin at the camera-frame origin, axes
    `RTI_STAGE_AXES_CAMERA` (stage x = image-down, y = image-right, z = towards the camera)."""
    return StageFrame(np.zeros(3), RTI_STAGE_AXES_CAMERA)


def rti_to_stage(direction_rti: ArrayLike) -> FloatArray:
    """``.lp`` (RTI) vector → stage frame of an RTI capture: stage = (−y, x, z) of it."""
    d = np.asarray(direction_rti, dtype=np.float64)
    return np.stack([-d[..., 1], d[..., 0], d[..., 2]], axis=-1)


def stage_to_rti(direction_stage: ArrayLike) -> FloatArray:
    """Inverse of `rti_to_stage`: RTI = (y, −x, z) of the stage vector."""
    d = np.asarray(direction_stage, dtype=np.float64)
    return np.stack([d[..., 1], -d[..., 0], d[..., 2]], axis=-1)


# --------------------------------------------------------------------------------------------
# Hemisphere pictures: Shirley–Chiu concentric map
# --------------------------------------------------------------------------------------------


def square_to_disc(s: ArrayLike, t: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Shirley & Chiu (1997) concentric map of the square [−1, 1]² onto the unit disc.

    Equal-area and adjacency preserving — the parameterization the paper prefers (section 6).
    """
    s = np.asarray(s, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    first = np.abs(s) > np.abs(t)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(first, s, t)
        phi = np.where(first, (np.pi / 4) * (t / s), (np.pi / 2) - (np.pi / 4) * (s / t))
    phi = np.where((s == 0) & (t == 0), 0.0, phi)
    return r * np.cos(phi), r * np.sin(phi)


def disc_to_square(a: ArrayLike, b: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Inverse of `square_to_disc`."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    r = np.hypot(a, b)
    phi = np.arctan2(b, a)
    phi = np.where(phi < -np.pi / 4, phi + 2 * np.pi, phi)  # phi ∈ [−π/4, 7π/4)
    s = np.empty_like(r)
    t = np.empty_like(r)
    sector = np.floor((phi + np.pi / 4) / (np.pi / 2)).astype(int) % 4
    # sector 0: right (s = r), 1: top (t = r), 2: left (s = −r), 3: bottom (t = −r)
    m = sector == 0
    s[m] = r[m]
    t[m] = r[m] * phi[m] / (np.pi / 4)
    m = sector == 1
    t[m] = r[m]
    s[m] = -r[m] * (phi[m] - np.pi / 2) / (np.pi / 4)
    m = sector == 2
    s[m] = -r[m]
    t[m] = -r[m] * (phi[m] - np.pi) / (np.pi / 4)
    m = sector == 3
    t[m] = -r[m]
    s[m] = r[m] * (phi[m] - 3 * np.pi / 2) / (np.pi / 4)
    return s, t


def direction_to_disc(direction_stage: ArrayLike) -> FloatArray:
    """Upper-hemisphere stage direction → point of the equal-area disc picture.

    Seen from above with the camera at the bottom: a (right) = stage +y (the camera's right),
    b (up) = stage −x (away from the camera), r = sqrt(1 − cos θ) (area-preserving).  Directions
    below the horizon are clamped onto the rim.

    Returns
    -------
    (..., 2) float — (a, b) in the unit disc.
    """
    d = normalize(direction_stage)
    r = np.sqrt(np.clip(1.0 - d[..., 2], 0.0, 1.0))
    horizontal = np.hypot(d[..., 0], d[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(horizontal > 0, r / horizontal, 0.0)
    return np.stack([d[..., 1] * scale, -d[..., 0] * scale], axis=-1)


def disc_to_direction(disc: ArrayLike) -> FloatArray:
    """Inverse of `direction_to_disc` for points in the unit disc (upper hemisphere)."""
    p = np.asarray(disc, dtype=np.float64)
    a, b = p[..., 0], p[..., 1]
    r2 = np.clip(a * a + b * b, 0.0, 1.0)
    z = 1.0 - r2
    k = np.sqrt(np.clip(2.0 - r2, 0.0, None))  # |horizontal| = r·sqrt(2 − r²)
    return np.stack([-b * k, a * k, z], axis=-1)
