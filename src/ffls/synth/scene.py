"""The virtual light stage's geometry, camera and Mitsuba 3 scene description.

World = stage frame (``docs/conventions.md``): z up, origin at the centroid of the sphere
centres, +x towards the camera.  The default stage is fixed (described in the `ffls.synth`
package docstring); a `ffls.synth.stage.StageSpec` varies the camera, the spheres, decoys and an
ambient term — every function taking a ``stage`` argument defaults to `DEFAULT_STAGE`, which
gives back the fixed stage bit for bit.

Everything except `scene_dict` and the ``*_to_mitsuba`` helpers is plain numpy, so that tests and
other engineers can reason about the truth without importing Mitsuba.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls import conventions as cv
from ffls.synth.stage import GLOSSY_ALPHA, SENSOR_WIDTH_MM, StageSpec

DEFAULT_STAGE = StageSpec()

FloatArray = NDArray[np.float64]

# --------------------------------------------------------------------------------------------
# The stage (metres, stage frame)
# --------------------------------------------------------------------------------------------

SPHERE_RADIUS = 0.06
# Order: back-left, back-right, front-left, front-right as the camera sees them (image left is
# stage −y).  Their centroid is the origin and they lie in the plane z = 0, so
# `conventions.stage_frame_from_spheres` rebuilds exactly this world frame.
SPHERE_CENTERS_STAGE = np.array([
    [-0.30, -0.25, 0.0],
    [-0.30, 0.25, 0.0],
    [0.30, -0.25, 0.0],
    [0.30, 0.25, 0.0],
])
SPHERE_ALBEDO = 0.8  # matte white (diffuse hemispherical reflectance, paper §5 eq. 2's ρ)
FLOOR_Z = -SPHERE_RADIUS  # the spheres rest on the floor
FLOOR_HALF_SIZE = 20.0  # large enough that the camera never sees past it
DEFAULT_FLOOR_ALBEDO = 0.04  # black velvet (paper §5: "position the object and spheres on black
# velvet in a dark non-reflective environment")

CAMERA_DISTANCE = 1.6  # from the scene centre
CAMERA_ELEVATION_DEG = 30.0
CAMERA_TARGET_STAGE = np.array([0.0, 0.0, 0.0])
FRAME_MARGIN = 1.10  # the scene's extent fills 1/1.1 of the tighter image axis

AREA_LIGHT_SIZE = 0.10  # the paper's 10 cm × 10 cm hand-held light (§4)
DEFAULT_IRRADIANCE = 1.5  # at the scene centre, facing the light; sphere peak ≈ 0.8·1.5/π = 0.38

BASE_TOP_Z = FLOOR_Z + 0.025

# Bump when `scene_dict` changes in a way the constants below do not capture (invalidates caches).
SCENE_REVISION = 2


# --------------------------------------------------------------------------------------------
# Meshes generated with numpy
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MeshPart:
    """A triangle mesh of the object with its material.

    Attributes
    ----------
    name : str
    vertices : (V, 3) float — stage frame, metres.
    faces : (F, 3) int — counter-clockwise seen from outside (the face normal points out).
    normals : (V, 3) float or None — smooth shading normals (None: flat shading).
    bsdf : dict — a Mitsuba BSDF description.
    """

    name: str
    vertices: FloatArray
    faces: NDArray[np.int64]
    normals: FloatArray | None
    bsdf: dict[str, Any] = field(repr=False)


def face_normals(vertices: ArrayLike, faces: ArrayLike) -> FloatArray:
    """(F, 3) unnormalised face normals (v1 − v0) × (v2 − v0) (length = twice the area)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def vertex_normals(vertices: ArrayLike, faces: ArrayLike) -> FloatArray:
    """(V, 3) area-weighted average of the adjacent faces' normals, unit length."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    fn = face_normals(v, f)
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return cv.normalize(n)


def _grid_faces(rows: int, cols: int, wrap_cols: bool) -> NDArray[np.int64]:
    """Two triangles per cell of a rows × cols vertex grid (row-major), optionally wrapping."""
    faces = []
    ncols = cols if wrap_cols else cols - 1
    for r in range(rows - 1):
        for c in range(ncols):
            a = r * cols + c
            b = r * cols + (c + 1) % cols
            d = (r + 1) * cols + c
            e = (r + 1) * cols + (c + 1) % cols
            faces.append((a, b, e))
            faces.append((a, e, d))
    return np.asarray(faces, dtype=np.int64)


def _orient_outward(vertices: FloatArray, faces: NDArray, normals: FloatArray) -> NDArray:
    """Flip faces whose winding disagrees with the smooth normals (keeps the rule in one place)."""
    fn = face_normals(vertices, faces)
    agree = np.sum(fn * normals[faces].sum(axis=1), axis=1) >= 0
    out = faces.copy()
    out[~agree] = out[~agree][:, [0, 2, 1]]
    return out


def arch_mesh(center: ArrayLike, major: float, minor: float, overshoot_rad: float = 0.25,
              n_u: int = 48, n_v: int = 20) -> tuple[FloatArray, NDArray, FloatArray]:
    """A half torus standing upright in the plane x = center_x, spanning ±`major` along y.

    The tube's centre line is ``center + major·(0, cos u, sin u)`` for u ∈ [−o, π + o]; the
    overshoot `o` sinks both feet into whatever the arch stands on, so no end caps are needed.

    Returns
    -------
    vertices (V, 3), faces (F, 3), normals (V, 3) — stage frame, metres.
    """
    c = np.asarray(center, dtype=np.float64)
    u = np.linspace(-overshoot_rad, np.pi + overshoot_rad, n_u)
    v = np.linspace(0.0, 2 * np.pi, n_v, endpoint=False)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    radial = np.stack([np.zeros_like(uu), np.cos(uu), np.sin(uu)], axis=-1)
    normal = np.cos(vv)[..., None] * radial + np.sin(vv)[..., None] * np.array([1.0, 0.0, 0.0])
    points = c + major * radial + minor * normal
    verts = points.reshape(-1, 3)
    normals = normal.reshape(-1, 3)
    faces = _orient_outward(verts, _grid_faces(n_u, n_v, wrap_cols=True), normals)
    return verts, faces, normals


def blob_mesh(center: ArrayLike, radius: float, n_theta: int = 40, n_phi: int = 64,
              seed: int = 7) -> tuple[FloatArray, NDArray, FloatArray]:
    """A lumpy, flattened sphere (a teapot-like blob): r(θ, φ) = r₀ (1 + low-order bumps).

    The bumps are a fixed sum of a few spherical-harmonic-like terms (deterministic from `seed`),
    enough to give curved highlights and self-shadowing folds.

    Returns
    -------
    vertices (V, 3), faces (F, 3), normals (V, 3) — stage frame, metres; the lowest vertex is at
    ``center_z − radius·0.8`` (the blob is squashed to 0.8 in z).
    """
    rng = np.random.default_rng(seed)
    c = np.asarray(center, dtype=np.float64)
    theta = np.linspace(0.0, np.pi, n_theta)[1:-1]
    phi = np.linspace(0.0, 2 * np.pi, n_phi, endpoint=False)
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    bumps = np.zeros_like(tt)
    for m, amp in ((2, 0.10), (3, 0.08), (5, 0.04)):
        phase = rng.uniform(0, 2 * np.pi)
        bumps += amp * np.sin(tt) ** m * np.cos(m * pp + phase)
    r = radius * (1.0 + bumps + 0.06 * np.cos(3 * tt))
    ring = np.stack([r * np.sin(tt) * np.cos(pp), r * np.sin(tt) * np.sin(pp),
                     0.8 * r * np.cos(tt)], axis=-1).reshape(-1, 3)
    top = np.array([[0.0, 0.0, 0.8 * radius * 1.06]])
    bottom = np.array([[0.0, 0.0, -0.8 * radius * (1.0 - 0.06)]])
    verts = np.concatenate([ring, top, bottom]) + c
    faces = list(_grid_faces(len(theta), n_phi, wrap_cols=True))
    i_top = len(ring)
    i_bottom = len(ring) + 1
    last = (len(theta) - 1) * n_phi
    for k in range(n_phi):
        faces.append((i_top, (k + 1) % n_phi, k))
        faces.append((i_bottom, last + k, last + (k + 1) % n_phi))
    faces = np.asarray(faces, dtype=np.int64)
    # Outward winding from the centre, then smooth normals from the faces.
    fn = face_normals(verts, faces)
    out = np.sum(fn * (verts[faces].mean(axis=1) - c), axis=1) >= 0
    faces[~out] = faces[~out][:, [0, 2, 1]]
    return verts, faces, vertex_normals(verts, faces)


def box_mesh(lo: ArrayLike, hi: ArrayLike) -> tuple[FloatArray, NDArray]:
    """An axis-aligned box as 12 outward-wound triangles (flat shaded: no vertex normals)."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = []
    centre = corners.mean(axis=0)
    for a, b, c, d in quads:
        for tri in ((a, b, c), (a, c, d)):
            n = np.cross(corners[tri[1]] - corners[tri[0]], corners[tri[2]] - corners[tri[0]])
            if np.dot(n, corners[list(tri)].mean(axis=0) - centre) < 0:
                tri = (tri[0], tri[2], tri[1])
            faces.append(tri)
    return corners, np.asarray(faces, dtype=np.int64)


def _rgb(value: ArrayLike) -> dict[str, Any]:
    return {"type": "rgb", "value": [float(v) for v in np.broadcast_to(value, (3,))]}


GOLD_BALL_CENTER = np.array([-0.045, 0.0, BASE_TOP_Z + 0.025])
GOLD_BALL_RADIUS = 0.025


def object_shift(stage: StageSpec = DEFAULT_STAGE) -> FloatArray:
    """(3,) how far the object (and the gold ball) moves from its place in the default stage.

    The default stage's object stands on the floor z = −0.06 around the origin; a stage with
    other spheres has another floor (−R) and another origin (the spheres' centroid).
    """
    return stage.table_offset() - np.array([0.0, 0.0, FLOOR_Z])


@functools.lru_cache(maxsize=8)
def object_parts(stage: StageSpec = DEFAULT_STAGE) -> tuple[MeshPart, ...]:
    """The object in the middle of the stage (the paper's statuette, figure 2), as meshes.

    On a terracotta base: a blue arch at the back, seen face-on, over a gold ball (shadows cast
    and received under it); at the front right a green glossy L-shaped post whose arm reaches
    back over the base; at the front left a yellow glossy lumpy blob.  The gold ball is an
    analytic sphere (see `scene_dict`); everything else is here.  Moved by `object_shift`.
    """
    shift = object_shift(stage)
    if np.any(shift != 0):
        return tuple(MeshPart(p.name, p.vertices + shift, p.faces, p.normals, p.bsdf)
                     for p in object_parts(DEFAULT_STAGE))
    parts = []
    v, f = box_mesh([-0.10, -0.10, FLOOR_Z], [0.10, 0.10, BASE_TOP_Z])
    parts.append(MeshPart("base", v, f, None,
                          {"type": "diffuse", "reflectance": _rgb([0.62, 0.30, 0.16])}))
    v, f, n = arch_mesh([-0.045, 0.0, BASE_TOP_Z], major=0.065, minor=0.013)
    parts.append(MeshPart("arch", v, f, n,
                          {"type": "diffuse", "reflectance": _rgb([0.12, 0.24, 0.62])}))
    glossy_green = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.10,
                    "diffuse_reflectance": _rgb([0.12, 0.50, 0.18])}
    v, f = box_mesh([0.045, 0.045, BASE_TOP_Z - 0.005], [0.080, 0.080, 0.100])
    parts.append(MeshPart("post", v, f, None, glossy_green))
    v, f = box_mesh([-0.010, 0.045, 0.070], [0.045, 0.080, 0.100])
    parts.append(MeshPart("post_arm", v, f, None, glossy_green))
    v, f, n = blob_mesh([0.035, -0.045, BASE_TOP_Z + 0.8 * 0.03 * 0.94 - 0.002], radius=0.03)
    parts.append(MeshPart("blob", v, f, n,
                          {"type": "roughplastic", "distribution": "ggx", "alpha": 0.06,
                           "diffuse_reflectance": _rgb([0.75, 0.55, 0.08])}))
    return tuple(parts)


GOLD_BALL_BSDF = {"type": "roughconductor", "material": "Au", "distribution": "ggx",
                  "alpha": 0.12}


def gold_ball_center(stage: StageSpec = DEFAULT_STAGE) -> FloatArray:
    """(3,) the gold ball's centre, stage frame."""
    shift = object_shift(stage)
    return GOLD_BALL_CENTER + shift if np.any(shift != 0) else GOLD_BALL_CENTER


def sphere_centers_stage(stage: StageSpec = DEFAULT_STAGE) -> FloatArray:
    """(N, 3) the real spheres' centres, stage frame (`SPHERE_CENTERS_STAGE` by default)."""
    return SPHERE_CENTERS_STAGE if stage.is_default else stage.sphere_centers_stage()


def floor_z(stage: StageSpec = DEFAULT_STAGE) -> float:
    """The floor's height in the stage frame (−R: the spheres rest on it)."""
    return FLOOR_Z if stage.is_default else -float(stage.sphere_radius)


SPHERE_BSDFS = {
    # A polished black ball: a smooth dielectric coat (IOR 1.5, ~4 % at normal incidence) over
    # an almost black diffuse base.
    "black": {"type": "roughplastic", "distribution": "ggx", "alpha": GLOSSY_ALPHA,
              "int_ior": 1.5, "nonlinear": False},
    "chrome": {"type": "roughconductor", "material": "Cr", "distribution": "ggx",
               "alpha": GLOSSY_ALPHA},
}
BLACK_BASE_ALBEDO = 0.01


def sphere_bsdf(finish: str) -> dict[str, Any]:
    """The Mitsuba BSDF of a sphere of `finish` (`ffls.synth.stage.SPHERE_FINISHES`)."""
    if finish == "matte":
        return {"type": "diffuse", "reflectance": _rgb(SPHERE_ALBEDO)}
    bsdf = dict(SPHERE_BSDFS[finish])
    if finish == "black":
        bsdf["diffuse_reflectance"] = _rgb(BLACK_BASE_ALBEDO)
    return bsdf


# --------------------------------------------------------------------------------------------
# The camera
# --------------------------------------------------------------------------------------------


def _camera_at(elevation_deg: float, distance: float) -> FloatArray:
    e = np.radians(elevation_deg)
    return distance * np.array([np.cos(e), 0.0, np.sin(e)])


def camera_distance(stage: StageSpec = DEFAULT_STAGE) -> float:
    """Metres from the stage origin to the camera (`StageSpec.camera_distance`, or, when that is
    None, the distance at which `StageSpec.focal_mm` frames a 4:3 image with `FRAME_MARGIN`)."""
    if stage.camera_distance is not None:
        return float(stage.camera_distance)
    return _framing_distance(stage)


@functools.lru_cache(maxsize=8)
def _framing_distance(stage: StageSpec) -> float:
    from ffls.synth.stage import FRAMING_ASPECT

    want = stage.focal_mm / SENSOR_WIDTH_MM  # fx / W
    lo, hi = 0.15, 100.0
    for _ in range(80):  # bisection: the framing focal length grows with the distance
        mid = np.sqrt(lo * hi)
        ex, ey = _extent_at(stage, _camera_at(stage.camera_elevation_deg, mid))
        f = min(1.0 / (2 * ex * FRAME_MARGIN), 1.0 / FRAMING_ASPECT / (2 * ey * FRAME_MARGIN))
        lo, hi = (mid, hi) if f < want else (lo, mid)
    return float(np.sqrt(lo * hi))


def camera_position_stage(stage: StageSpec = DEFAULT_STAGE) -> FloatArray:
    """(3,) the camera's optical centre, stage frame: on +x, `CAMERA_ELEVATION_DEG` up (or the
    stage's elevation and `camera_distance`)."""
    if stage.is_default:
        e = np.radians(CAMERA_ELEVATION_DEG)
        return CAMERA_DISTANCE * np.array([np.cos(e), 0.0, np.sin(e)])
    return _camera_at(stage.camera_elevation_deg, camera_distance(stage))


def _rotation_at(c: FloatArray) -> FloatArray:
    forward = cv.normalize(CAMERA_TARGET_STAGE - c)
    right = cv.normalize(np.cross(forward, [0.0, 0.0, 1.0]))
    down = np.cross(forward, right)
    return np.stack([right, down, forward])


def camera_rotation(stage: StageSpec = DEFAULT_STAGE) -> FloatArray:
    """(3, 3) world→camera rotation: rows are the OpenCV camera axes (x right, y down,
    z forward) in stage coordinates, so that ``p_camera = R (p_stage − camera_position)``."""
    return _rotation_at(camera_position_stage(stage))


def stage_frame(stage: StageSpec = DEFAULT_STAGE) -> cv.StageFrame:
    """The true stage frame in camera coordinates (what ``lights.json`` ``stage`` should say)."""
    rot = camera_rotation(stage)
    return cv.StageFrame(origin_camera=-rot @ camera_position_stage(stage), axes_camera=rot.T)


def fibonacci_sphere(n: int) -> FloatArray:
    """(n, 3) nearly uniform unit vectors over the whole sphere (spherical Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = i * np.pi * (3 - np.sqrt(5))
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=-1)


def _extent_at(stage: StageSpec, camera: FloatArray) -> tuple[float, float]:
    rot = _rotation_at(camera)
    radius = SPHERE_RADIUS if stage.is_default else stage.sphere_radius
    pts = [c + radius * fibonacci_sphere(2000) for c in sphere_centers_stage(stage)]
    pts += [c + d.radius * fibonacci_sphere(500)
            for c, d in zip(stage.decoy_centers_stage(), stage.decoys, strict=True)]
    pts += [p.vertices for p in object_parts(stage)]
    cam = (np.concatenate(pts) - camera) @ rot.T
    xy = cam[:, :2] / cam[:, 2:3]
    return float(np.abs(xy[:, 0]).max()), float(np.abs(xy[:, 1]).max())


@functools.lru_cache(maxsize=8)
def _scene_extent_normalized(stage: StageSpec = DEFAULT_STAGE) -> tuple[float, float]:
    """Largest |x/z| and |y/z| of the spheres, decoys and the object in the camera's view."""
    if stage.is_default:
        frame = stage_frame()
        pts = [c + SPHERE_RADIUS * fibonacci_sphere(2000) for c in SPHERE_CENTERS_STAGE]
        pts += [p.vertices for p in object_parts()]
        cam = frame.points_to_camera(np.concatenate(pts))
        xy = cam[:, :2] / cam[:, 2:3]
        return float(np.abs(xy[:, 0]).max()), float(np.abs(xy[:, 1]).max())
    return _extent_at(stage, camera_position_stage(stage))


def focal_length_px(width: int, height: int, stage: StageSpec = DEFAULT_STAGE) -> float:
    """fx = fy in pixels: W · f / 36 mm for a stage with a focal length, else such that spheres
    and object fill the frame with `FRAME_MARGIN`."""
    if stage.focal_mm is not None:
        return float(width * stage.focal_mm / SENSOR_WIDTH_MM)
    ex, ey = _scene_extent_normalized(stage)
    return min(width / (2 * ex * FRAME_MARGIN), height / (2 * ey * FRAME_MARGIN))


def focal_mm_equivalent(width: int, height: int, stage: StageSpec = DEFAULT_STAGE) -> float:
    """The 35-mm equivalent focal length of the camera (36 mm across the image's width)."""
    return float(focal_length_px(width, height, stage) * SENSOR_WIDTH_MM / width)


def intrinsics(width: int, height: int, stage: StageSpec = DEFAULT_STAGE) -> FloatArray:
    """(3, 3) OpenCV K for an image of `width` × `height`: square pixels, principal point at the
    image centre in the pixel-centre convention, cx = (W − 1)/2, cy = (H − 1)/2."""
    f = focal_length_px(width, height, stage)
    return cv.intrinsic_matrix(f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def sphere_centers_camera(stage: StageSpec = DEFAULT_STAGE) -> FloatArray:
    """(N, 3) true sphere centres, camera frame (same order as `sphere_centers_stage`)."""
    return stage_frame(stage).points_to_camera(sphere_centers_stage(stage))


def sensor_to_world(stage: StageSpec = DEFAULT_STAGE) -> FloatArray:
    """(4, 4) Mitsuba's sensor ``to_world``.

    Mitsuba's camera-local frame looks along +z with +x to the image's *left* and +y up
    (``Transform4f.look_at``), while OpenCV's x is right and y down; so the local axes in world
    coordinates are (−right, −down, forward).
    """
    rot = camera_rotation(stage)
    m = np.eye(4)
    m[:3, 0] = -rot[0]
    m[:3, 1] = -rot[1]
    m[:3, 2] = rot[2]
    m[:3, 3] = camera_position_stage(stage)
    return m


def sensor_fov_deg(width: int, height: int, stage: StageSpec = DEFAULT_STAGE) -> float:
    """Mitsuba's horizontal field of view (``fov_axis = "x"``) matching `intrinsics`.

    Mitsuba spans the film's full width, W pixels of unit size from continuous coordinate 0 to
    W, with pixel i's centre at i + ½; OpenCV puts that centre at i.  Both put the optical axis
    at the film's middle (continuous W/2 = OpenCV (W − 1)/2), hence tan(fov/2) = (W/2)/fx.
    """
    return float(np.degrees(2 * np.arctan(width / (2 * focal_length_px(width, height, stage)))))


# --------------------------------------------------------------------------------------------
# Lights
# --------------------------------------------------------------------------------------------

LIGHT_TYPES = ("directional", "point", "area")


def orthonormal_basis(z_axis: ArrayLike) -> FloatArray:
    """(3, 3) columns (x, y, z) of a right-handed frame whose z is `z_axis` (unit)."""
    z = cv.normalize(z_axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = cv.normalize(np.cross(helper, z))
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def square_irradiance_factor(side: float, distance: float) -> float:
    """E / L on the axis of a uniformly emitting square facing the point.

    For a square of side a = 2h at distance d, parallel to the receiving surface, the
    point-to-rectangle form factor (Howell's catalogue, configuration A-2, four quarter
    rectangles with X = Y = h/d) gives E = π L F = 4 L · X/√(1+X²) · atan(X/√(1+X²)).
    For d ≫ a this tends to L a²/d² (the point-light limit).
    """
    x = (side / 2.0) / distance
    s = x / np.sqrt(1.0 + x * x)
    return float(4.0 * s * np.arctan(s))


@dataclass(frozen=True)
class Light:
    """One photo's light, all in the stage frame.

    Attributes
    ----------
    kind : str — ``directional``, ``point`` or ``area``.
    direction : (3,) float — unit vector from the scene centre towards the light.
    distance : float or None — centre of the light from the scene centre (None: directional).
    irradiance : float — at the scene centre, on a surface facing the light (W/m² in the
        renderer's units; the same on all three RGB channels).
    """

    kind: str
    direction: FloatArray
    distance: float | None
    irradiance: float

    @property
    def position(self) -> FloatArray | None:
        """(3,) stage frame, or None for a directional light."""
        return None if self.distance is None else self.direction * self.distance

    @property
    def intensity(self) -> float | None:
        """Point light radiant intensity I = E d² (inverse-square law); None otherwise."""
        return self.irradiance * self.distance**2 if self.kind == "point" else None

    @property
    def radiance(self) -> float | None:
        """Area light radiance L = E / `square_irradiance_factor`; None otherwise."""
        if self.kind != "area":
            return None
        return self.irradiance / square_irradiance_factor(AREA_LIGHT_SIZE, self.distance)

    def to_world(self) -> FloatArray | None:
        """(4, 4) the emitter's (directional) or shape's (area) Mitsuba ``to_world``.

        A directional emitter's local +z is where light *travels* (−direction).  The area
        light is Mitsuba's ``rectangle`` ([−1, 1]² in local xy, emitting along local +z),
        scaled to `AREA_LIGHT_SIZE` and turned to face the scene centre.
        """
        m = np.eye(4)
        if self.kind == "directional":
            m[:3, :3] = orthonormal_basis(-self.direction)
        elif self.kind == "area":
            basis = orthonormal_basis(-self.direction)
            m[:3, :3] = basis * np.array([AREA_LIGHT_SIZE / 2, AREA_LIGHT_SIZE / 2, 1.0])
            m[:3, 3] = self.position
        else:
            return None
        return m


def lamp_irradiance(kind: str, irradiance: float, distance: float | None,
                    reference: float) -> float:
    """Irradiance at the scene centre of a lamp of fixed output held at `distance`.

    The lamp gives `irradiance` at the `reference` distance.  Point and directional lights
    (a directional light stands for a far lamp whose distance still varies) fall off by the
    inverse-square law; the square area light keeps its radiance, so E scales with
    `square_irradiance_factor`.  Without a distance (a directional layout with none) E is
    unchanged.
    """
    if distance is None:
        return float(irradiance)
    if kind == "area":
        return float(irradiance * square_irradiance_factor(AREA_LIGHT_SIZE, distance)
                     / square_irradiance_factor(AREA_LIGHT_SIZE, reference))
    return float(irradiance * (reference / distance) ** 2)


def make_light(kind: str, direction: ArrayLike, distance: float | None,
               irradiance: float) -> Light:
    """Validate and build a `Light` (directional lights drop the distance)."""
    if kind not in LIGHT_TYPES:
        raise ValueError(f"unknown light type {kind!r} (choose from {', '.join(LIGHT_TYPES)})")
    d = cv.normalize(np.asarray(direction, dtype=np.float64))
    if kind == "directional":
        distance = None
    elif distance is None or not distance > 0:
        raise ValueError(f"a {kind} light needs a positive distance")
    return Light(kind, d, None if distance is None else float(distance), float(irradiance))


# --------------------------------------------------------------------------------------------
# The Mitsuba scene (needs a variant to be set)
# --------------------------------------------------------------------------------------------


def _transform(mi: Any, matrix: ArrayLike) -> Any:
    return mi.ScalarTransform4f(np.asarray(matrix, dtype=np.float64).tolist())


def _mitsuba_mesh(mi: Any, part: MeshPart, emitter: dict[str, Any] | None = None) -> Any:
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(part.bsdf)
    if emitter is not None:
        props["emitter"] = mi.load_dict(emitter)
    mesh = mi.Mesh(part.name, len(part.vertices), len(part.faces), props=props,
                   has_vertex_normals=part.normals is not None)
    params = mi.traverse(mesh)

    def put(key: str, values: NDArray) -> None:
        params[key] = type(params[key])(np.ascontiguousarray(values).ravel())

    put("vertex_positions", part.vertices.astype(np.float32))
    put("faces", part.faces.astype(np.uint32))
    if part.normals is not None:
        put("vertex_normals", part.normals.astype(np.float32))
    params.update()
    return mesh


def light_emitter_dict(mi: Any, light: Light) -> dict[str, Any]:
    """The scene entry for `light` (an emitter, or a shape carrying an area emitter)."""
    if light.kind == "directional":
        return {"type": "directional", "to_world": _transform(mi, light.to_world()),
                "irradiance": _rgb(light.irradiance)}
    if light.kind == "point":
        return {"type": "point", "position": [float(v) for v in light.position],
                "intensity": _rgb(light.intensity)}
    # A black, non-reflecting lamp: only its front face emits.
    return {"type": "rectangle", "to_world": _transform(mi, light.to_world()),
            "bsdf": {"type": "diffuse", "reflectance": _rgb(0.0)},
            "emitter": {"type": "area", "radiance": _rgb(light.radiance)}}


def update_light(mi: Any, params: Any, light: Light) -> None:
    """Move the scene's light (key ``light``) to `light` through ``mi.traverse`` parameters.

    Updating in place keeps the loaded scene (and, in the LLVM variant, its compiled kernels).
    """
    if light.kind == "directional":
        params["light.to_world"] = mi.AffineTransform4f(_transform(mi, light.to_world()))
        params["light.irradiance.value"] = mi.Color3f(light.irradiance)
    elif light.kind == "point":
        params["light.position"] = mi.Point3f(*[float(v) for v in light.position])
        params["light.intensity.value"] = mi.Color3f(light.intensity)
    else:
        params["light.to_world"] = mi.AffineTransform4f(_transform(mi, light.to_world()))
        params["light.emitter.radiance.value"] = mi.Color3f(light.radiance)
    params.update()


def sensor_dict(mi: Any, width: int, height: int) -> dict[str, Any]:
    """The virtual camera (`intrinsics`, `sensor_to_world`) with a box-filtered float film."""
    return {
        "type": "perspective",
        "fov_axis": "x",
        "fov": sensor_fov_deg(width, height),
        "near_clip": 0.05,
        "far_clip": 100.0,
        "to_world": _transform(mi, sensor_to_world()),
        "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                 "rfilter": {"type": "box"}, "pixel_format": "rgb",
                 "component_format": "float32"},
        "sampler": {"type": "independent"},
    }


def floor_dict(mi: Any, albedo: float) -> dict[str, Any]:
    """The floor (or table) under the stage: a diffuse square of `FLOOR_HALF_SIZE` at `FLOOR_Z`."""
    floor = np.eye(4)
    floor[:3, :3] *= FLOOR_HALF_SIZE
    floor[2, 3] = FLOOR_Z
    return {"type": "rectangle", "to_world": _transform(mi, floor),
            "bsdf": {"type": "diffuse", "reflectance": _rgb(albedo)}}


def object_entries(mi: Any, emitter: dict[str, Any] | None = None) -> dict[str, Any]:
    """The object's scene entries (the gold ball and every `object_parts` mesh).

    With `emitter` (an area emitter description) every part emits it and reflects nothing:
    rendered with path depth 1, each pixel is then the object's coverage (its silhouette).
    """
    ball_bsdf = GOLD_BALL_BSDF if emitter is None else {"type": "diffuse",
                                                        "reflectance": _rgb(0.0)}
    d: dict[str, Any] = {"gold_ball": {"type": "sphere", "center": GOLD_BALL_CENTER.tolist(),
                                       "radius": GOLD_BALL_RADIUS, "bsdf": ball_bsdf}}
    if emitter is not None:
        d["gold_ball"]["emitter"] = emitter
    for part in object_parts():
        if emitter is not None:
            part = MeshPart(part.name, part.vertices, part.faces, part.normals,
                            {"type": "diffuse", "reflectance": _rgb(0.0)})
        d[part.name] = _mitsuba_mesh(mi, part, emitter)
    return d


def sphere_entries() -> dict[str, Any]:
    """The four matte white spheres' scene entries."""
    white = {"type": "diffuse", "reflectance": _rgb(SPHERE_ALBEDO)}
    return {f"white_sphere_{k}": {"type": "sphere", "center": c.tolist(),
                                  "radius": SPHERE_RADIUS, "bsdf": white}
            for k, c in enumerate(SPHERE_CENTERS_STAGE)}


def scene_dict(mi: Any, width: int, height: int, light_entry: dict[str, Any],
               floor_albedo: float = DEFAULT_FLOOR_ALBEDO, max_depth: int = 6,
               stage: StageSpec = DEFAULT_STAGE, ambient: bool = True,
               with_object: bool = True) -> dict[str, Any]:
    """The Mitsuba scene: camera, floor, the spheres, the object, decoys and one light.

    Parameters
    ----------
    mi : the ``mitsuba`` module with a variant set.
    width, height : int — image size in pixels.
    light_entry : dict — from `light_emitter_dict`, or an ``envmap`` emitter.
    floor_albedo : float — diffuse reflectance of the floor.
    max_depth : int — path length (2 = direct light only).
    stage : StageSpec — camera, spheres, decoys and ambient radiance.
    ambient : bool — include the stage's ambient emitter (Mitsuba ``constant``), if any.
    with_object : bool — False leaves the object out (the surface-only capture of
        ``ffls synth --no-object``, for compositing).

    The film uses a box reconstruction filter: each pixel averages exactly its own square (no
    overlap between pixels, which also keeps multithreaded renders bitwise deterministic).
    """
    floor = np.eye(4)
    floor[:3, :3] *= FLOOR_HALF_SIZE
    floor[2, 3] = floor_z(stage)
    d: dict[str, Any] = {
        "type": "scene",
        # Russian roulette from depth 2: paths that hit the black floor (throughput 0.04) stop
        # early, unbiased; measured 1.8× faster than Mitsuba's default rr_depth 5 here.
        "integrator": {"type": "path", "max_depth": int(max_depth), "rr_depth": 2,
                       "hide_emitters": True},
        "sensor": {
            "type": "perspective",
            "fov_axis": "x",
            "fov": sensor_fov_deg(width, height, stage),
            "near_clip": 0.05,
            "far_clip": 100.0,
            "to_world": _transform(mi, sensor_to_world(stage)),
            "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                     "rfilter": {"type": "box"}, "pixel_format": "rgb",
                     "component_format": "float32"},
            "sampler": {"type": "independent"},
        },
        "floor": {"type": "rectangle", "to_world": _transform(mi, floor),
                  "bsdf": {"type": "diffuse", "reflectance": _rgb(floor_albedo)}},
    }
    if with_object:
        d["gold_ball"] = {"type": "sphere", "center": gold_ball_center(stage).tolist(),
                          "radius": GOLD_BALL_RADIUS, "bsdf": GOLD_BALL_BSDF}
    d["light"] = light_entry
    radius = SPHERE_RADIUS if stage.is_default else stage.sphere_radius
    for k, (c, finish) in enumerate(zip(sphere_centers_stage(stage), stage.finishes,
                                        strict=True)):
        # Keys stay "white_sphere_k" for matte spheres (the default stage's scene is unchanged).
        key = f"white_sphere_{k}" if finish == "matte" else f"{finish}_sphere_{k}"
        d[key] = {"type": "sphere", "center": c.tolist(), "radius": radius,
                  "bsdf": sphere_bsdf(finish)}
    for k, (c, decoy) in enumerate(zip(stage.decoy_centers_stage(), stage.decoys, strict=True)):
        d[f"decoy_{k}"] = {"type": "sphere", "center": c.tolist(), "radius": decoy.radius,
                           "bsdf": {"type": "diffuse", "reflectance": _rgb(decoy.color)}}
    if ambient and stage.ambient > 0:
        d["ambient"] = ambient_emitter_dict(stage)
    for part in object_parts(stage) if with_object else ():
        d[part.name] = _mitsuba_mesh(mi, part)
    return d


def ambient_emitter_dict(stage: StageSpec) -> dict[str, Any]:
    """The stage's room light: a Mitsuba ``constant`` emitter of radiance ``stage.ambient``."""
    return {"type": "constant", "radiance": _rgb(stage.ambient)}


@functools.lru_cache(maxsize=8)
def scene_fingerprint(stage: StageSpec = DEFAULT_STAGE) -> str:
    """A short hash of everything fixed about the scene (geometry, materials, camera).

    Cached renders record it, so that any change to the stage invalidates them (the default
    stage's hash is the one of the fixed stage before `StageSpec` existed).
    """
    import hashlib
    import json

    h = hashlib.sha256()
    constants = [SCENE_REVISION, SPHERE_RADIUS, SPHERE_ALBEDO, FLOOR_Z, FLOOR_HALF_SIZE,
                 CAMERA_DISTANCE, CAMERA_ELEVATION_DEG, FRAME_MARGIN, AREA_LIGHT_SIZE,
                 GOLD_BALL_RADIUS]
    h.update(json.dumps(constants).encode())
    for arr in (SPHERE_CENTERS_STAGE, CAMERA_TARGET_STAGE, GOLD_BALL_CENTER):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    h.update(json.dumps(GOLD_BALL_BSDF, sort_keys=True).encode())
    for part in object_parts():
        h.update(part.name.encode())
        h.update(np.ascontiguousarray(part.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(part.faces, dtype=np.int64).tobytes())
        if part.normals is not None:
            h.update(np.ascontiguousarray(part.normals, dtype=np.float64).tobytes())
        h.update(json.dumps(part.bsdf, sort_keys=True).encode())
    if not stage.is_default:
        h.update(json.dumps({"stage": stage.to_dict(), "glossy": SPHERE_BSDFS,
                             "black_base": BLACK_BASE_ALBEDO}, sort_keys=True).encode())
    return h.hexdigest()[:16]
