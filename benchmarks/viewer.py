"""The viewer (issue 13): basis error, page against ``ffls relight``, frame rate, size, start-up.

Subcommands (each prints a table):

``basis CAPTURE``
    Relative RMSE in linear light of the basis relight (`ffls.viewer.basis.basis_relight`, what
    the shader computes) against the full-field relight, under the five procedural maps at
    rotations 0°, 90°, 200°: one global basis (1 tile) of K = 8, 16, 32, 64 planes of 8 bits (and
    16 bits at K = 32 and 64), then tiled bases (K planes a pixel on average, shared out among
    the tiles) over K and the number of tiles; the share of the field's energy kept; and, for
    the global rows, as the colour trade-off, the same error (before quantisation) of one basis
    per channel with K/3 planes each.
``page CAPTURE``
    For each ``--variants K:TILES:BITS`` an export (time, MB), then in one headless Chromium
    (software WebGL2): time to the first frame, and the frame rate while turning the map — each
    frame's weights, per-tile coefficients, draws and a 1-pixel ``readPixels`` finished before
    the next counts — in ``--rounds`` rounds that take the variants in turn (interleaved, so a
    change of the machine's load hits all alike), with each variant's frame rate as a ratio to
    the first's, round by round.  ``--match``: the canvas of the first variant against ``ffls
    relight … -o x.png`` (every map × 0°, 90°, 200°, linear light after decoding both sRGB
    images).  ``--upscale F`` resizes the photos by F first (1 MP from 512 × 384 with 2.25).
    The 1-minute load average is printed before and after.
``startup CAPTURE``
    Seconds from starting ``ffls view CAPTURE`` to the page's first frame, with no export yet
    (compress + serve) and with the export current (serve only).

Run: ``.venv/bin/python benchmarks/viewer.py basis demo-out/capture`` etc. (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ffls.capture.manifest import load_capture
from ffls.display import auto_exposure_ev
from ffls.files import read_json
from ffls.relight import envmap as em
from ffls.relight.combine import load_lights, photo_weights, relight_field
from ffls.relight.field import build_field, field_from_images
from ffls.viewer import basis as bs

ROTATIONS = (0.0, 90.0, 200.0)


def truth_lights(root) -> None:
    """Write ``lights.json`` from a virtual capture's ``truth.json`` when it has none (the frame
    rate does not depend on how the directions were found; skips ``ffls lights``)."""
    from ffls import conventions as cv
    from ffls.lights.lightsfile import LightEntry, LightsData, write_lights_json
    from ffls.truth import read_truth

    root = Path(root)
    if (root / "lights.json").exists() or not (root / "truth.json").exists():
        return
    t = read_truth(root)
    stage = cv.StageFrame(np.asarray(t["stage"]["origin"]), np.asarray(t["stage"]["axes"]))
    entries = [LightEntry(image=e["image"], direction=np.asarray(e["direction_stage"]),
                          irradiance=float(e["irradiance"])) for e in t["lights"]]
    write_lights_json(root / "lights.json", LightsData(stage=stage, entries=entries))
    print(f"wrote {root / 'lights.json'} from truth.json", file=sys.stderr)


def _maps():
    return {n: em.load_envmap(f"procedural:{n}") for n in em.PROCEDURAL_NAMES}


def _photos(cap):
    lt = load_lights(cap)
    field = build_field(cap)
    idx = field.index_of(lt.images)
    return lt, np.stack([field.photo(int(i)) for i in idx])


def _weights(lt, envs):
    irr = lt.irradiance
    n = len(lt.images)
    return photo_weights(n, np.arange(n), lt.directions, envs, irr)


_SVD: dict = {}


def _truncated(a, k, key):
    if key not in _SVD:  # one decomposition per matrix, truncated for every K
        _SVD[key] = np.linalg.svd(a, full_matrices=False)
    u, s, vt = _SVD[key]
    return (u[:, :k] * s[:k]) @ vt[:k]


def float_errors(photos, k, weights, refs):
    """Relative RMSEs, before quantisation, of the joint basis of k planes (ffls's) and of
    three per-channel bases of k // 3 planes each (the same number of planes in all)."""
    n, h, w, _ = photos.shape
    joint = _truncated(bs.photo_matrix(photos).astype(np.float64), k, "joint")
    joint = joint.reshape(n, 3, h * w)
    out_j = np.einsum("mic,icp->mpc", weights, joint).reshape(refs.shape)
    out_c = np.zeros_like(refs)
    for c in range(3):
        approx = _truncated(photos[..., c].reshape(n, -1).astype(np.float64), max(k // 3, 1), c)
        out_c[..., c] = np.einsum("mi,ip->mp", weights[:, :, c], approx).reshape(-1, h, w)
    return ([bs.relative_rmse(o, r) for o, r in zip(out_j, refs, strict=True)],
            [bs.relative_rmse(o, r) for o, r in zip(out_c, refs, strict=True)])


GLOBAL_ROWS = [(8, 1, 8), (16, 1, 8), (32, 1, 8), (64, 1, 8), (32, 1, 16), (64, 1, 16)]
TILED_ROWS = [(8, 80, 8), (12, 80, 8), (16, 80, 8), (24, 80, 8), (32, 80, 8), (16, 80, 16),
              (16, 20, 8), (16, 40, 8), (16, 120, 8)]


def run_basis(args) -> None:
    if args.truth_lights:
        truth_lights(args.capture)
    cap = load_capture(args.capture)
    lt, photos = _photos(cap)
    photos = bs.resize_photos(photos, args.max_size)
    envs = [e.rotated(r) for e in _maps().values() for r in ROTATIONS]
    names = [n for n in _maps() for _ in ROTATIONS]
    w = _weights(lt, envs)  # (M, N, 3)
    field = field_from_images(photos)
    refs = np.stack([relight_field(field, wi) for wi in w]).astype(np.float64)
    print(f"capture {args.capture}: {len(photos)} photos, {photos.shape[2]}×{photos.shape[1]}, "
          f"{len(envs)} map × rotation views; load {os.getloadavg()[0]:.1f}")
    print(f"{'tiles':>5} {'K':>3} {'bits':>4} {'mean':>5} {'max':>4} {'fit s':>6} "
          f"{'energy kept':>11} {'median %':>9} {'max %':>6} {'float: joint %':>14} "
          f"{'per-channel K/3 %':>17}  per map (median %)")
    rows = GLOBAL_ROWS + TILED_ROWS if not args.rows else [
        tuple(int(v) for v in r.split(":")) for r in args.rows]
    for k, tiles, bits in rows:
        t = time.perf_counter()
        b = bs.fit_basis(photos, k, bits, tiles)
        fit = time.perf_counter() - t
        errs = [bs.relative_rmse(bs.basis_relight(b, wi), r) for wi, r in zip(w, refs,
                                                                                 strict=True)]
        fj, fc = (float_errors(photos, k, w, refs) if bits == 8 and tiles == 1 and args.float
                  else ([np.nan], [np.nan]))
        by_map = {n: [e for e, m in zip(errs, names, strict=True) if m == n] for n in names}
        per = " ".join(f"{n[:4]} {100 * statistics.median(e):.2f}" for n, e in by_map.items())
        print(f"{len(b.tiles):>5} {k:>3} {bits:>4} {b.mean_planes:>5.1f} {b.max_planes:>4} "
              f"{fit:>6.1f} {bs.energy_kept(b):>11.6f} {100 * statistics.median(errs):>9.2f} "
              f"{100 * max(errs):>6.2f} {100 * statistics.median(fj):>14.2f} "
              f"{100 * statistics.median(fc):>17.2f}  {per}", flush=True)


def _serve_page(folder):
    from ffls.viewer import headless
    from ffls.viewer.server import serve_in_thread

    why = headless.unavailable()
    if why:
        sys.exit(f"viewer benchmark: {why}")
    return serve_in_thread(folder)


def _variant(text: str) -> tuple[int, int, int]:
    k, tiles, bits = (text.split(":") + ["", ""])[:3]
    return int(k), int(tiles or bs.DEFAULT_TILES), int(bits or 8)


def run_page(args) -> None:
    from ffls.cli.main import main
    from ffls.display import srgb_to_linear
    from ffls.imaging.codec import read_image
    from ffls.viewer import headless
    from ffls.viewer.export import export_viewer

    truth_lights(args.capture)
    cap = load_capture(args.capture)
    field = None
    if args.upscale != 1.0:
        import cv2

        lt = load_lights(cap)
        f0 = build_field(cap)
        size = (round(f0.width * args.upscale), round(f0.height * args.upscale))
        imgs = [cv2.resize(f0.photo(int(i)), size, interpolation=cv2.INTER_LINEAR)
                for i in f0.index_of(lt.images)]
        field = field_from_images(imgs, names=lt.images)
        del imgs
    variants = [_variant(v) for v in args.variants]
    tmp = Path(tempfile.mkdtemp(prefix="ffls-viewer-bench-"))
    servers = []
    try:
        exports = []
        keep = Path(args.exports) if args.exports else tmp
        for k, tiles, bits in variants:
            folder = keep / f"k{k}-t{tiles}-b{bits}-x{args.upscale:g}"
            t = time.perf_counter()
            res = (_reuse(folder) if args.exports and (folder / "data" / "viewer.json").is_file()
                   else None)
            if res is None:
                res = export_viewer(cap, folder, components=k, tiles=tiles, bits=bits,
                                    field=field)
            exports.append((res, time.perf_counter() - t if res.seconds else float("nan")))
        servers = [_serve_page(res.folder) for res, _ in exports]
        load0 = os.getloadavg()[0]
        runs: list[list[dict]] = [[] for _ in variants]
        first: list[list[float]] = [[] for _ in variants]
        match = None
        with headless.browser() as page:
            for _ in range(args.rounds):
                for j, (_, url) in enumerate(servers):
                    t = time.perf_counter()
                    headless.open_view(page, url + "index.html?map=windows")
                    first[j].append(time.perf_counter() - t)
                    page.evaluate("window.ffls.bench(5, 3)")  # warm-up: the programs compile
                    runs[j].append(page.evaluate(f"window.ffls.bench({args.frames}, 3)"))
            if args.match and field is None:
                match = _match(page, servers[0][1], cap, tmp, main, read_image, srgb_to_linear)
        load1 = os.getloadavg()[0]
        h, w = exports[0][0].basis.shape
        print(f"capture {args.capture}: {w}×{h} in the viewer, "
              f"{len(load_lights(cap).images)} photos; {args.rounds} interleaved rounds of "
              f"{args.frames} frames; 1-minute load {load0:.1f} before, {load1:.1f} after")
        print(f"{'K':>3} {'tiles':>5} {'bits':>4} {'mean':>5} {'export s':>8} {'MB':>6} "
              f"{'first frame s':>13} {'fps':>6} {'ratio':>6} {'weights ms':>10} "
              f"{'coef ms':>7} {'draw ms':>8}")
        for j, ((k, _, bits), (res, export_s)) in enumerate(zip(variants, exports,
                                                                   strict=True)):
            med = {key: statistics.median(r[key] for r in runs[j])
                   for key in ("fps", "weights_ms", "coef_ms", "draw_ms")}
            ratio = statistics.median(a["fps"] / b["fps"] for a, b in zip(runs[j], runs[0],
                                                                          strict=True))
            print(f"{k:>3} {len(res.basis.tiles):>5} {bits:>4} {res.basis.mean_planes:>5.1f} "
                  f"{export_s:>8.1f} {res.n_bytes / 1e6:>6.2f} "
                  f"{statistics.median(first[j]):>13.2f} {med['fps']:>6.1f} {ratio:>6.2f} "
                  f"{med['weights_ms']:>10.2f} {med['coef_ms']:>7.2f} {med['draw_ms']:>8.2f}")
        if match:
            k, tiles, bits = variants[0]
            print(f"\npage vs ffls relight, K = {k}, {tiles} tiles, {bits} bits "
                  "(relative RMSE %, linear light):")
            print(f"{'map':>10} " + " ".join(f"{r:>6g}°" for r in ROTATIONS))
            for name, errs in match.items():
                print(f"{name:>10} " + " ".join(f"{100 * e:>7.2f}" for e in errs))
    finally:
        for server, _ in servers:
            server.shutdown()
            server.server_close()
        shutil.rmtree(tmp, ignore_errors=True)


def _reuse(folder):
    """An `ExportResult` for an export kept from an earlier run (``--exports``), with what the
    table needs of its basis (from its ``viewer.json``); its export time is unknown."""
    from types import SimpleNamespace

    from ffls.viewer.export import ExportResult, folder_size

    meta = read_json(folder / "data" / "viewer.json")
    basis = SimpleNamespace(shape=(meta["height"], meta["width"]), tiles=meta["tiles"],
                            mean_planes=meta["mean_planes"])
    return ExportResult(folder, folder_size(folder), 0.0, basis, [m["name"] for m in meta["maps"]])


def _match(page, url, cap, tmp, main, read_image, srgb_to_linear):
    from ffls.relight.combine import relight_capture
    from ffls.viewer import headless

    out = {}
    field = build_field(cap)
    for name in em.PROCEDURAL_NAMES:
        ref = relight_capture(cap, envmaps=em.load_envmap(f"procedural:{name}"),
                              field=field).images[0]
        ev = float(np.round(auto_exposure_ev(ref)))
        errs = []
        for rot in ROTATIONS:
            png = tmp / f"{name}-{rot:g}.png"
            main(["-q", "relight", str(cap.root), "--envmap", f"procedural:{name}", "--rotate",
                  f"{rot:g}", "--exposure", f"{ev:g}", "-o", str(png)])
            want = srgb_to_linear(read_image(png).pixels / np.float32(255)).astype(np.float64)
            headless.open_view(page, url + f"index.html?map={name}&rotate={rot:g}"
                                            f"&exposure={ev:g}")
            got = srgb_to_linear(headless.read_canvas(page) / np.float32(255)).astype(np.float64)
            errs.append(bs.relative_rmse(got, want))
        out[name] = errs
    return out


def run_startup(args) -> None:
    from ffls.viewer import headless
    from ffls.viewer.export import DEFAULT_FOLDER

    why = headless.unavailable()
    if why:
        sys.exit(f"viewer benchmark: {why}")
    cap = load_capture(args.capture)
    folder = cap.root / DEFAULT_FOLDER
    src = Path(__file__).resolve().parents[1] / "src"
    env = dict(os.environ, PYTHONPATH=f"{src}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    print(f"{'export':>10} {'to URL s':>9} {'to first frame s':>17}")
    for label, fresh in (("none yet", True), ("current", False)):
        if fresh and folder.exists():
            shutil.rmtree(folder)
        with headless.browser() as page:
            t = time.perf_counter()
            proc = subprocess.Popen([sys.executable, "-m", "ffls.cli.main", "-q", "view",
                                     str(cap.root)], stdout=subprocess.PIPE, text=True, env=env)
            try:
                url = proc.stdout.readline().strip()
                t_url = time.perf_counter() - t
                headless.open_view(page, url + "index.html")
                t_frame = time.perf_counter() - t
            finally:
                proc.terminate()
                proc.wait(timeout=20)
        print(f"{label:>10} {t_url:>9.2f} {t_frame:>17.2f}")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("basis")
    b.add_argument("capture")
    b.add_argument("--max-size", type=int, default=bs.DEFAULT_MAX_PIXELS)
    b.add_argument("--truth-lights", action="store_true",
                   help="use truth.json's directions when there is no lights.json")
    b.add_argument("--rows", nargs="+", metavar="K:TILES:BITS",
                   help="the bases to measure (default: the table of docs/benchmarks.md)")
    b.add_argument("--float", action="store_true",
                   help="also the float errors of the global rows (joint and per-channel SVD)")
    g = sub.add_parser("page")
    g.add_argument("capture")
    g.add_argument("--variants", nargs="+", metavar="K[:TILES[:BITS]]",
                   default=[f"{bs.DEFAULT_COMPONENTS}:{bs.DEFAULT_TILES}:8"],
                   help="bases to compare: planes a pixel, tiles, bits (default: the default)")
    g.add_argument("--frames", type=int, default=30)
    g.add_argument("--rounds", type=int, default=3)
    g.add_argument("--upscale", type=float, default=1.0)
    g.add_argument("--match", action="store_true", help="also compare with ffls relight")
    g.add_argument("--exports", default=None, metavar="DIR",
                   help="keep the exports in DIR and reuse them in later runs (so that the "
                        "machine is quiet when the frames are timed)")
    s = sub.add_parser("startup")
    s.add_argument("capture")
    args = p.parse_args(argv)
    {"basis": run_basis, "page": run_page, "startup": run_startup}[args.cmd](args)


if __name__ == "__main__":
    main()
