"""Assemble ``report.html`` for a capture from the pipeline's outputs.

The report reads what the stages wrote — ``ffls.toml``, ``lights.json`` (`ffls.lights.lightsfile`),
``truth.json`` of a virtual capture — and takes the relit images it is given (`RelitResult`,
`SubsetResult`, made by `ffls.report.relit` or by the demo).  It estimates nothing: coverage comes
from `ffls.lights.coverage`, the hemisphere, Voronoi and resampled-map discs from `ffls.relight`,
sphere outlines from `ffls.lights.silhouette`.  What it computes itself is only for display:
exposures, thumbnails, binned error tables (the paper's table 1) and image differences against
the truth.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ffls.capture.manifest import Capture, load_capture
from ffls.conventions import angle_between_deg, angles_from_direction
from ffls.errors import FflsError
from ffls.progress import ProgressCallback
from ffls.report import figures as fg
from ffls.report.html import Link, Picture, Row, Section, Table, Text, write_report

REPORT_NAME = "report.html"
# Contact-sheet tiles (evenly spaced; rejected photos are always shown) and photos averaged
# for the overview: each is a full decode, so a 500-photo capture of 24 Mpx JPEGs stays quick.
MAX_SHEET_PHOTOS = 160
MEAN_PHOTOS = 24


@dataclass
class RelitResult:
    """One light map and the capture relit under it (a pair of the paper's figure 11).

    Attributes
    ----------
    name : str — label of the map (e.g. ``"artificial"`` or a file name).
    env : ffls.relight.envmap.EnvMap — the light map, stage frame.
    image : (H, W, 3) float32 — the relit image, linear radiance.
    truth : (H, W, 3) float32 or None — a ground-truth render under the same map (virtual
        captures: ``truth.json`` ``envmaps[].image``).
    n_photos : int or None — photos combined.
    path : Path or None — where the relit image was written.
    """

    name: str
    env: Any
    image: NDArray[np.float32]
    truth: NDArray[np.float32] | None = None
    n_photos: int | None = None
    path: Path | None = None


@dataclass
class SubsetResult:
    """The paper's figure 9: relit with a random subset of the photos against all of them.

    Attributes
    ----------
    name : str — the light map's label.
    env : EnvMap
    subset_image, full_image : (H, W, 3) float32 — linear radiance.
    subset_directions : (n, 3) float — the subset's light directions, stage frame.
    full_directions : (N, 3) float — all accepted light directions, stage frame.
    truth : (H, W, 3) float32 or None — ground truth under the same map.
    """

    name: str
    env: Any
    subset_image: NDArray[np.float32]
    full_image: NDArray[np.float32]
    subset_directions: NDArray[np.float64]
    full_directions: NDArray[np.float64]
    truth: NDArray[np.float32] | None = None


@dataclass
class ReportInputs:
    """Everything a report shows (see `gather_inputs`)."""

    capture: Capture
    lights: Any | None = None  # ffls.lights.lightsfile.LightsData
    truth: dict | None = None
    relit: list[RelitResult] = field(default_factory=list)
    subset: SubsetResult | None = None
    timings: list[tuple[str, float]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    composites: list[Any] = field(default_factory=list)  # ffls.report.composite.CompositeShown


# --------------------------------------------------------------------------------------------
# Display-only measures
# --------------------------------------------------------------------------------------------


def relative_rmse(image: NDArray, reference: NDArray) -> float:
    """‖image − reference‖₂ / ‖reference‖₂ over all pixels and channels (display measure)."""
    a = np.asarray(image, dtype=np.float64)
    b = np.asarray(reference, dtype=np.float64)
    if a.shape != b.shape:
        return float("nan")
    ok = np.isfinite(a) & np.isfinite(b)
    den = float(np.sqrt(np.sum(b[ok] ** 2)))
    return float(np.sqrt(np.sum((a[ok] - b[ok]) ** 2)) / den) if den > 0 else float("nan")


def env_disc_picture(env: Any, size: int = 160, scale: float | None = None
                     ) -> NDArray[np.uint8]:
    """The upper hemisphere of a light map on the equal-area disc (paper figure 6 right).

    The disc is `ffls.relight.hemisphere_disc`; only the display exposure is chosen here.

    Returns
    -------
    (size, size, 3) uint8 — white outside the disc.
    """
    from ffls.relight.figures import hemisphere_disc

    rad = hemisphere_disc(env, size)
    inside = _disc_mask(size)
    pic = fg.tonemap(rad, fg.display_scale(rad[inside][None]) if scale is None else scale)
    pic[~inside] = 255
    return pic


def _disc_mask(size: int) -> NDArray[np.bool_]:
    c = (np.arange(size) + 0.5) / size * 2 - 1
    return c[None, :] ** 2 + c[:, None] ** 2 <= 1.0


def voronoi_pictures(directions: NDArray, env: Any, size: int = 240
                     ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """Figure 8: the map's hemisphere with the angular Voronoi cells, and the resampled map.

    Both come from `ffls.relight` (`voronoi_disc`, `resampled_disc`), shown at one exposure.

    Returns
    -------
    cells, resampled : (size, size, 3) uint8 each, white outside the disc.
    """
    from ffls import display
    from ffls.relight import figures as relight_figures

    ev = display.auto_exposure_ev(relight_figures.hemisphere_disc(env, size)[_disc_mask(size)])
    cells = relight_figures.voronoi_disc(env, directions, size, ev)
    res = display.to_display(relight_figures.resampled_disc(env, directions, size), ev, "filmic")
    outside = ~_disc_mask(size)
    cells[outside] = 255
    res[outside] = 255
    return cells, res


def direction_errors(lights: Any, truth: dict) -> dict[str, NDArray]:
    """Angular error of each accepted photo's light against ``truth.json`` (camera frame).

    Compared in the camera frame, the error measures the estimator alone, independent of how
    well the stage frame itself was recovered (that is reported separately, `stage_tilt_deg`).

    Returns
    -------
    dict with ``images`` (list), ``error_deg`` (M,), ``theta_deg`` (M,), ``phi_deg`` (M,) — the
    true direction's table-1 angles — and ``truth_stage`` (M, 3).
    """
    by_image = {t["image"]: t for t in truth.get("lights", [])}
    names, err, dirs = [], [], []
    for e in lights.entries:
        t = by_image.get(e.image)
        if t is None or not e.ok or e.direction_camera is None:
            continue
        names.append(e.image)
        err.append(float(angle_between_deg(e.direction_camera, t["direction_camera"])))
        dirs.append(t["direction_stage"])
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    theta, phi = angles_from_direction(d) if len(d) else (np.zeros(0), np.zeros(0))
    return {"images": names, "error_deg": np.asarray(err), "theta_deg": theta, "phi_deg": phi,
            "truth_stage": d}


def stage_tilt_deg(lights: Any, truth: dict) -> float | None:
    """Angle between the estimated and the true stage up axis (degrees), if both are known."""
    if lights is None or lights.stage is None or "stage" not in truth:
        return None
    true_z = np.asarray(truth["stage"]["axes"], dtype=np.float64)[2]
    return float(angle_between_deg(lights.stage.axes_camera[2], true_z))


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


def _fmt(x: float | None, digits: int = 2, unit: str = "") -> str:
    if x is None or not np.isfinite(x):
        return "–"
    return f"{x:.{digits}f}{unit}"


def _display_width(image: NDArray) -> int | None:
    """CSS width that enlarges a small image to at least 320 px (None: natural size)."""
    w = int(image.shape[1])
    return None if w >= 320 else 320


def _load_display(capture: Capture, path: Path) -> NDArray[np.float32] | None:
    from ffls.imaging.linear import load_radiance

    try:
        return load_radiance(path, capture.camera.response).radiance
    except (FflsError, ValueError):
        return None


def _entries_by_image(lights: Any) -> dict[str, Any]:
    return {} if lights is None else {e.image: e for e in lights.entries}


def summary_section(inp: ReportInputs) -> Section:
    cap = inp.capture
    rows: list[tuple[str, str]] = [("capture", str(cap.root)),
                                   ("photos", str(len(cap.images)))]
    if cap.camera.width and cap.camera.height:
        rows.append(("image size", f"{cap.camera.width} × {cap.camera.height} px"))
    if inp.lights is not None:
        ok = sum(e.ok for e in inp.lights.entries)
        rows.append(("light directions", f"{ok} used, {len(inp.lights.entries) - ok} rejected"))
        rows.append(("spheres", str(len(inp.lights.spheres))))
    if inp.truth is not None:
        rows.append(("ground truth", f"virtual capture ({inp.truth.get('variant', '?')}, "
                                     f"{inp.truth.get('spp', '?')} spp)"))
    total = sum(s for _, s in inp.timings)
    if inp.timings:
        rows.append(("total time", f"{total:.1f} s"))
    blocks: list = [Table((), tuple(rows))]
    blocks += [Text(n, "warning") for n in inp.notes]
    return Section("summary", "Summary", blocks)


def overview_section(inp: ReportInputs, progress: ProgressCallback | None = None) -> Section:
    """Capture overview: a mean photo with the detected spheres, and every photo as a tile."""
    from ffls.lights.silhouette import silhouette_outline

    cap = inp.capture
    blocks: list = []
    entries = _entries_by_image(inp.lights)
    photos = list(cap.images)
    rejected = {n for n, e in entries.items() if not e.ok}
    names = [cap.relative_name(p) for p in photos]
    keep = list(range(len(photos)))
    if len(keep) > MAX_SHEET_PHOTOS:
        step = len(keep) / MAX_SHEET_PHOTOS
        chosen = {int(k * step) for k in range(MAX_SHEET_PHOTOS)}
        keep = sorted(chosen | {i for i, n in enumerate(names) if n in rejected})
    thumbs: list[NDArray[np.uint8] | None] = []
    linear: list[NDArray[np.float32] | None] = []
    n_loads = len(keep) + min(MEAN_PHOTOS, len(photos))
    for k, i in enumerate(keep):
        img = _load_display(cap, photos[i])
        linear.append(None if img is None else fg.thumbnail(img, 64))
        if progress:
            progress(k + 1, n_loads)
    shapes = [t.shape for t in linear if t is not None]
    common = max(set(shapes), key=shapes.count) if shapes else None
    ok_thumbs = [t for t in linear if t is not None and t.shape == common]
    scale = fg.display_scale(np.concatenate([t.reshape(-1, 3) for t in ok_thumbs])[None]) \
        if ok_thumbs else 1.0
    for t in linear:
        thumbs.append(None if t is None or t.shape != common else fg.tonemap(t, scale))

    # The mean of evenly spaced accepted photos lights the object from everywhere at once.
    sphere_photos = list(cap.photos_for_spheres)
    usable = [i for i, n in enumerate(names) if n not in rejected]
    pick = [usable[int(k * len(usable) / MEAN_PHOTOS)]
            for k in range(min(MEAN_PHOTOS, len(usable)))]
    acc = None
    count = 0
    for k, i in enumerate(pick):
        img = _load_display(cap, sphere_photos[i])
        if progress:
            progress(len(keep) + k + 1, n_loads)
        if img is None or (acc is not None and img.shape != acc.shape):
            continue
        acc = img.astype(np.float64) if acc is None else acc + img
        count += 1
    if acc is not None:
        mean = (acc / count).astype(np.float32)
        outlines, labels = [], []
        spheres = [] if inp.lights is None else inp.lights.spheres
        for k, s in enumerate(spheres):
            try:
                outlines.append(silhouette_outline(s.center, s.radius, cap.camera.K,
                                                   cap.camera.distortion))
                labels.append(str(k + 1))
            except ValueError:
                continue
        not_spheres = _rejected_candidates(inp.lights)
        marks = [(*c["circle_px"], f"✗ {c.get('evidence') or ''}") for c in not_spheres]
        note = (f"; dashed red: the {len(marks)} candidates that are not spheres, with the "
                "evidence they lack" if marks else "")
        blocks.append(Picture("overview", fg.overview_figure(fg.tonemap(mean), outlines, labels,
                                                             rejected=marks),
                              f"Mean of {count} photos with the {len(outlines)} detected "
                              f"spheres outlined (their exact perspective silhouettes){note}."))
    if inp.lights is not None and inp.lights.spheres:
        rows = []
        for k, s in enumerate(inp.lights.spheres):
            c = s.center
            rows.append((str(k + 1), f"{c[0]:.4f}, {c[1]:.4f}, {c[2]:.4f}",
                         f"{s.radius:.4g}", _fmt(s.edge_residual_px, 3)))
        blocks.append(Table(("sphere", "centre (camera frame)", "radius", "edge residual (px)"),
                            tuple(rows), "Fitted spheres (lights.json)."))
        rows = [(f"{c['circle_px'][0]:.0f}, {c['circle_px'][1]:.0f}",
                 f"{c['circle_px'][2]:.1f}", str(c.get("evidence") or ""), str(c["reason"]))
                for c in _rejected_candidates(inp.lights)]
        if rows:
            blocks.append(Table(("circle centre (px)", "radius (px)", "lacks", "reason"),
                                tuple(rows), "Candidates not taken for spheres (lights.json "
                                "candidates)."))
    elif inp.lights is None:
        blocks.append(Text("No lights.json yet: run `ffls lights` to detect the spheres and "
                           "estimate the light directions.", "warning"))
    if thumbs:
        flagged = [names[i] in rejected or thumbs[k] is None for k, i in enumerate(keep)]
        sheet = fg.contact_sheet(thumbs, flagged, columns=16)
        shown = "all" if len(keep) == len(photos) else f"{len(keep)} of {len(photos)}"
        blocks.append(Picture("photos", fg.png_bytes(sheet),
                              f"The photos ({shown}, in capture order, one exposure); rejected "
                              "or unreadable ones are framed red."))
    return Section("overview", "Capture overview", blocks)


def _rejected_candidates(lights) -> list[dict]:
    """The ``candidates`` of ``lights.json`` that are not spheres (with a reason)."""
    if lights is None:
        return []
    cands = lights.extra.get("candidates") or []
    return [c for c in cands if isinstance(c, dict) and c.get("reason")
            and isinstance(c.get("circle_px"), list) and len(c["circle_px"]) == 3]


def lights_section(inp: ReportInputs) -> Section:
    """The hemisphere of light directions, coverage, and the rejected photos with reasons."""
    from ffls.lights.coverage import largest_empty_cap, uncovered_fraction

    lights = inp.lights
    if lights is None:
        return Section("lights", "Light directions",
                       [Text("No lights.json: light directions not estimated yet.", "warning")])
    _, accepted, _ = lights.accepted()
    rej = [e for e in lights.entries if not e.ok]
    rej_dirs = np.array([e.direction for e in rej if e.direction is not None]).reshape(-1, 3)
    blocks: list = []
    cap = None
    if len(accepted):
        cap = largest_empty_cap(accepted, domain="upper")
        frac = uncovered_fraction(accepted, 15.0)
    blocks.append(Picture("hemisphere", fg.hemisphere_figure(accepted, rej_dirs, cap),
                          "Estimated light directions on the equal-area disc (seen from above, "
                          "camera at the bottom); red crosses are rejected photos, the dashed "
                          "circle the largest cap no light fell in."))
    if cap is not None:
        theta, phi = angles_from_direction(cap[0])
        blocks.append(Table(
            ("coverage", "value"),
            (("photos used", str(len(accepted))),
             ("largest empty cap", f"{cap[1]:.1f}° around θ = {float(theta):.0f}°, "
                                   f"φ = {float(phi):.0f}°"),
             ("hemisphere farther than 15° from every light", f"{100 * frac:.1f} %")),
            "A large empty cap means light from there is borrowed from distant photos: shoot "
            "more photos with the light in that direction."))
    if rej:
        reasons: dict[str, int] = {}
        for e in rej:
            reasons[e.reason or "no reason given"] = reasons.get(e.reason or "no reason given",
                                                                 0) + 1
        blocks.append(Table(("photo", "reason"),
                            tuple((e.image, e.reason or "no reason given") for e in rej),
                            f"{len(rej)} rejected photo(s); they are left out of relighting."))
    else:
        blocks.append(Text("No photo was rejected."))
    return Section("lights", "Light directions and coverage", blocks)


def truth_section(inp: ReportInputs) -> Section | None:
    """Angular errors against ``truth.json`` laid out like the paper's table 1."""
    if inp.truth is None or inp.lights is None:
        return None
    errs = direction_errors(inp.lights, inp.truth)
    e = errs["error_deg"]
    blocks: list = []
    if e.size == 0:
        return Section("errors", "Light direction errors",
                       [Text("No accepted photo matches truth.json.", "warning")])
    tilt = stage_tilt_deg(inp.lights, inp.truth)
    blocks.append(Table(
        ("angular error", "degrees"),
        (("median", _fmt(float(np.median(e)))), ("mean", _fmt(float(np.mean(e)))),
         ("95th percentile", _fmt(float(np.percentile(e, 95)))), ("max", _fmt(float(e.max()))),
         ("stage up axis vs truth", _fmt(tilt, 3))),
        f"{e.size} photos: angle between the estimated and the true light direction (camera "
        "frame). The paper reports ≤ 1° for distant lights and 3–4° for its area light "
        "(table 1), ≤ 7° on real photos."))
    blocks.append(Picture("errors", fg.error_disc_figure(errs["truth_stage"], e)))
    thetas, phis, mean, count = fg.error_table(errs["theta_deg"], errs["phi_deg"], e)
    header = ("φ \\ θ",) + tuple(f"{t:.0f}" for t in thetas)
    rows = []
    for i, p in enumerate(phis):
        if count[i].sum() == 0:
            continue
        rows.append((f"{p:.0f}",) + tuple(
            "–" if count[i, j] == 0 else f"{mean[i, j]:.1f}" for j in range(len(thetas))))
    blocks.append(Table(header, tuple(rows),
                        "Mean error (degrees) binned like the paper's table 1: θ from the "
                        "zenith, φ from the camera direction (folded onto 0–180°)."))
    return Section("errors", "Light direction errors (ground truth)", blocks)


def voronoi_section(inp: ReportInputs) -> Section | None:
    """Figure 7/8: the angular Voronoi cells over a light map, and the resampled map."""
    if inp.lights is None or not inp.relit:
        return None
    _, dirs, _ = inp.lights.accepted()
    if len(dirs) == 0:
        return None
    r = inp.relit[0]
    cells, res = voronoi_pictures(dirs, r.env)
    blocks: list = [Row((Picture("voronoi-cells", fg.png_bytes(cells),
                                 f"'{r.name}': upper hemisphere with the angular Voronoi cells "
                                 f"of the {len(dirs)} light directions (fig. 8 left)."),
                         Picture("voronoi-resampled", fg.png_bytes(res),
                                 "Each cell filled with its mean radiance: the light map as "
                                 "this capture reproduces it (fig. 8 right).")))]
    if inp.subset is not None:
        cells_s, res_s = voronoi_pictures(inp.subset.subset_directions, inp.subset.env)
        n = len(inp.subset.subset_directions)
        blocks.append(Row((Picture("voronoi-cells-subset", fg.png_bytes(cells_s),
                                   f"The cells of a random subset of {n} directions (fig. 7c)."),
                           Picture("voronoi-resampled-subset", fg.png_bytes(res_s),
                                   f"The map as {n} photos reproduce it."))))
    return Section("voronoi", "Angular Voronoi cells", blocks)


def gallery_section(inp: ReportInputs) -> Section | None:
    """Figure 11: each light map (upper hemisphere) beside the capture relit under it."""
    if not inp.relit:
        return None
    blocks: list = []
    table = []
    for r in inp.relit:
        ref = r.truth if r.truth is not None else r.image
        scale = fg.display_scale(ref)
        width = _display_width(r.image)
        disc = env_disc_picture(r.env, size=min(200, max(96, r.image.shape[0])))
        pics = [Picture(f"map-{r.name}", fg.png_bytes(disc), f"light map '{r.name}'"),
                Picture(f"relit-{r.name}", fg.png_bytes(fg.tonemap(r.image, scale)),
                        f"relit from {r.n_photos or '?'} photos", width)]
        if r.truth is not None:
            err = relative_rmse(r.image, r.truth)
            pics.append(Picture(f"truth-{r.name}", fg.png_bytes(fg.tonemap(r.truth, scale)),
                                "ground truth (rendered under the map)", width))
            table.append((r.name, _fmt(100 * err, 1, " %"),
                          _fmt(float(np.sum(r.image, dtype=np.float64)
                                     / np.sum(r.truth, dtype=np.float64)), 3)))
        blocks.append(Row(tuple(pics)))
    if table:
        blocks.append(Table(("light map", "relative RMS error", "energy ratio relit / truth"),
                            tuple(table), "Relit images against renders of the same scene under "
                            "the same maps (same display exposure in each row)."))
    return Section("gallery", "Relit under light maps (figure 11)", blocks)


def subset_section(inp: ReportInputs) -> Section | None:
    """Figure 9: a random subset of the photos against all of them."""
    s = inp.subset
    if s is None:
        return None
    ref = s.truth if s.truth is not None else s.full_image
    scale = fg.display_scale(ref)
    n, total = len(s.subset_directions), len(s.full_directions)
    pics = [Picture("subset", fg.png_bytes(fg.tonemap(s.subset_image, scale)),
                    f"{n} randomly chosen photos", _display_width(s.full_image)),
            Picture("subset-full", fg.png_bytes(fg.tonemap(s.full_image, scale)),
                    f"all {total} photos", _display_width(s.full_image))]
    blocks: list = [Row(tuple(pics))]
    if s.truth is not None:
        blocks.append(Table(
            ("photos", "relative RMS error against the truth"),
            ((str(n), _fmt(100 * relative_rmse(s.subset_image, s.truth), 1, " %")),
             (str(total), _fmt(100 * relative_rmse(s.full_image, s.truth), 1, " %")))))
    blocks.append(Text(f"Light map '{s.name}'. With few photos each Voronoi cell is large, so "
                       "coloured soft shadows and highlights are only coarsely interpolated "
                       "(paper section 7).", "note"))
    return Section("subset", f"{n} photos against {total} (figure 9)", blocks)


def timings_section(inp: ReportInputs) -> Section | None:
    if not inp.timings:
        return None
    return Section("timings", "Timings", [
        Picture("timings", fg.timings_figure(inp.timings)),
        Table(("stage", "seconds"), tuple((n, f"{s:.2f}") for n, s in inp.timings),
              "Wall-clock seconds of each stage in the run that wrote this report; a stage whose "
              "results were already cached takes almost nothing."),
    ])


# --------------------------------------------------------------------------------------------
# Gathering and writing
# --------------------------------------------------------------------------------------------


def viewer_section(inp: ReportInputs, report: Path) -> Section | None:
    """A link to the interactive viewer when ``<capture>/viewer/`` holds an export."""
    from ffls.viewer.export import DEFAULT_FOLDER

    index = inp.capture.root / DEFAULT_FOLDER / "index.html"
    if not index.is_file():
        return None
    href = Path(os.path.relpath(index, report.resolve().parent)).as_posix()
    return Section("viewer", "Interactive viewer", [Link(
        href, "Open the viewer",
        "— relight the capture live: turn the light maps, change exposure, place a single "
        "light, compare with a photo. Its data is fetched over HTTP: run "
        f"'ffls view {inp.capture.root}' to serve it, or host the folder on any web server.")])


def gather_inputs(capture: str | os.PathLike[str] | Capture, lights_path: Path | None = None
                  ) -> ReportInputs:
    """Read the capture, its ``lights.json`` (if any) and ``truth.json`` (if any).

    Raises
    ------
    FflsError — a missing or invalid manifest, or a malformed lights / truth file.
    """
    from ffls.errors import LightsFileError
    from ffls.lights.lightsfile import read_lights

    cap = capture if isinstance(capture, Capture) else load_capture(capture)
    inp = ReportInputs(cap)
    if lights_path is not None and not Path(lights_path).is_file():
        raise LightsFileError("file not found", lights_path)
    lp = lights_path or cap.lights_path
    if Path(lp).is_file():
        inp.lights = read_lights(lp)
    truth_path = cap.root / "truth.json"
    if truth_path.is_file():
        from ffls.truth import read_truth

        inp.truth = read_truth(truth_path)
    return inp


def build_report(inputs: ReportInputs, out: str | os.PathLike[str] | None = None,
                 embed: bool = True, title: str | None = None,
                 progress: ProgressCallback | None = None) -> Path:
    """Draw every section and write the report (default ``<capture>/report.html``).

    Parameters
    ----------
    inputs : ReportInputs — see `gather_inputs`; add relit results and timings before calling.
    out : path, optional — the HTML file.
    embed : bool — pictures inside the HTML as data URIs (one file), else in a folder beside it.
    progress : callable(done, total), optional — per section.

    Returns
    -------
    Path of the written HTML.
    """
    target = Path(out) if out is not None else inputs.capture.root / REPORT_NAME
    t0 = time.perf_counter()
    from ffls.report.composite import composite_section

    builders = [lights_section, truth_section, voronoi_section, gallery_section, subset_section,
                lambda inp: composite_section(inp.composites)]
    # One bar: the photos the overview reads, then one step per section and one for writing.
    loads = min(len(inputs.capture.images), MAX_SHEET_PHOTOS) + min(len(inputs.capture.images),
                                                                     MEAN_PHOTOS)
    total = loads + len(builders) + 1

    def photo_progress(done: int, n: int) -> None:
        if progress:
            progress(min(done, loads), total)

    sections: list[Section] = [overview_section(inputs, photo_progress)]
    for k, build in enumerate(builders):
        s = build(inputs)
        if s is not None:
            sections.append(s)
        if progress:
            progress(loads + k + 1, total)
    inputs.timings = [*inputs.timings, ("report figures", time.perf_counter() - t0)]
    t = timings_section(inputs)
    v = viewer_section(inputs, target)
    sections = [summary_section(inputs)] + ([v] if v else []) + sections + ([t] if t else [])
    name = title or f"ffls report — {inputs.capture.name or inputs.capture.root.name}"
    path = write_report(target, name, sections, embed=embed)
    if progress:
        progress(total, total)
    return path


def relit_gallery_picture(relit: Sequence[RelitResult], height: int = 200,
                          columns: int = 2) -> NDArray[np.uint8]:
    """Figure 11 as one picture (for a README): each map's disc beside its relit result, in a
    grid of `columns` pairs per row.

    Returns
    -------
    (H, W, 3) uint8
    """
    tiles = []
    for r in relit:
        ref = r.truth if r.truth is not None else r.image
        img = fg.tonemap(r.image, fg.display_scale(ref))
        disc = env_disc_picture(r.env, size=height)
        tiles.append(fg.side_by_side([disc, fg.resize_to_height(img, height)], gap=4))
    if not tiles:
        return np.full((height, height, 3), 255, np.uint8)
    rows = [fg.side_by_side(tiles[k:k + columns], gap=16) for k in range(0, len(tiles), columns)]
    width = max(r.shape[1] for r in rows)
    out = np.full((len(rows) * height + 16 * (len(rows) - 1), width, 3), 255, np.uint8)
    for k, row in enumerate(rows):
        out[k * (height + 16): k * (height + 16) + height, : row.shape[1]] = row
    return out
