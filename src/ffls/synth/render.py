"""Rendering a virtual capture with Mitsuba 3: variant probing, per-photo renders, the cache.

Variant: ``llvm_ad_rgb`` is ~3× faster than ``scalar_rgb`` here, but with an LLVM older than
Debian's libllvm19 its first render *aborts the interpreter* (``LLVM ERROR: Cannot select …
fminimum``), which no ``try`` can catch.  So it is probed once per process in a subprocess (a
tiny render with the plugins ffls uses) and ``auto`` falls back to ``scalar_rgb``.

Per photo: the scene is loaded once per capture and the light moved through ``mi.traverse``
parameters (keeps LLVM's compiled kernels), then ``mi.render(scene, seed=s_i, spp=n)`` with a
distinct seed per photo, s_i = SeedSequence([seed, 0, i]).  Output is bitwise deterministic
for a fixed seed and variant, whatever the thread count (measured with 1, 2 and 4 threads in
both variants: the film's box filter gives each pixel its own samples, so threads never add
into one pixel in a varying order), and whatever photos were rendered before it.  After each
photo, shadow rays through the same scene give `sphere_shadow_fractions` for ``truth.json``.

Cache: each written image has a sidecar in ``OUT/.ffls-cache/synth/`` holding a hash of every
parameter it depends on (scene fingerprint, Mitsuba version, variant, size, spp, seed, light,
encoding, floor, depth) and the file's size and mtime; a rerun reuses an image whose sidecar
matches and re-renders anything else.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import subprocess
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ffls.capture.manifest import CACHE_DIR_NAME, MANIFEST_NAME, format_manifest
from ffls.errors import FflsError
from ffls.files import write_json_atomic, write_text_atomic
from ffls.imaging.codec import write_exr, write_jpeg, write_png
from ffls.progress import ProgressCallback
from ffls.synth import envmap_emitter, scene, targets
from ffls.synth.config import SynthConfig
from ffls.synth.stage import StageSpec
from ffls.synth.truth import TRUTH_NAME, truth_dict

PROBE_TIMEOUT_S = 300.0
CACHE_SUBDIR = "synth"
_PHOTO_TAG = 0
_TRUTH_TAG = 1
_TARGET_TAG = 2
_SILHOUETTE_TAG = 3
_ROOM_LIGHT_TAG = 4
# The room light is rendered once per capture at this many times the photos' samples and added
# to every photo (light transport is linear in the emitters).  Rendered together, Mitsuba's
# path tracer picks one of the two emitters per sample, so at 32 spp the moving light's share
# of every pixel is a binomial draw: 18 % per-pixel noise on the spheres, against 1 % without a
# room light — a noise no camera adds.
ROOM_LIGHT_SPP_FACTOR = 8
SILHOUETTE_NAME = "truth/silhouette.exr"
SILHOUETTE_SPP = 64

_PROBE_SCRIPT = r"""
import sys
import numpy as np
import mitsuba as mi
mi.set_variant(sys.argv[1])
T = mi.ScalarTransform4f
scene = mi.load_dict({
    "type": "scene",
    "integrator": {"type": "path", "max_depth": 3, "hide_emitters": True},
    "sensor": {"type": "perspective", "fov": 40,
               "to_world": T().look_at(origin=[0, -3, 1], target=[0, 0, 0], up=[0, 0, 1]),
               "film": {"type": "hdrfilm", "width": 16, "height": 12,
                        "rfilter": {"type": "box"}}},
    "ball": {"type": "sphere", "bsdf": {"type": "roughplastic"}},
    "gold": {"type": "sphere", "center": [1.5, 0, 0], "radius": 0.5,
             "bsdf": {"type": "roughconductor", "material": "Au"}},
    "floor": {"type": "rectangle", "to_world": T().translate([0, 0, -1]).scale(5)},
    "sun": {"type": "directional", "direction": [0, 0, -1]},
    "lamp": {"type": "point", "position": [0, -2, 2]},
    "sky": {"type": "envmap", "bitmap": mi.Bitmap(np.ones((9, 16, 3), np.float32))},
})
img = np.asarray(mi.render(scene, spp=4))
assert img.shape == (12, 16, 3) and np.all(np.isfinite(img)) and img.mean() > 0
print("ffls-probe-ok")
"""


# --------------------------------------------------------------------------------------------
# Variants
# --------------------------------------------------------------------------------------------


@functools.cache
def probe_variant(variant: str) -> tuple[bool, str]:
    """Whether a Mitsuba variant renders in this environment, tried in a subprocess.

    Returns
    -------
    ok : bool
    reason : str — empty when ok, else the last line the probe printed (or the timeout).
    """
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE_SCRIPT, variant], capture_output=True, text=True,
            timeout=PROBE_TIMEOUT_S, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    except subprocess.TimeoutExpired:
        return False, f"probe render timed out after {PROBE_TIMEOUT_S:.0f} s"
    except OSError as exc:
        return False, f"cannot start the probe ({exc})"
    if proc.returncode == 0 and "ffls-probe-ok" in proc.stdout:
        return True, ""
    lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
    return False, lines[-1].strip() if lines else f"probe exited with code {proc.returncode}"


def resolve_variant(requested: str) -> str:
    """``auto`` → ``llvm_ad_rgb`` when it works here, else ``scalar_rgb``.

    Raises
    ------
    FflsError
        ``llvm_ad_rgb`` asked for explicitly but it does not work here.
    """
    if requested == "scalar_rgb":
        return requested
    if requested not in ("auto", "llvm_ad_rgb"):
        raise FflsError(f"unknown Mitsuba variant {requested!r} (auto, scalar_rgb, llvm_ad_rgb)")
    ok, reason = probe_variant("llvm_ad_rgb")
    if ok:
        return "llvm_ad_rgb"
    if requested == "llvm_ad_rgb":
        raise FflsError(f"Mitsuba variant llvm_ad_rgb does not work here ({reason}); "
                        "use --variant scalar_rgb or auto (Debian's libllvm19 makes it work)")
    return "scalar_rgb"


def _mitsuba(variant: str, threads: int | None) -> Any:
    from ffls.extras import require

    mi = require("mitsuba", "ffls synth (the virtual light stage)")
    dr = require("drjit", "ffls synth (the virtual light stage)")

    mi.set_variant(variant)
    if threads is not None:
        dr.set_thread_count(int(threads))
    return mi


def mitsuba_version() -> str:
    try:
        return metadata.version("mitsuba")
    except metadata.PackageNotFoundError:  # pragma: no cover
        import mitsuba as mi

        return str(mi.__version__)


# --------------------------------------------------------------------------------------------
# Seeds, names, encodings
# --------------------------------------------------------------------------------------------


def image_seed(seed: int, index: int, tag: int = _PHOTO_TAG) -> int:
    """The render seed of photo `index` (tag 0) or truth map `index` (tag 1): a 32-bit value
    from ``numpy.random.SeedSequence([seed, tag, index])``, distinct per image and stable."""
    state = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, tag, int(index)])
    return int(state.generate_state(1, dtype=np.uint32)[0])


def image_names(count: int, suffix: str) -> list[str]:
    """``images/0000.<suffix>`` …, zero-padded to at least four digits (natural order)."""
    digits = max(4, len(str(max(count - 1, 0))))
    return [f"images/{i:0{digits}d}.{suffix}" for i in range(count)]


def encode_photo(radiance: NDArray, encoding: str) -> NDArray:
    """Linear radiance (H, W, 3) → the stored values of `encoding`.

    ``exr``: float32 as is.  ``png16``: round(65535 · clip(L, 0, 1)), linear.  ``png8`` and
    ``jpg``: round(255 · sRGB(clip(L, 0, 1))) (IEC 61966-2-1), like an LDR camera; values above
    1 clip, as a sensor saturates.
    """
    from ffls.display import linear_to_srgb

    r = np.asarray(radiance, dtype=np.float32)
    if encoding == "exr":
        return r
    if encoding == "png16":
        return np.round(np.clip(r, 0.0, 1.0) * 65535.0).astype(np.uint16)
    if encoding in ("png8", "jpg"):
        return np.round(linear_to_srgb(r) * 255.0).astype(np.uint8)
    raise ValueError(f"unknown encoding {encoding!r}")


def write_photo(path: Path, radiance: NDArray, encoding: str, jpeg_quality: int = 95) -> None:
    """Encode and write one photo atomically (JPEG at `jpeg_quality`, 1–100)."""
    values = encode_photo(radiance, encoding)
    if encoding == "exr":
        write_exr(path, values)
    elif encoding == "jpg":
        write_jpeg(path, values, quality=int(jpeg_quality))
    else:
        write_png(path, values)


# --------------------------------------------------------------------------------------------
# The cache
# --------------------------------------------------------------------------------------------


def _key(params: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()


def _sidecar(root: Path, name: str) -> Path:
    return root / CACHE_DIR_NAME / CACHE_SUBDIR / f"{name}.json"


def _cached(root: Path, name: str, key: str) -> dict[str, Any] | None:
    """The sidecar of a reusable image (same key, file unchanged since written), else None."""
    image = root / name
    side = _sidecar(root, name)
    try:
        data = json.loads(side.read_text(encoding="utf-8"))
        st = image.stat()
    except (OSError, ValueError):
        return None
    if (isinstance(data, dict) and data.get("key") == key
            and data.get("size") == st.st_size and data.get("mtime_ns") == st.st_mtime_ns):
        return data
    return None


def _record(root: Path, name: str, key: str, params: dict[str, Any],
            **facts: Any) -> dict[str, Any]:
    st = (root / name).stat()
    data = {"key": key, "size": st.st_size, "mtime_ns": st.st_mtime_ns, "params": params,
            **facts}
    write_json_atomic(_sidecar(root, name), data)
    return data


def _remove_stale(root: Path, folder: str, keep: set[str]) -> None:
    """Delete images ffls synth wrote earlier (they have a sidecar) that this run does not make.

    A rerun with fewer lights or another encoding must not leave old photos matching the glob.
    """
    side_dir = root / CACHE_DIR_NAME / CACHE_SUBDIR / folder
    if not side_dir.is_dir():
        return
    for side in side_dir.glob("*.json"):
        name = f"{folder}/{side.name[:-5]}"
        if name in keep:
            continue
        (root / name).unlink(missing_ok=True)
        side.unlink(missing_ok=True)


def _write_if_changed(path: Path, text: str) -> None:
    try:
        if path.read_text(encoding="utf-8") == text:
            return
    except OSError:
        pass
    write_text_atomic(path, text)


# --------------------------------------------------------------------------------------------
# The capture
# --------------------------------------------------------------------------------------------


def manifest_text(config: SynthConfig) -> str:
    """The ``ffls.toml`` of a virtual capture (true intrinsics, no distortion)."""
    stage = config.stage
    K = scene.intrinsics(config.width, config.height, stage)
    data = {
        "capture": {"name": "ffls synth", "unit": "m"},
        "camera": {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
                   "cy": float(K[1, 2]), "distortion": [0.0, 0.0, 0.0, 0.0, 0.0],
                   "response": config.response, "width": int(config.width),
                   "height": int(config.height)},
        "spheres": {"radius": float(scene.SPHERE_RADIUS if stage.is_default
                                    else stage.sphere_radius),
                    "albedo": float(scene.SPHERE_ALBEDO)},
        "images": {"glob": f"images/*.{config.suffix}"},
    }
    comments = {
        "camera.fx": "pixels; the virtual pinhole camera's exact intrinsics (truth.json)",
        "camera.response": "linear EXR / 16-bit PNG, or 8-bit sRGB (an LDR camera)",
        "spheres.radius": "metres; four matte white spheres",
        "spheres.albedo": "their diffuse reflectance: lights.json irradiance is absolute",
    }
    if not stage.is_default:
        kinds = set(stage.kinds)
        n = len(stage.sphere_positions)
        what = (f"{n} matte white" if kinds == {"matte"} else
                f"{n} glossy ({', '.join(sorted(set(stage.finishes)))})" if kinds == {"glossy"}
                else f"{n} spheres: {', '.join(stage.finishes)}")
        comments["spheres.radius"] = f"metres; {what} sphere{'s' if n > 1 else ''}"
        if kinds == {"glossy"} and _manifest_knows("kind"):
            data["spheres"]["kind"] = "glossy"
            comments["spheres.albedo"] = "unused by glossy spheres (they give no irradiance)"
    return format_manifest(data, comments)


def _manifest_knows(key: str) -> bool:
    """Whether this version of ffls reads ``[spheres] key`` (glossy spheres are newer)."""
    from ffls.capture import manifest

    schema = getattr(manifest, "SCHEMA", None) or getattr(manifest, "_SCHEMA", None) or {}
    return key in schema.get("spheres", {})


def _photo_irradiance(config: SynthConfig, distance: float | None) -> float:
    """A photo's irradiance at the scene centre (`SynthConfig.lamp`)."""
    if config.lamp == "even":
        return config.irradiance
    return scene.lamp_irradiance(config.light, config.irradiance, distance, config.distance)


def _truth_names(sources: Sequence[str]) -> list[str]:
    names: list[str] = []
    for src in sources:
        stem = src.split(":", 1)[1] if src.startswith(envmap_emitter.PROCEDURAL_PREFIX) \
            else Path(src).stem
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", stem) or "envmap"
        name, k = f"truth/{stem}.exr", 2
        while name in names:
            name, k = f"truth/{stem}-{k}.exr", k + 1
        names.append(name)
    return names


class _Stage:
    """One loaded Mitsuba scene of the stage; the light is moved between renders."""

    def __init__(self, mi: Any, config: SynthConfig, light_entry: dict[str, Any],
                 ambient: bool = True) -> None:
        self.mi = mi
        self.scene = mi.load_dict(scene.scene_dict(
            mi, config.width, config.height, light_entry,
            floor_albedo=config.floor_albedo, max_depth=config.path_depth,
            stage=config.stage, ambient=ambient, with_object=config.with_object))
        self.params = mi.traverse(self.scene)

    def render(self, seed: int, spp: int, light: scene.Light | None = None) -> NDArray:
        """(H, W, 3) float32 linear radiance, the light (if given) moved first."""
        if light is not None:
            scene.update_light(self.mi, self.params, light)
        image = self.mi.render(self.scene, seed=int(seed), spp=int(spp))
        return np.array(image, dtype=np.float32)


def _room_light(mi: Any, config: SynthConfig) -> NDArray | None:
    """(H, W, 3) float32: the stage under its room light alone (`ROOM_LIGHT_SPP_FACTOR`), or
    None without one."""
    if config.stage.ambient <= 0:
        return None
    room = _Stage(mi, config, scene.ambient_emitter_dict(config.stage), ambient=False)
    return room.render(image_seed(config.seed, 0, _ROOM_LIGHT_TAG),
                       ROOM_LIGHT_SPP_FACTOR * config.spp)


SHADOW_SAMPLES = 1000


def sphere_shadow_fractions(mi: Any, loaded: Any, light: scene.Light,
                            stage: StageSpec = scene.DEFAULT_STAGE) -> list[float | None]:
    """For each sphere of the stage, the fraction of its lit image area that is in shadow.

    Points are a Fibonacci lattice of `SHADOW_SAMPLES` on each sphere; those facing both the
    camera and the light (n·l > 0.05) cast a shadow ray towards the light (its centre for a
    point or area light) through the loaded scene — so the object, the other spheres and the
    floor all count.  Each point is weighted by the image area it covers, n·v / |c − p|²
    (v towards the camera c), so the value is the fraction of the sphere's lit *pixels* that
    are shadowed.  A photo whose value is > 0 for a sphere shows a shadow on it (the paper's
    §4 case "the object casts a shadow on one of the spheres"); None when no point of the
    sphere is both visible and lit.

    Returns
    -------
    list of N (float or None), in the order of `scene.sphere_centers_stage`.
    """
    normals = scene.fibonacci_sphere(SHADOW_SAMPLES)
    cam = scene.camera_position_stage(stage)
    radius = scene.SPHERE_RADIUS if stage.is_default else stage.sphere_radius
    centers = scene.sphere_centers_stage(stage)
    origins, dirs, maxts, owner, weights = [], [], [], [], []
    for k, c in enumerate(centers):
        p = c + radius * normals
        to_cam = cam - p
        cam_dist = np.linalg.norm(to_cam, axis=1)
        area = np.sum(to_cam * normals, axis=1) / cam_dist**3  # (n·v)/|c − p|²
        if light.position is None:
            to_light = np.broadcast_to(light.direction, p.shape)
            dist = np.full(len(p), 1e4)
        else:
            v = light.position - p
            dist = np.linalg.norm(v, axis=1)
            to_light = v / dist[:, None]
        keep = (area > 0) & (np.sum(to_light * normals, axis=1) > 0.05)
        origins.append(p[keep] + 1e-5 * normals[keep])
        dirs.append(to_light[keep])
        maxts.append(dist[keep] * (1 - 1e-4))  # stop short of an area light's own square
        owner.append(np.full(int(keep.sum()), k))
        weights.append(area[keep])
    o, d, t, who, w = (np.concatenate(a) for a in (origins, dirs, maxts, owner, weights))
    blocked = np.zeros(len(o), dtype=bool)
    if len(o):
        if mi.variant().startswith("scalar"):
            for i in range(len(o)):
                ray = mi.Ray3f(mi.Point3f(*o[i]), mi.Vector3f(*d[i]))
                ray.maxt = float(t[i])
                blocked[i] = bool(loaded.ray_test(ray))
        else:
            ray = mi.Ray3f(mi.Point3f(*(mi.Float(np.ascontiguousarray(col)) for col in o.T)),
                           mi.Vector3f(*(mi.Float(np.ascontiguousarray(col)) for col in d.T)))
            ray.maxt = mi.Float(np.ascontiguousarray(t))
            blocked = np.array(loaded.ray_test(ray), dtype=bool)
    return [float(np.sum(w[who == k] * blocked[who == k]) / np.sum(w[who == k]))
            if np.any(who == k) else None for k in range(len(centers))]


def _ray_test(mi: Any, loaded: Any, o: NDArray, d: NDArray, t: NDArray) -> NDArray:
    """(n,) bool: whether each ray o + s·d, 0 < s < t, hits the loaded scene."""
    if not len(o):
        return np.zeros(0, dtype=bool)
    if mi.variant().startswith("scalar"):
        out = np.zeros(len(o), dtype=bool)
        for i in range(len(o)):
            ray = mi.Ray3f(mi.Point3f(*o[i]), mi.Vector3f(*d[i]))
            ray.maxt = float(t[i])
            out[i] = bool(loaded.ray_test(ray))
        return out
    ray = mi.Ray3f(mi.Point3f(*(mi.Float(np.ascontiguousarray(col)) for col in o.T)),
                   mi.Vector3f(*(mi.Float(np.ascontiguousarray(col)) for col in d.T)))
    ray.maxt = mi.Float(np.ascontiguousarray(t))
    return np.array(loaded.ray_test(ray), dtype=bool)


def sphere_visible_fractions(mi: Any, loaded: Any,
                             stage: StageSpec = scene.DEFAULT_STAGE) -> list[float]:
    """For each sphere, the fraction of its silhouette's image area the camera sees.

    Points are a Fibonacci lattice of `SHADOW_SAMPLES` on each sphere; those facing the camera
    cast a ray towards it through `loaded` (a scene of the stage whose light has no geometry),
    weighted by the image area they cover, n·v / |c − p|².  1 = nothing stands in front of the
    sphere; an object part or a decoy in front of it lowers the value.
    """
    normals = scene.fibonacci_sphere(SHADOW_SAMPLES)
    cam = scene.camera_position_stage(stage)
    radius = scene.SPHERE_RADIUS if stage.is_default else stage.sphere_radius
    out = []
    for c in scene.sphere_centers_stage(stage):
        p = c + radius * normals
        to_cam = cam - p
        dist = np.linalg.norm(to_cam, axis=1)
        area = np.sum(to_cam * normals, axis=1) / dist**3
        keep = area > 0
        blocked = _ray_test(mi, loaded, p[keep] + 1e-5 * normals[keep],
                            to_cam[keep] / dist[keep, None], dist[keep] * (1 - 1e-4))
        w = area[keep]
        out.append(float(np.sum(w * ~blocked) / np.sum(w)))
    return out


def _photo_params(config: SynthConfig, variant: str, light: scene.Light, seed: int,
                  common: dict[str, Any]) -> dict[str, Any]:
    extra: dict[str, Any] = {"jpeg_quality": config.jpeg_quality} if (
        config.encoding == "jpg" and config.jpeg_quality != 95) else {}
    if config.stage.ambient > 0:  # only then, so that other captures' caches stay valid
        extra["room_light"] = {"apart": True, "spp_factor": ROOM_LIGHT_SPP_FACTOR}
    return {**common, **extra, "what": "photo", "spp": config.spp, "seed": seed,
            "encoding": config.encoding,
            "light": {"type": light.kind, "direction": light.direction.tolist(),
                      "distance": light.distance, "irradiance": light.irradiance}}


def _target_jobs(config: SynthConfig, common: dict[str, Any]) -> list[dict[str, Any]]:
    """The silhouette and the target scenes' images to render, with their cache parameters."""
    if not config.targets:
        return []
    jobs = [{"target": None, "kind": "silhouette", "image": SILHOUETTE_NAME,
             "seed": image_seed(config.seed, 0, _SILHOUETTE_TAG),
             "params": {**common, "what": "silhouette", "spp": SILHOUETTE_SPP,
                        "seed": image_seed(config.seed, 0, _SILHOUETTE_TAG)}}]
    for k, t in enumerate(config.targets):
        seed = image_seed(config.seed, k, _TARGET_TAG)
        for kind in ("background", "truth", "envmap"):
            jobs.append({"target": t, "kind": kind, "image": f"target/{t}/{kind}.exr",
                         "seed": seed,
                         "params": {**common, "what": f"target-{kind}", "target": t,
                                    "revision": targets.TARGET_REVISION,
                                    "spp": config.target_samples, "seed": seed,
                                    "map_width": config.target_map_width,
                                    "probe": targets.PROBE_POSITION_STAGE.tolist()}})
    return jobs


def _render_target_job(mi: Any, config: SynthConfig, job: dict[str, Any]) -> NDArray:
    """Render one image of `_target_jobs`: linear radiance (H, W, 3) float32."""
    w, h = config.width, config.height
    if job["kind"] == "silhouette":
        loaded = mi.load_dict(targets.silhouette_scene_dict(mi, w, h))
        return np.array(mi.render(loaded, seed=int(job["seed"]), spp=SILHOUETTE_SPP),
                        dtype=np.float32)
    if job["kind"] == "envmap":
        loaded = mi.load_dict(targets.target_scene_dict(
            mi, job["target"], w, h, config.floor_albedo, config.path_depth, with_object=False,
            hide_emitters=False, camera=False))
        mw = config.target_map_width
        return targets.render_probe(mi, loaded, mw // 2, mw, config.target_samples,
                                    int(job["seed"]))
    loaded = mi.load_dict(targets.target_scene_dict(
        mi, job["target"], w, h, config.floor_albedo, config.path_depth,
        with_object=job["kind"] == "truth"))
    return np.array(mi.render(loaded, seed=int(job["seed"]), spp=config.target_samples),
                    dtype=np.float32)


def render_capture(out_dir: str | os.PathLike[str], config: SynthConfig,
                   progress: ProgressCallback | None = None) -> Path:
    """Render a virtual capture: ``ffls.toml``, ``images/*``, ``truth.json`` (+ ``truth/*.exr``).

    Parameters
    ----------
    out_dir : path-like — the capture folder (created if missing).  Images already rendered
        with the same parameters are reused; stale ones from an earlier run are removed.
    config : SynthConfig
    progress : callable ``(done, total)``, optional — called after each image (photos and
        environment-map truths; reused images count as done at once).

    Returns
    -------
    Path — the capture folder (for `ffls.capture.load_capture`).

    Raises
    ------
    FflsError
        An unreadable environment map, or ``llvm_ad_rgb`` requested where it does not work.
    """
    from ffls.extras import available, missing_message

    if not available("mitsuba"):  # say so before probing variants or writing anything
        from ffls.extras import MissingExtraError

        raise MissingExtraError(missing_message("mitsuba", "ffls synth (the virtual light "
                                                           "stage)"))
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    root = root.resolve()
    variant = resolve_variant(config.variant)
    try:
        layout = config.light_layout()
    except ValueError as exc:
        raise FflsError(f"light layout: {exc}") from None
    lights = [scene.make_light(config.light, d, r, _photo_irradiance(config, r))
              for d, r in zip(layout.directions, layout.distances, strict=True)]
    names = image_names(len(lights), config.suffix)
    seeds = [image_seed(config.seed, i) for i in range(len(lights))]

    maps = [envmap_emitter.load_latlong(src) for src in config.envmaps]
    truth_names = _truth_names([name for _, name in maps])
    truth_seeds = [image_seed(config.seed, k, _TRUTH_TAG) for k in range(len(maps))]
    env_entries = [{"source": name, "image": img, "spp": config.truth_spp, "seed": s}
                   for (_, name), img, s in zip(maps, truth_names, truth_seeds, strict=True)]

    common = {"scene": scene.scene_fingerprint(config.stage), "mitsuba": mitsuba_version(),
              "variant": variant, "width": config.width, "height": config.height,
              "depth": config.path_depth, "floor_albedo": config.floor_albedo}
    if not config.with_object:  # only then, so that earlier captures' caches stay valid
        common["object"] = False

    truth_path = root / TRUTH_NAME
    photo_keys = [_key(_photo_params(config, variant, light, seed, common))
                  for light, seed in zip(lights, seeds, strict=True)]
    photo_cache = [_cached(root, name, key) for name, key in zip(names, photo_keys, strict=True)]
    env_params = []
    for (pixels, source), seed in zip(maps, truth_seeds, strict=True):
        digest = hashlib.sha256(np.ascontiguousarray(pixels).tobytes()).hexdigest()
        env_params.append({**common, "what": "envmap", "spp": config.truth_spp, "seed": seed,
                           "map_sha256": digest, "shape": list(pixels.shape),
                           "row_upsample": envmap_emitter.ROW_UPSAMPLE, "source": source})
    env_keys = [_key(p) for p in env_params]
    env_cache = [_cached(root, name, key) for name, key in zip(truth_names, env_keys,
                                                                   strict=True)]
    if any(c is None or "shadowed" not in c for c in photo_cache) or None in env_cache:
        truth_path.unlink(missing_ok=True)  # an interrupted run must not leave a stale truth
    _write_if_changed(root / MANIFEST_NAME, manifest_text(config))
    _remove_stale(root, "images", set(names))
    silhouette = SILHOUETTE_NAME if config.targets else None
    # The silhouette and target scenes a run without them leaves in place (truth.json then
    # does not list them): a demo renders its capture first and adds the target after.
    _remove_stale(root, "truth", set(truth_names) | {SILHOUETTE_NAME})
    jobs = _target_jobs(config, common)
    for t in config.targets:
        _remove_stale(root, f"target/{t}", {j["image"] for j in jobs if j["target"] == t})
    if any(_cached(root, j["image"], _key(j["params"])) is None for j in jobs):
        truth_path.unlink(missing_ok=True)

    total = len(lights) + len(maps) + len(jobs)
    done = 0
    if progress is not None:
        progress(done, total)

    def step() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    mi = None
    stage: _Stage | None = None
    room: NDArray | None = None
    shadowed: list[list[float | None]] = []
    visible: list[float] | None = None
    for light, name, seed, key, hit in zip(lights, names, seeds, photo_keys, photo_cache,
                                           strict=True):
        if hit is None or "shadowed" not in hit:
            if stage is None:
                mi = _mitsuba(variant, config.threads)
                # Built with a fixed placeholder light and always re-lit through the same
                # parameter update, so a photo's bytes never depend on which photo came first.
                placeholder = scene.make_light(config.light, [0.0, 0.0, 1.0], config.distance,
                                               config.irradiance)
                stage = _Stage(mi, config, scene.light_emitter_dict(mi, placeholder),
                               ambient=False)
                room = _room_light(mi, config)
            radiance = stage.render(seed, config.spp, light)
            if room is not None:
                radiance = radiance + room
            write_photo(root / name, radiance, config.encoding, config.jpeg_quality)
            params = _photo_params(config, variant, light, seed, common)
            if visible is None:
                # Seen from the camera through a scene without any light geometry (an area
                # light's square could stand in between); recorded with every photo rendered,
                # so that a rerun reusing them all needs no scene.
                sun = scene.make_light("directional", [0.0, 0.0, 1.0], None, 1.0)
                bare = _Stage(mi, config, scene.light_emitter_dict(mi, sun), ambient=False)
                visible = sphere_visible_fractions(mi, bare.scene, config.stage)
                del bare
            hit = _record(root, name, key, params,
                          shadowed=sphere_shadow_fractions(mi, stage.scene, light,
                                                           config.stage),
                          visible=visible)
        shadowed.append(hit["shadowed"])
        visible = visible or hit.get("visible")  # None from sidecars older than the field
        step()

    for (pixels, _), name, seed, params, key, hit in zip(
            maps, truth_names, truth_seeds, env_params, env_keys, env_cache, strict=True):
        if hit is None:
            mi = mi or _mitsuba(variant, config.threads)
            env_stage = _Stage(mi, config, envmap_emitter.envmap_emitter_dict(mi, pixels),
                               ambient=False)
            radiance = env_stage.render(seed, config.truth_spp)
            write_exr(root / name, radiance)
            _record(root, name, key, params)
        step()

    for job in jobs:
        key = _key(job["params"])
        if _cached(root, job["image"], key) is None:
            mi = mi or _mitsuba(variant, config.threads)
            write_exr(root / job["image"], _render_target_job(mi, config, job))
            _record(root, job["image"], key, job["params"])
        step()

    target_entries = [{**targets.target_info(t).__dict__,
                       "background": f"target/{t}/background.exr",
                       "envmap": f"target/{t}/envmap.exr",
                       "truth": f"target/{t}/truth.exr",
                       "probe_position_stage": [float(c) for c in targets.PROBE_POSITION_STAGE],
                       "envmap_size": [config.target_map_width // 2, config.target_map_width],
                       "table_albedo": float(config.floor_albedo),
                       "spp": config.target_samples,
                       "seed": image_seed(config.seed, k, _TARGET_TAG)}
                      for k, t in enumerate(config.targets)]
    truth = truth_dict(config, variant, lights, names, seeds, env_entries, shadowed, visible)
    truth.update({"object": bool(config.with_object), "silhouette": silhouette,
                  "targets": target_entries})
    _write_if_changed(truth_path, json.dumps(truth, indent=2, allow_nan=False) + "\n")
    return root
