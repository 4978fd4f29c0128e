"""An exact analytic virtual light stage for the tests of spheres and lights.

Lambertian spheres on a floor seen through a pinhole (optionally with lens distortion), lit by a
directional light, a point light or a small square area light, rendered with supersampled box
pixel footprints (`ss`² rays per pixel over the spheres), hard shadows between all spheres
(including a grey "object" sphere), and, unless ``bounce`` is off, the floor bounce (uniform floor
radiance, the (1 − N·up)/2 view factor) and, with ``sphere_bounce``, the light the spheres throw
on each other (first order, `_sphere_bounce`).  Everything is known exactly: the truth to test
against.

This is a test fixture, not library code; `ffls.synth` (Mitsuba) is the full virtual stage.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ffls.conventions import StageFrame, intrinsic_matrix, pixels_to_rays, rays_to_pixels
from ffls.display import linear_to_srgb
from ffls.imaging.codec import write_exr, write_png


@dataclass
class Scene:
    width: int = 160
    height: int = 120
    f: float = 700.0
    distortion: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    elevation_deg: float = 35.0
    distance: float = 1.2
    radius: float = 0.025
    spread: float = 0.085  # sphere centres at (±spread, ±spread, 0) in the stage frame
    albedo: float = 0.8
    floor_albedo: float = 0.0
    # False: direct lighting only, as a renderer without interreflections — the floor is lit
    # and seen, but sends nothing to the spheres, nor do the spheres to each other.
    bounce: bool = True
    # Extra occluders (stage frame centre, radius, albedo): "objects" casting shadows, or decoys
    # (round parts of an object); the albedo is a number (grey) or an RGB triple (colour).
    occluders: list = field(default_factory=list)
    # Glossy spheres: a normalised Phong lobe ks (n + 2)/(2π) cosⁿ(R·V) on top of the diffuse
    # albedo (Lafortune & Willems 1994), on the white spheres listed in `glossy` (all four
    # when empty and specular > 0).
    specular: float = 0.0
    shininess: float = 400.0
    glossy: tuple = ()
    # The glossy spheres' diffuse albedo (None: `albedo`); RTI's black glossy spheres: ~0.05.
    glossy_albedo: float | None = None
    # With `bounce`: the light the spheres throw on each other (False: the floor's alone; the
    # fits model it only within `ffls.lights.bounce.NEIGHBOUR_REACH` radii).
    sphere_bounce: bool = False

    @property
    def K(self) -> np.ndarray:
        return intrinsic_matrix(self.f, self.f, (self.width - 1) / 2, (self.height - 1) / 2)

    @property
    def stage(self) -> StageFrame:
        e = np.radians(self.elevation_deg)
        cam = np.array([self.distance * np.cos(e), 0.0, self.distance * np.sin(e)])
        rcs = np.array([[0.0, 1.0, 0.0], [np.sin(e), 0.0, -np.cos(e)],
                        [-np.cos(e), 0.0, -np.sin(e)]])
        origin_camera = rcs @ (np.zeros(3) - cam)
        return StageFrame(origin_camera, rcs.T)

    @property
    def centers_stage(self) -> np.ndarray:
        s = self.spread
        return np.array([[s, -s, 0.0], [s, s, 0.0], [-s, -s, 0.0], [-s, s, 0.0]])

    @property
    def centers_camera(self) -> np.ndarray:
        return self.stage.points_to_camera(self.centers_stage)

    def circles(self) -> list[list[float]]:
        """Approximate image circles (u, v, r_px) of the white spheres."""
        out = []
        for c in self.centers_camera:
            u, v = rays_to_pixels(c[None], self.K, self.distortion)[0]
            r = self.f * self.radius / np.sqrt(c @ c - self.radius**2)
            out.append([float(u), float(v), float(r)])
        return out

    def manifest(self, glob: str = "images/*.exr", response: str = "linear",
                 hints: bool = False) -> str:
        K = self.K
        text = (
            f"[camera]\nfx = {float(K[0, 0])!r}\nfy = {float(K[1, 1])!r}\n"
            f"cx = {float(K[0, 2])!r}\ncy = {float(K[1, 2])!r}\n"
            f"distortion = {list(map(float, self.distortion))!r}\nresponse = \"{response}\"\n"
            f"width = {self.width}\nheight = {self.height}\n"
            f"[spheres]\nradius = {float(self.radius)!r}\nalbedo = {float(self.albedo)!r}\n"
        )
        if hints:
            text += f"circles = {[[round(v, 1) for v in c] for c in self.circles()]!r}\n"
        return text + f"[images]\nglob = \"{glob}\"\n"


def _hit_spheres(origins, dirs, centers, radii):
    """Nearest hit t (inf if none) and index over spheres for rays o + t d (d unit)."""
    best_t = np.full(len(dirs), np.inf)
    best_i = np.full(len(dirs), -1)
    for i, (c, r) in enumerate(zip(centers, radii, strict=True)):
        oc = origins - c
        b = np.einsum("ij,ij->i", oc, dirs)
        disc = b * b - (np.einsum("ij,ij->i", oc, oc) - r * r)
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t = -b - sq
        t = np.where(t > 1e-9, t, -b + sq)
        t = np.where(ok & (t > 1e-9), t, np.inf)
        closer = t < best_t
        best_t = np.where(closer, t, best_t)
        best_i = np.where(closer, i, best_i)
    return best_t, best_i


def light_samples(light: dict) -> tuple[np.ndarray, np.ndarray, bool]:
    """Stage-frame sample positions (or directions) and weights of a light."""
    if light["type"] == "directional":
        return np.asarray(light["direction"], float)[None], np.array([light["irradiance"]]), True
    pos = np.asarray(light["position"], float)
    if light["type"] == "point":
        return pos[None], np.array([light["intensity"]]), False
    # Square area light of side `size`, facing the origin, Lambertian emitter: n² point samples
    # with the emitter cosine folded into each sample's intensity along the way (done later).
    n = light.get("samples", 4)
    size = light["size"]
    normal = -pos / np.linalg.norm(pos)
    e1 = np.cross(normal, [0.0, 0.0, 1.0])
    if np.linalg.norm(e1) < 1e-9:
        e1 = np.array([1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    g = ((np.arange(n) + 0.5) / n - 0.5) * size
    pts = np.array([pos + a * e1 + b * e2 for a in g for b in g])
    return pts, np.full(len(pts), light["intensity"] / len(pts)), False


def render(scene: Scene, light: dict, ss: int = 6, ambient: float = 0.0) -> np.ndarray:
    """Linear (H, W, 3) float32 radiance of the scene under `light` (stage-frame dict).

    ``light["shadow_casters"]``: optional (centre_stage, radius) spheres that cast shadows but
    are invisible to the camera (to shadow chosen spheres in chosen photos)."""
    st = scene.stage
    centers = list(scene.centers_stage)
    radii = [scene.radius] * len(centers)
    albedos = [np.full(3, scene.albedo)] * len(centers)
    if scene.specular > 0 and scene.glossy_albedo is not None:
        albedos = [np.full(3, scene.glossy_albedo) if k in (scene.glossy or (0, 1, 2, 3))
                   else a for k, a in enumerate(albedos)]
    for c, r, a in scene.occluders:
        centers.append(np.asarray(c, float))
        radii.append(r)
        albedos.append(np.broadcast_to(np.asarray(a, float), (3,)))
    centers = np.array(centers)
    albedos = np.array(albedos)
    floor_z = -scene.radius
    K = scene.K
    H, W = scene.height, scene.width
    # Supersample only where a sphere can be seen; one ray per pixel elsewhere.
    fine = np.zeros((H, W), bool)
    for c, r in zip(centers, radii, strict=True):
        cc = st.points_to_camera(c[None])[0]
        u, v = rays_to_pixels(cc[None], K, scene.distortion)[0]
        rp = scene.f * r / np.sqrt(cc @ cc - r * r) * 1.3 + 3
        j0, j1 = int(max(0, v - rp)), int(min(H, v + rp + 1))
        i0, i1 = int(max(0, u - rp)), int(min(W, u + rp + 1))
        fine[j0:j1, i0:i1] = True
    jj, ii = np.mgrid[0:H, 0:W]
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    ou, ov = np.meshgrid(offs, offs)
    img = np.zeros((H, W, 3))
    for mask, du, dv in ((fine, ou.ravel(), ov.ravel()), (~fine, np.zeros(1), np.zeros(1))):
        pu = (ii[mask][:, None] + du[None]).ravel()
        pv = (jj[mask][:, None] + dv[None]).ravel()
        rays_cam = pixels_to_rays(np.stack([pu, pv], -1), K, scene.distortion)
        dirs = st.directions_to_stage(rays_cam)
        origins = np.broadcast_to(st.camera_center_stage, dirs.shape)
        rad = _shade(origins, dirs, centers, radii, albedos, floor_z, light, scene, ambient,
                     light.get("shadow_casters", ()))
        img[mask] = rad.reshape(-1, len(du), 3).mean(axis=1)
    return img.astype(np.float32)


def _shade(origins, dirs, centers, radii, albedos, floor_z, light, scene, ambient, casters=()):
    t_s, idx = _hit_spheres(origins, dirs, centers, radii)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_f = np.where(dirs[:, 2] < 0, (floor_z - origins[:, 2]) / dirs[:, 2], np.inf)
    on_sphere = t_s < t_f
    on_floor = ~on_sphere & np.isfinite(t_f)
    t = np.where(on_sphere, t_s, t_f)
    P = origins + np.where(np.isfinite(t), t, 0.0)[:, None] * dirs
    N = np.zeros_like(P)
    N[:, 2] = 1.0
    sel = np.nonzero(on_sphere)[0]
    N[sel] = (P[sel] - centers[idx[sel]]) / np.array(radii)[idx[sel], None]
    rho = np.where(on_sphere[:, None], albedos[np.maximum(idx, 0)], scene.floor_albedo)  # (N, 3)
    ks = np.zeros(len(P))
    if scene.specular > 0:
        shiny = scene.glossy or (0, 1, 2, 3)
        ks = np.where(on_sphere & np.isin(idx, shiny), scene.specular, 0.0)
    pts, weights, distant = light_samples(light)
    irr = np.zeros(len(P))
    spec = np.zeros(len(P))
    for q, wgt in zip(pts, weights, strict=True):
        if distant:
            L = np.broadcast_to(q / np.linalg.norm(q), P.shape)
            falloff = np.full(len(P), wgt)
            dist = np.full(len(P), np.inf)
        else:
            v = q - P
            dist = np.linalg.norm(v, axis=1)
            L = v / dist[:, None]
            falloff = wgt / dist**2
            if light["type"] == "area":
                normal = -np.asarray(light["position"], float)
                normal /= np.linalg.norm(normal)
                falloff = falloff * np.maximum(0.0, -(L @ normal))
        cos = np.maximum(0.0, np.einsum("ij,ij->i", N, L))
        lit = cos > 0
        occ_c = np.array(list(centers) + [np.asarray(c, float) for c, _ in casters])
        occ_r = list(radii) + [r for _, r in casters]
        shadow_t, _ = _hit_spheres(P[lit] + 1e-7 * N[lit], L[lit], occ_c, occ_r)
        vis = np.ones(len(P))
        vis[lit] = (shadow_t >= dist[lit]).astype(float)
        irr += falloff * cos * vis
        if np.any(ks > 0):
            R = 2.0 * np.einsum("ij,ij->i", N, L)[:, None] * N - L
            rv = np.maximum(0.0, -np.einsum("ij,ij->i", R, dirs))
            n = scene.shininess
            spec += ks * (n + 2) / (2 * np.pi) * rv**n * falloff * cos * vis
    rad = rho / np.pi * irr[:, None] + spec[:, None]
    if scene.floor_albedo > 0 and scene.bounce:
        # Uniform floor radiance (no shadows) seen by the lower part of each sphere.
        centre_irr = 0.0
        for q, wgt in zip(pts, weights, strict=True):
            if distant:
                centre_irr += wgt * max(0.0, q[2] / np.linalg.norm(q))
            else:
                v = q - np.array([0.0, 0.0, floor_z])
                centre_irr += wgt * max(0.0, v[2] / np.linalg.norm(v)) / (v @ v)
        floor_radiance = scene.floor_albedo / np.pi * centre_irr
        bounce = np.pi * floor_radiance * (1.0 - N[:, 2]) / 2.0
        rad = rad + np.where(on_sphere[:, None], rho / np.pi * bounce[:, None], 0.0)
    if scene.bounce and scene.sphere_bounce:
        # The light the spheres throw on each other (first order).
        for i in np.unique(idx[sel]):
            on_i = sel[idx[sel] == i]
            rad[on_i] += albedos[i] / np.pi * _sphere_bounce(N[on_i], i, centers, radii,
                                                             albedos, light)
    rad = rad + ambient
    return np.where((on_sphere | on_floor)[:, None], rad, ambient)


def _sphere_bounce(normals, i, centers, radii, albedos, light, n_theta=24, n_phi=48, n_q=16):
    """(n, 3) irradiance the other spheres, lit directly by `light` (their own shadows left
    out), give points of sphere `i` with these unit normals (stage frame).

    Tabulated over a latitude–longitude grid of sphere i's normals and interpolated; each
    table node integrates the other spheres' radiance ρ/π E(Q) over a latitude–longitude grid
    of their surfaces with the form-factor kernel cos θ_P cos θ_Q / r² (no visibility test
    beyond the cosines: two spheres apart see each other whole).  A quadrature of its own, not
    `ffls.lights.bounce`'s, so that the tests compare two computations of the same physics.
    """
    th = (np.arange(n_theta) + 0.5) * np.pi / n_theta
    ph = np.arange(n_phi) * 2 * np.pi / n_phi
    T, Ph = np.meshgrid(th, ph, indexing="ij")
    Ng = np.stack([np.sin(T) * np.cos(Ph), np.sin(T) * np.sin(Ph), np.cos(T)], -1).reshape(-1, 3)
    Pg = centers[i] + radii[i] * Ng
    qt = (np.arange(n_q) + 0.5) * np.pi / n_q
    qp = (np.arange(2 * n_q) + 0.5) * np.pi / n_q
    QT, QP = np.meshgrid(qt, qp, indexing="ij")
    Nq = np.stack([np.sin(QT) * np.cos(QP), np.sin(QT) * np.sin(QP), np.cos(QT)],
                  -1).reshape(-1, 3)
    dA_unit = (np.sin(QT) * (np.pi / n_q) ** 2).ravel()
    pts, weights, distant = light_samples(light)
    table = np.zeros((len(Pg), 3))
    for j, (c, r) in enumerate(zip(centers, radii, strict=True)):
        if j == i or np.linalg.norm(c - centers[i]) > 30 * r:
            continue
        Q = c + r * Nq
        direct = np.zeros(len(Q))
        for q, wgt in zip(pts, weights, strict=True):
            if distant:
                direct += wgt * np.maximum(0.0, Nq @ (q / np.linalg.norm(q)))
            else:
                v = q - Q
                dist = np.linalg.norm(v, axis=1)
                fall = wgt / dist**2
                if light["type"] == "area":
                    normal = -np.asarray(light["position"], float)
                    normal /= np.linalg.norm(normal)
                    fall = fall * np.maximum(0.0, -(v / dist[:, None]) @ normal)
                direct += fall * np.maximum(0.0, np.einsum("ij,ij->i", Nq, v) / dist)
        radiance = direct / np.pi                                   # per unit albedo
        # v = Q − P through (G, 3) × (3, Q) products: |v|², N_P·v and −N_Q·v.
        d2 = (Pg * Pg).sum(1)[:, None] - 2.0 * Pg @ Q.T + (Q * Q).sum(1)[None]
        cos_p = np.maximum(0.0, Ng @ Q.T - (Ng * Pg).sum(1)[:, None])
        cos_q = np.maximum(0.0, Pg @ Nq.T - (Nq * Q).sum(1)[None])
        e = (cos_p * cos_q / (d2 * d2)) @ (radiance * dA_unit * r * r)  # (G,)
        table += e[:, None] * albedos[j][None]
    table = table.reshape(n_theta, n_phi, 3)
    # Bilinear lookup in (θ, φ), periodic in φ.
    n = np.asarray(normals, float)
    t = np.arccos(np.clip(n[:, 2], -1, 1)) / (np.pi / n_theta) - 0.5
    f = (np.arctan2(n[:, 1], n[:, 0]) % (2 * np.pi)) / (2 * np.pi / n_phi)
    t0 = np.clip(np.floor(t).astype(int), 0, n_theta - 2)
    at = np.clip(t - t0, 0.0, 1.0)[:, None]
    f0 = np.floor(f).astype(int) % n_phi
    af = (f - np.floor(f))[:, None]
    f1 = (f0 + 1) % n_phi
    return ((1 - at) * ((1 - af) * table[t0, f0] + af * table[t0, f1])
            + at * ((1 - af) * table[t0 + 1, f0] + af * table[t0 + 1, f1]))


def write_capture(folder: Path, scene: Scene, lights: list[dict], encoding: str = "exr",
                  ss: int = 6, ambient: float = 0.0, hints: bool = False,
                  noise: float = 0.0, seed: int = 0, tint: tuple = (1.0, 1.0, 1.0)) -> dict:
    """Render a capture folder (ffls.toml, images/, truth.json); return the truth dict.

    `encoding` "jpg" stores 8-bit sRGB JPEGs (quality 95); `tint` is the light's colour, a
    factor per channel on the whole render (the only light there is)."""
    folder = Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    suffix = {"exr": "exr", "png8": "png", "png16": "png", "jpg": "jpg"}[encoding]
    rng = np.random.default_rng(seed)
    truth_lights = []
    st = scene.stage
    for i, light in enumerate(lights):
        img = render(scene, light, ss=ss, ambient=ambient) * np.asarray(tint, np.float32)
        if noise:
            img = img + rng.normal(0, noise, img.shape).astype(np.float32)
        path = folder / "images" / f"{i:04d}.{suffix}"
        if encoding == "exr":
            write_exr(path, img)
        else:
            scale = light.get("exposure", 1.0)
            enc = linear_to_srgb(img * scale)
            if encoding == "jpg":
                import cv2

                codes = np.round(np.clip(enc, 0, 1) * 255).astype(np.uint8)
                cv2.imwrite(str(path), codes[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
            elif encoding == "png8":
                write_png(path, np.round(enc * 255).astype(np.uint8))
            else:
                write_png(path, np.round(enc * 65535).astype(np.uint16))
        if light["type"] == "directional":
            d = np.asarray(light["direction"], float)
            pos = None
        else:
            pos = np.asarray(light["position"], float)
            d = pos
        d = d / np.linalg.norm(d)
        truth_lights.append({
            "image": f"images/{i:04d}.{suffix}", "type": light["type"],
            "direction_stage": d.tolist(),
            "direction_camera": st.directions_to_camera(d).tolist(),
            "position_stage": None if pos is None else pos.tolist(),
            "position_camera": None if pos is None else st.points_to_camera(pos[None])[0].tolist(),
            "irradiance": light.get("irradiance"),
        })
    (folder / "ffls.toml").write_text(scene.manifest(f"images/*.{suffix}",
                                                     "linear" if encoding == "exr" else "srgb",
                                                     hints=hints))
    truth = {
        "format": "ffls-truth", "version": 1, "K": scene.K.tolist(),
        "width": scene.width, "height": scene.height, "stage": st.to_dict(),
        "sphere_radius": scene.radius, "sphere_albedo": scene.albedo,
        "spheres": [{"center_camera": c.tolist(), "center_stage": s.tolist()}
                    for c, s in zip(scene.centers_camera, scene.centers_stage, strict=True)],
        "lights": truth_lights,
    }
    (folder / "truth.json").write_text(json.dumps(truth, indent=1))
    return truth


def directional(theta: float, phi: float, irradiance: float = 3.0) -> dict:
    from ffls.conventions import direction_from_angles

    return {"type": "directional", "direction": direction_from_angles(theta, phi),
            "irradiance": irradiance}


def spread_lights(n: int, seed: int = 0, theta_max: float = 75.0) -> list[dict]:
    """n directional lights spread over the upper hemisphere (golden-angle spiral)."""
    out = []
    for i in range(n):
        z = 1 - (i + 0.5) / n * (1 - np.cos(np.radians(theta_max)))
        theta = np.degrees(np.arccos(z))
        phi = (i * 137.508 + 17 * seed) % 360
        out.append(directional(theta, phi, irradiance=2.0 + (i % 3) * 0.5))
    return out


# --------------------------------------------------------------------------------------------
# Decoys: round things that are not the spheres (issue 10)
# --------------------------------------------------------------------------------------------

# Stage-frame centres of the decoys of `decoy_scene`, by the evidence each must fail.
DECOY_YELLOW = (-0.085, 0.0, 0.0)        # a sphere's size, on the table, yellow: colour
DECOY_SHADOWED = (0.085, 0.0, 0.0)       # a white sphere on the table, shadowed by its object
DECOY_BIG_RADIUS = 0.034                 # a white ball of another size on the table: plane
DECOY_RAISED = (0.0, 0.17, 0.07)         # a white part of a sphere's size above the table: plane


def decoy_scene() -> Scene:
    """The four spheres and four decoys (one per piece of evidence), 288 × 192 px."""
    sc = Scene(width=288, height=192, f=700.0)
    big = (0.0, -0.17, DECOY_BIG_RADIUS - sc.radius)
    sc.occluders = [(DECOY_YELLOW, sc.radius, (0.8, 0.65, 0.12)),
                    (DECOY_SHADOWED, sc.radius, sc.albedo),
                    (big, DECOY_BIG_RADIUS, sc.albedo),
                    (DECOY_RAISED, sc.radius, sc.albedo)]
    return sc


def decoy_lights(n: int = 12, seed: int = 0) -> tuple[list[dict], list[bool]]:
    """`spread_lights` where the lights nearly along the stage's x axis are blocked, for the
    shadowed decoy only, by an invisible part of its object (a sphere of radius 0.025 7 cm
    towards the light, 1.5 cm aside: a partial shadow); returns the lights and which are."""
    from ffls.conventions import normalize

    out, shadowed = [], []
    for light in spread_lights(n, seed):
        d = normalize(np.asarray(light["direction"], float))
        block = abs(d[1]) < 0.6
        if block:
            side = normalize(np.cross(d, [0.0, 0.0, 1.0]))
            caster = np.asarray(DECOY_SHADOWED) + 0.07 * d + 0.015 * side
            light = dict(light, shadow_casters=[(caster, 0.025)])
        out.append(light)
        shadowed.append(block)
    return out, shadowed
