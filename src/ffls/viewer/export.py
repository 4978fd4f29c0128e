"""Write the viewer as a static folder: the page, the quantised basis, the maps, the lights.

Layout of an export (``docs/capture-format.md`` has the same table)::

    index.html viewer.js viewer.css      the page (package data, hand-written, no network)
    data/viewer.json                     sizes, the tile grid and each tile's planes, block and
                                         coefficients, lights, irradiance, maps, photos, filter,
                                         domain, triangulation
    data/planes.bin.gz                   S slices of rows·h × cols·w texels of 4 codes (uint8,
                                         or uint16 LE): tile-sized blocks of 4 planes each
                                         (`ffls.viewer.basis.blocks`)
    data/coefficients.f32.gz             per tile, (N, 3, K_t + 1) float32 LE — photo i,
                                         channel c ≈ C₀ + Σ_j C_j · code_j over the tile
    data/maps/NAME.f32.gz                (h, w, 3) float32 LE lat-long radiance (stage frame)
    data/maps/NAME.png                   its thumbnail
    data/photos/NNNN.jpg                 each photo ÷ its irradiance, sRGB, at the viewer's size
    data/hemisphere.png                  the coverage on the equal-area disc

The page computes each map's weights itself (``viewer.js``, the same method as
`ffls.weights`), so a map costs only its radiance; the texel directions and solid angles of a
lat-long map are analytic (``docs/conventions.md``).  Maps wider than `MAP_WIDTH` are shrunk by
integer box averaging weighted by solid angle (each new texel keeps ∫ L dΩ of the texels it
replaces); other layouts are resampled to lat-long (`EnvMap.to_latlong`).
"""

from __future__ import annotations

import gzip
import hashlib
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ffls import conventions as cv
from ffls.errors import FflsError, UsageError
from ffls.relight.envmap import PROCEDURAL_NAMES, PROCEDURAL_PREFIX, EnvMap, envmap_from_array
from ffls.viewer import basis as bs

FORMAT_NAME = "ffls-viewer"
FORMAT_VERSION = 2  # 1: one global basis, RGBA32UI layers (its exports carry their own page)
MAP_WIDTH = 512
THUMB_WIDTH = 128
DISC_SIZE = 256
STATIC_FILES = ("index.html", "viewer.js", "viewer.css")
DATA_DIR = "data"
DEFAULT_FOLDER = "viewer"  # ``ffls view CAPTURE`` writes CAPTURE/viewer/ (the report links it)


@dataclass(frozen=True)
class ExportResult:
    """What `export_viewer` wrote.

    Attributes
    ----------
    folder : Path — the export.
    n_bytes : int — total size of its files.
    seconds : float — time taken.
    basis : bs.Basis
    map_names : list of str
    """

    folder: Path
    n_bytes: int
    seconds: float
    basis: bs.Basis
    map_names: list[str]


def map_names(envs: Sequence[EnvMap]) -> list[str]:
    """Names of maps as ``ffls relight`` names its outputs: the file stem (or procedural name),
    made unique with ``-2``, ``-3``…"""
    names: list[str] = []
    for e in envs:
        stem = Path(str(e.source).split(":", 1)[-1]).stem or "map"
        name, k = stem, 2
        while name in names:
            name, k = f"{stem}-{k}", k + 1
        names.append(name)
    return names


def with_procedurals(specs: Sequence[str]) -> list[str]:
    """The maps given, then every procedural map not among them."""
    given = [str(s) for s in specs]
    return given + [PROCEDURAL_PREFIX + n for n in PROCEDURAL_NAMES
                    if PROCEDURAL_PREFIX + n not in given]


def viewer_latlong(env: EnvMap, max_width: int = MAP_WIDTH) -> NDArray[np.float32]:
    """(h, w, 3) float32 lat-long radiance of a map for the page, w ≤ `max_width`.

    A lat-long map is shrunk by an integer factor f (when f divides both sides) with each block's
    texels weighted by their solid angle, so ∫ L dΩ over every block is kept exactly; any other
    map is resampled (`EnvMap.to_latlong`).  Rotation must be zero (the page turns maps itself).
    """
    if env.rotation_deg:
        raise ValueError("export maps unrotated: the page applies the rotation")
    h, w = env.shape
    if env.layout == "latlong" and w <= max_width:
        return np.ascontiguousarray(env.pixels, dtype=np.float32)
    f = -(-w // max_width)
    if env.layout == "latlong" and h % f == 0 and w % f == 0:
        om = env.solid_angles
        lw = env.pixels.astype(np.float64) * om[..., None]
        num = lw.reshape(h // f, f, w // f, f, 3).sum(axis=(1, 3))
        den = om.reshape(h // f, f, w // f, f).sum(axis=(1, 3))
        return (num / den[..., None]).astype(np.float32)
    return env.to_latlong(height=max_width // 2).pixels.astype(np.float32)


def _display(image: NDArray, ev: float | None = None, operator: str = "none") -> NDArray:
    from ffls.display import auto_exposure_ev, to_display

    if ev is None:
        ev = auto_exposure_ev(image)
    return to_display(image, ev, operator)


def coverage_disc(directions: NDArray, size: int = DISC_SIZE) -> NDArray[np.uint8]:
    """(size, size, 3) uint8 — the upper hemisphere on the equal-area disc (``docs/conventions.md``
    `direction_to_disc`), shaded by the angle to the nearest light: white within 5°, black at 30°
    and beyond; grey outside the disc.  The page draws the lights and the chosen light on top."""
    from scipy.spatial import cKDTree

    c = (np.arange(size) + 0.5) / size * 2 - 1
    a, b = np.meshgrid(c, -c)
    inside = a * a + b * b <= 1.0
    dirs = cv.disc_to_direction(np.stack([a, b], axis=-1))
    chord, _ = cKDTree(cv.normalize(directions)).query(dirs[inside], k=1)
    angle = np.degrees(2 * np.arcsin(np.clip(chord / 2, 0, 1)))
    level = np.clip((30.0 - angle) / 25.0, 0.0, 1.0)
    out = np.full((size, size, 3), 40, dtype=np.uint8)
    out[inside] = (30 + 150 * level[:, None]).astype(np.uint8)
    return out


def _write_gz(path: Path, data: bytes) -> None:
    from ffls.files import write_bytes_atomic

    write_bytes_atomic(path, gzip.compress(data, compresslevel=6, mtime=0))


def _copy_static(folder: Path) -> None:
    static = resources.files("ffls.viewer") / "static"
    for name in STATIC_FILES:
        with resources.as_file(static / name) as src:
            shutil.copyfile(src, folder / name)


def _triangulation(directions: NDArray) -> dict:
    from ffls.relight.weights import triangulate

    tri = triangulate(directions)
    return {"points": tri.points.round(12).tolist(), "n_lights": tri.n_lights,
            "simplices": tri.simplices.tolist(), "gauge": tri.gauge.tolist(),
            "inverse": tri.inverse.reshape(-1, 9).tolist()}


def folder_size(folder: Path) -> int:
    """Bytes of every file under `folder`."""
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def _stamp(path: Path) -> list:
    try:
        st = path.stat()
    except OSError:
        return [str(path), None]
    return [str(path), st.st_size, st.st_mtime_ns]


def inputs_key(capture, envmaps: Sequence[str] = (), layout: str | None = None,
               lights: object = None, **options) -> str:
    """A digest of everything an export is made from: the options, the photos', lights file's,
    manifest's and map files' sizes and times, and the page's own files.  An export whose
    ``viewer.json`` holds the same key is current (`is_current`)."""
    h = hashlib.sha256()
    lights_path = Path(capture.lights_path if lights is None else str(lights))
    stamps = [_stamp(Path(p)) for p in capture.images] + [
        _stamp(lights_path), _stamp(capture.manifest_path)]
    stamps += [_stamp(Path(s)) for s in envmaps if not str(s).startswith(PROCEDURAL_PREFIX)]
    h.update(repr((FORMAT_VERSION, sorted(options.items()), list(map(str, envmaps)), layout,
                   stamps)).encode())
    static = resources.files("ffls.viewer") / "static"
    for name in STATIC_FILES:
        h.update((static / name).read_bytes())
    return h.hexdigest()[:32]


def is_current(folder: str | os.PathLike[str], key: str) -> bool:
    """True when `folder` holds a complete export made with inputs digest `key`."""
    import json

    try:
        meta = json.loads((Path(folder) / DATA_DIR / "viewer.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return (meta.get("inputs") == key
            and all((Path(folder) / n).is_file() for n in STATIC_FILES))


def export_viewer(capture, out_dir: str | os.PathLike[str], envmaps: Sequence[str] = (),
                  layout: str | None = None, lights: object = None,
                  components: int = bs.DEFAULT_COMPONENTS, bits: int = 8,
                  tiles: int = bs.DEFAULT_TILES, max_planes: int = bs.MAX_TILE_PLANES,
                  max_pixels: int = bs.DEFAULT_MAX_PIXELS, method: str = "voronoi",
                  domain: str = "upper", use_irradiance: bool = True, procedurals: bool = True,
                  field=None, jobs: int = 1, progress=None,
                  key: str | None = None) -> ExportResult:
    """Compress a capture and write the static viewer into `out_dir`.

    Parameters
    ----------
    capture : ffls.capture.Capture
    out_dir : the export folder (created; files of an older export are replaced).
    envmaps : map specs as for ``ffls relight --envmap`` (files or ``procedural:NAME``); the
        procedural maps are added after them unless `procedurals` is False.
    layout : map layout for square files, as ``ffls relight --layout``.
    lights : lights.json / .lp path, or None for the capture's ``lights.json``.
    components, bits, tiles : the basis (`ffls.viewer.basis.fit_basis`): planes per pixel on
        average, bits per plane value, tiles in the grid (1: one global basis); `max_planes`
        caps one tile's planes.
    max_pixels : the viewer's image is at most this many pixels (area-averaged).
    method : ``"voronoi"`` or ``"linear"`` — the filter the page uses (as ``--filter``).
    domain : ``"upper"`` or ``"full"``.
    use_irradiance : divide weights by each photo's irradiance when the lights file has one for
        every photo (as ``ffls relight`` does).
    field : a prebuilt `ffls.field.ReflectanceField` (else built from the capture's cache).
    key : the inputs digest to record (`inputs_key`); None records none.

    Returns
    -------
    ExportResult
    """
    from ffls.files import write_json_atomic
    from ffls.imaging.codec import write_jpeg, write_png
    from ffls.relight.combine import load_lights
    from ffls.relight.envmap import load_envmap
    from ffls.relight.field import build_field

    t0 = time.perf_counter()
    if method not in ("voronoi", "linear"):
        raise UsageError(f"unknown filter {method!r}")
    specs = with_procedurals(envmaps) if procedurals else [str(s) for s in envmaps]
    if not specs:
        raise UsageError("no light map to show")
    envs = [load_envmap(s, layout) for s in specs]
    names = map_names(envs)
    lt = load_lights(capture, lights)
    if not lt.images:
        raise FflsError("no accepted light directions to view", lt.source)
    if field is None:
        field = build_field(capture, jobs=jobs, progress=progress)
    index = field.index_of(lt.images)
    photos = bs.resize_photos(np.stack([field.photo(int(i)) for i in index]), max_pixels)
    basis = bs.fit_basis(photos, components, bits, tiles, max_planes)
    irr = lt.irradiance if (use_irradiance and lt.irradiance is not None) else None

    out = Path(out_dir)
    data = out / DATA_DIR
    for sub in ("maps", "photos"):
        if (data / sub).exists():
            shutil.rmtree(data / sub)
        (data / sub).mkdir(parents=True, exist_ok=True)
    (data / "coefficients.f32").unlink(missing_ok=True)  # a version-1 export's
    codes, first = bs.blocks(basis)
    _write_gz(data / "planes.bin.gz", codes.astype(codes.dtype.newbyteorder("<")).tobytes())
    coef = [t.coefficients.astype("<f4").ravel() for t in basis.tiles]
    _write_gz(data / "coefficients.f32.gz", np.concatenate(coef).tobytes())
    coef_at = np.concatenate([[0], np.cumsum([len(c) for c in coef])[:-1]]).astype(int)
    tile_entries = [{"y": t.y, "x": t.x, "height": t.shape[0], "width": t.shape[1],
                     "planes": t.n_planes, "block": int(f), "coefficients": int(c)}
                    for t, f, c in zip(basis.tiles, first, coef_at, strict=True)]
    maps = []
    for env, name, spec in zip(envs, names, specs, strict=True):
        ll = viewer_latlong(env)
        _write_gz(data / "maps" / f"{name}.f32.gz", ll.astype("<f4").tobytes())
        th = max(THUMB_WIDTH // 2, 1)
        import cv2

        small = cv2.resize(ll, (2 * th, th), interpolation=cv2.INTER_AREA)
        write_png(data / "maps" / f"{name}.png", _display(small, None, "filmic"))
        maps.append({"name": name, "source": spec, "file": f"maps/{name}.f32.gz",
                     "thumbnail": f"maps/{name}.png", "height": int(ll.shape[0]),
                     "width": int(ll.shape[1])})
    photo_entries = []
    for j, img in enumerate(photos):
        unit = img / np.float32(irr[j]) if irr is not None else img
        rel = f"photos/{j:04d}.jpg"
        write_jpeg(data / rel, _display(unit, 0.0), quality=90)
        photo_entries.append({"name": lt.images[j], "file": rel})
    write_png(data / "hemisphere.png", coverage_disc(lt.directions))
    h, w = basis.shape
    meta = {
        "format": FORMAT_NAME, "version": FORMAT_VERSION,
        "capture": capture.name if getattr(capture, "name", None) else capture.root.name,
        "width": w, "height": h, "source_size": [field.width, field.height],
        "components": basis.n_components, "mean_planes": basis.mean_planes,
        "bits": basis.bits, "energy_kept": bs.energy_kept(basis),
        "grid": list(basis.grid), "tile_size": list(basis.tile_shape),
        "slices": int(codes.shape[0]), "tiles": tile_entries,
        "planes": "planes.bin.gz", "coefficients": "coefficients.f32.gz",
        "filter": method, "domain": domain,
        "lights": cv.normalize(lt.directions).tolist(),
        "irradiance": None if irr is None else [float(e) for e in irr],
        "photos": photo_entries, "maps": maps, "hemisphere": "hemisphere.png",
        "triangulation": _triangulation(lt.directions) if method == "linear" else None,
        "inputs": key,
    }
    _copy_static(out)
    write_json_atomic(data / "viewer.json", meta)  # last: its key marks the export complete
    return ExportResult(out, folder_size(out), time.perf_counter() - t0, basis, names)


def latlong_from_export(folder: str | os.PathLike[str], name: str) -> EnvMap:
    """The map `name` of an export as the page sees it (for tests and benchmarks)."""
    from ffls.files import read_json

    meta = read_json(Path(folder) / DATA_DIR / "viewer.json")
    entry = next((m for m in meta["maps"] if m["name"] == name), None)
    if entry is None:
        raise FflsError(f"no map named {name!r} in the export", folder)
    raw = gzip.decompress((Path(folder) / DATA_DIR / entry["file"]).read_bytes())
    px = np.frombuffer(raw, dtype="<f4").reshape(entry["height"], entry["width"], 3)
    return envmap_from_array(px.astype(np.float32), "latlong", source=name)
