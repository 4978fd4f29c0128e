"""``ffls view CAPTURE``: relight the capture live in a browser (served on 127.0.0.1), or
``--export DIR`` to write the same viewer as a static folder."""

from __future__ import annotations

import argparse
import sys

from ffls.cli import common

EXAMPLE = ("ffls view out/stage --envmap ../shared/data/envmaps/probes/uffizi.hdr --open    "
           "# or: ffls view out/stage --export site/")


def _positive(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    from ffls.viewer.basis import BITS, DEFAULT_COMPONENTS, DEFAULT_MAX_PIXELS, DEFAULT_TILES

    p = common.add_subcommand(
        sub, "view", help="relight the capture live in the browser (local server or static "
                          "export)", example=EXAMPLE,
        description=(
            "Compress the capture's reflectance field into a low-rank basis (SVD, quantised "
            "planes) and show it in a WebGL2 page that relights it live: the page computes "
            "each map's photo weights as 'ffls relight' does (the same --filter), turns the "
            "map, changes exposure and tone mapping, places a single light on the hemisphere "
            "and compares with a photo. Without --export the viewer is written to "
            "CAPTURE/viewer/ (reused while its inputs are unchanged) and served on 127.0.0.1 "
            "only, read-only, until Ctrl-C; the URL is printed on stdout. Query string: "
            "?map=NAME&rotate=DEG&exposure=EV[&tonemap=T] or ?light=X,Y,Z (stage frame)."),
    )
    p.add_argument("capture", metavar="CAPTURE", help="capture folder (with ffls.toml)")
    p.add_argument("--envmap", action="append", default=[], metavar="FILE",
                   help="a light map as for 'ffls relight' (repeatable); the procedural maps "
                        "are always added")
    p.add_argument("--lights", default=None, metavar="FILE",
                   help="lights.json or .lp to use (default: CAPTURE/lights.json)")
    p.add_argument("--filter", choices=("voronoi", "linear"), default="voronoi",
                   help="how a map is shared among the photos, as 'ffls relight --filter' "
                        "(default: voronoi)")
    p.add_argument("--components", type=_positive, default=DEFAULT_COMPONENTS, metavar="K",
                   help="basis planes a pixel, on average over the tiles (default: "
                        f"{DEFAULT_COMPONENTS})")
    p.add_argument("--tiles", type=_positive, default=DEFAULT_TILES, metavar="N",
                   help="about how many tiles the image is cut into, each with its own basis "
                        f"(1: one global basis; default: {DEFAULT_TILES})")
    p.add_argument("--bits", type=int, choices=BITS, default=8,
                   help="bits per stored plane value (default: 8)")
    p.add_argument("--max-size", type=_positive, default=DEFAULT_MAX_PIXELS, metavar="PIXELS",
                   help="largest viewer image in pixels; larger captures are area-averaged "
                        f"down (default: {DEFAULT_MAX_PIXELS})")
    p.add_argument("--export", default=None, metavar="DIR",
                   help="write the static viewer into DIR and exit (any web server can host "
                        "it)")
    p.add_argument("--port", type=int, default=0, metavar="N",
                   help="port on 127.0.0.1 (default: a free port)")
    p.add_argument("--open", action="store_true", help="open the viewer in the web browser")
    common.add_map_options(p, turn=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ffls.capture.manifest import load_capture
    from ffls.errors import UsageError
    from ffls.viewer.export import DEFAULT_FOLDER, export_viewer, inputs_key, is_current

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be 0–65535, got {args.port}")
    capture = load_capture(args.capture)
    out = Path(args.export) if args.export else capture.root / DEFAULT_FOLDER
    options = dict(envmaps=args.envmap, layout=args.layout, lights=args.lights,
                   components=args.components, bits=args.bits, tiles=args.tiles,
                   max_pixels=args.max_size,
                   method=args.filter, domain="full" if args.full_sphere else "upper",
                   use_irradiance=not args.no_irradiance)
    key = inputs_key(capture, **options)
    if args.export or not is_current(out, key):
        res = export_viewer(capture, out, jobs=common.jobs(args),
                            progress=common.progress(args, "field"), key=key, **options)
        if not args.quiet:
            print(f"ffls view: wrote {out} ({res.n_bytes / 1e6:.1f} MB, "
                  f"{res.basis.n_components} planes, {res.seconds:.1f} s)", file=sys.stderr)
    elif not args.quiet:
        print(f"ffls view: {out} is up to date", file=sys.stderr)
    if args.export:
        return 0
    return _serve(out, args)


def _serve(folder, args: argparse.Namespace) -> int:
    from ffls.viewer.server import HOST, make_server

    try:
        server = make_server(folder, args.port, quiet=True)
    except OSError as exc:
        from ffls.errors import UsageError

        raise UsageError(f"cannot listen on {HOST}:{args.port} ({exc.strerror or exc})") from None
    url = f"http://{HOST}:{server.server_address[1]}/"
    print(url, flush=True)
    if not args.quiet:
        print("ffls view: serving (read-only, this machine only); Ctrl-C stops", file=sys.stderr,
              flush=True)
    if args.open:
        import webbrowser

        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        if not args.quiet:
            print("ffls view: stopped", file=sys.stderr)
    finally:
        server.server_close()
    return 0
