"""Figures of the report: small pure functions from numpy arrays to PNG-ready pictures.

Every function here draws; none estimates anything the pipeline estimates.  Directions are unit
vectors in the stage frame; hemisphere pictures use the equal-area concentric disc of
``docs/conventions.md`` (a = stage +y to the right, b = stage −x upwards, camera at the bottom),
as the paper's figures 6–8 do.  Matplotlib is used through its object API with the Agg canvas,
so nothing here touches a display or global pyplot state.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import direction_to_disc, normalize, tangent_basis
from ffls.display import display_scale, linear_to_srgb  # display_scale: the one exposure rule

# --------------------------------------------------------------------------------------------
# Pictures
# --------------------------------------------------------------------------------------------


def tonemap(radiance: ArrayLike, scale: float | None = None) -> NDArray[np.uint8]:
    """Linear radiance → 8-bit sRGB for display (exposure `scale`, clip, sRGB curve).

    Parameters
    ----------
    radiance : (H, W, 3) array_like — linear RGB; NaN and negative values display as black.
    scale : float, optional — exposure factor; `display_scale` of the image when omitted.
        Give several images one scale to compare them.

    Returns
    -------
    (H, W, 3) uint8
    """
    rgb = np.nan_to_num(np.asarray(radiance, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    s = display_scale(rgb) if scale is None else float(scale)
    encoded = linear_to_srgb(np.clip(rgb * np.float32(s), 0.0, 1.0))
    return np.round(encoded * 255.0).astype(np.uint8)


def thumbnail(image: NDArray, max_side: int) -> NDArray:
    """Shrink an (H, W, C) image by an integer box filter so its longer side is ≤ `max_side`."""
    h, w = image.shape[:2]
    step = max(1, int(np.ceil(max(h, w) / max_side)))
    if step == 1:
        return image
    h2, w2 = h // step, w // step
    a = image[: h2 * step, : w2 * step].astype(np.float32)
    a = a.reshape(h2, step, w2, step, -1).mean(axis=(1, 3))
    return a.astype(image.dtype) if image.dtype != np.uint8 else np.round(a).astype(np.uint8)


def contact_sheet(
    thumbs: Sequence[NDArray[np.uint8] | None],
    flagged: Sequence[bool],
    columns: int = 12,
    border: int = 2,
) -> NDArray[np.uint8]:
    """Tile 8-bit thumbnails into one picture; flagged (rejected) photos get a red frame.

    Parameters
    ----------
    thumbs : sequence of (h, w, 3) uint8 or None — None (an unreadable photo) is drawn grey.
    flagged : sequence of bool — same length as `thumbs`.
    columns : int — tiles per row.

    Returns
    -------
    (H, W, 3) uint8
    """
    if len(thumbs) != len(flagged):
        raise ValueError("thumbs and flagged differ in length")
    if not thumbs:
        return np.zeros((8, 8, 3), np.uint8)
    shapes = [t.shape[:2] for t in thumbs if t is not None]
    th, tw = (max(s[0] for s in shapes), max(s[1] for s in shapes)) if shapes else (24, 32)
    cell_h, cell_w = th + 2 * border, tw + 2 * border
    columns = max(1, min(columns, len(thumbs)))
    rows = -(-len(thumbs) // columns)
    sheet = np.full((rows * cell_h, columns * cell_w, 3), 255, np.uint8)
    for k, (t, bad) in enumerate(zip(thumbs, flagged, strict=True)):
        r, c = divmod(k, columns)
        y, x = r * cell_h, c * cell_w
        sheet[y : y + cell_h, x : x + cell_w] = (220, 30, 30) if bad else (255, 255, 255)
        tile = np.full((th, tw, 3), 128, np.uint8) if t is None else t
        sheet[y + border : y + border + tile.shape[0], x + border : x + border + tile.shape[1]] = (
            tile[..., :3]
        )
    return sheet


def side_by_side(images: Sequence[NDArray[np.uint8]], gap: int = 4) -> NDArray[np.uint8]:
    """Place uint8 RGB images in a row on a white background, top-aligned."""
    h = max(im.shape[0] for im in images)
    w = sum(im.shape[1] for im in images) + gap * (len(images) - 1)
    out = np.full((h, w, 3), 255, np.uint8)
    x = 0
    for im in images:
        out[: im.shape[0], x : x + im.shape[1]] = im[..., :3]
        x += im.shape[1] + gap
    return out


def resize_to_height(image: NDArray, height: int) -> NDArray:
    """Scale an image to `height` rows, keeping its aspect: area-averaged when shrinking (no
    aliasing), nearest-neighbour when enlarging (pixels stay visible)."""
    import cv2

    h, w = image.shape[:2]
    width = max(1, round(w * height / h))
    interp = cv2.INTER_AREA if height < h else cv2.INTER_NEAREST
    return cv2.resize(np.ascontiguousarray(image), (width, height), interpolation=interp)


def png_bytes(image: NDArray[np.uint8]) -> bytes:
    """Encode an (H, W, 3) uint8 RGB picture as PNG bytes."""
    import cv2

    a = np.ascontiguousarray(np.asarray(image, dtype=np.uint8)[..., ::-1])
    ok, buf = cv2.imencode(".png", a, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 RGB
        raise ValueError("cannot encode PNG")
    return buf.tobytes()


# --------------------------------------------------------------------------------------------
# Matplotlib charts (Agg, object API)
# --------------------------------------------------------------------------------------------


def _figure(width_in: float, height_in: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in), dpi=100, layout="constrained")


def figure_png(fig) -> bytes:
    """Render a matplotlib `Figure` to PNG bytes with the Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _disc_axes(ax, title: str | None = None) -> None:
    """Unit circle, θ rings at 30° and 60°, and the stage's compass labels."""
    t = np.linspace(0, 2 * np.pi, 361)
    ax.plot(np.cos(t), np.sin(t), color="0.3", lw=1)
    for theta in (30.0, 60.0):
        r = np.sqrt(1 - np.cos(np.radians(theta)))
        ax.plot(r * np.cos(t), r * np.sin(t), color="0.75", lw=0.6, ls="--")
        ax.text(0.02, r + 0.01, f"θ={theta:.0f}°", fontsize=7, color="0.5")
    ax.text(0, -1.1, "camera (+x)", ha="center", va="top", fontsize=8)
    ax.text(0, 1.1, "back (−x)", ha="center", va="bottom", fontsize=8)
    ax.text(1.1, 0, "right\n(+y)", ha="left", va="center", fontsize=8)
    ax.text(-1.1, 0, "left\n(−y)", ha="right", va="center", fontsize=8)
    ax.set_xlim(-1.45, 1.45)
    ax.set_ylim(-1.3, 1.3)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        ax.set_title(title, fontsize=10)


def cap_outline(center: ArrayLike, angle_deg: float, samples: int = 241) -> NDArray[np.float64]:
    """Disc-picture outline of a spherical cap; points below the horizon are NaN.

    Parameters
    ----------
    center : (3,) array_like — the cap's axis, stage frame.
    angle_deg : float — its angular radius.

    Returns
    -------
    (samples, 2) float — (a, b) disc coordinates.
    """
    c = normalize(np.asarray(center, dtype=np.float64))
    e1, e2 = tangent_basis(c)
    t = np.linspace(0, 2 * np.pi, samples)[:, None]
    a = np.radians(angle_deg)
    pts = np.cos(a) * c + np.sin(a) * (np.cos(t) * e1 + np.sin(t) * e2)
    disc = direction_to_disc(pts)
    disc[pts[:, 2] < 0] = np.nan
    return disc


def hemisphere_figure(
    accepted: ArrayLike,
    rejected: ArrayLike | None = None,
    empty_cap: tuple[ArrayLike, float] | None = None,
    title: str = "Light directions",
) -> bytes:
    """The light directions on the equal-area disc, rejected ones as red crosses (PNG bytes).

    Parameters
    ----------
    accepted : (N, 3) array_like — unit vectors, stage frame.
    rejected : (M, 3) array_like, optional — directions of rejected photos that have one.
    empty_cap : ((3,), float), optional — the largest empty cap (axis, angle in degrees), drawn
        dashed: the biggest hole in the sampling of the hemisphere.
    """
    fig = _figure(5.2, 5.0)
    ax = fig.add_subplot()
    _disc_axes(ax, title)
    acc = np.asarray(accepted, dtype=np.float64).reshape(-1, 3)
    if len(acc):
        p = direction_to_disc(acc)
        below = acc[:, 2] < 0
        ax.scatter(p[~below, 0], p[~below, 1], s=10, c="tab:blue", label=f"used ({len(acc)})")
        if below.any():
            ax.scatter(p[below, 0], p[below, 1], s=10, facecolors="none", edgecolors="tab:blue",
                       label=f"below horizon ({int(below.sum())})")
    if rejected is not None:
        rej = np.asarray(rejected, dtype=np.float64).reshape(-1, 3)
        if len(rej):
            q = direction_to_disc(rej)
            ax.scatter(q[:, 0], q[:, 1], s=28, marker="x", c="tab:red",
                       label=f"rejected ({len(rej)})")
    if empty_cap is not None:
        outline = cap_outline(empty_cap[0], float(empty_cap[1]))
        ax.plot(outline[:, 0], outline[:, 1], color="tab:orange", lw=1.5, ls="--",
                label=f"largest gap ({float(empty_cap[1]):.1f}°)")
    ax.legend(loc="lower left", fontsize=7, frameon=False, bbox_to_anchor=(-0.02, -0.04))
    return figure_png(fig)


def error_disc_figure(directions: ArrayLike, errors_deg: ArrayLike,
                      title: str = "Angular error of the estimated light directions") -> bytes:
    """Each true light direction on the disc coloured by its angular error (PNG bytes).

    Parameters
    ----------
    directions : (N, 3) array_like — true directions, stage frame.
    errors_deg : (N,) array_like — angle between estimate and truth, degrees.
    """
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    e = np.asarray(errors_deg, dtype=np.float64).ravel()
    fig = _figure(8.8, 4.2)
    ax, hist = fig.subplots(1, 2, width_ratios=[1.15, 1])
    _disc_axes(ax, title)
    if len(d):
        p = direction_to_disc(d)
        vmax = max(float(np.nanmax(e)), 1e-6) if np.isfinite(e).any() else 1.0
        sc = ax.scatter(p[:, 0], p[:, 1], c=e, s=14, cmap="viridis", vmin=0, vmax=vmax)
        fig.colorbar(sc, ax=ax, shrink=0.7, label="error (degrees)")
        finite = e[np.isfinite(e)]
        if finite.size:
            top = max(float(finite.max()) * 1.1, 0.5)  # a readable axis even if all agree
            hist.hist(finite, bins=max(5, min(40, finite.size // 4)), range=(0.0, top),
                      color="tab:blue")
            hist.set_xlim(0.0, top)
            for q, ls in ((50, "-"), (95, "--")):
                v = float(np.percentile(finite, q))
                hist.axvline(v, color="tab:red", ls=ls, lw=1, label=f"{q}th percentile {v:.2f}°")
            hist.legend(fontsize=7)
    hist.set_xlabel("angular error (degrees)")
    hist.set_ylabel("photos")
    return figure_png(fig)


def timings_figure(timings: Sequence[tuple[str, float]]) -> bytes:
    """Horizontal bars of seconds per stage (PNG bytes)."""
    names = [n for n, _ in timings]
    secs = [float(s) for _, s in timings]
    fig = _figure(6.0, 0.45 * max(len(names), 1) + 0.9)
    ax = fig.add_subplot()
    y = np.arange(len(names))
    ax.barh(y, secs, color="tab:blue")
    ax.set_yticks(y, names)
    ax.invert_yaxis()
    ax.set_xlabel("seconds")
    for yi, s in zip(y, secs, strict=True):
        ax.text(s, yi, f" {s:.2f} s", va="center", fontsize=8)
    ax.set_xlim(0, max(secs + [1e-3]) * 1.25)
    return figure_png(fig)


def overview_figure(picture: NDArray[np.uint8], outlines: Sequence[NDArray[np.float64]],
                    labels: Sequence[str] | None = None,
                    title: str = "Capture overview and detected spheres",
                    rejected: Sequence[tuple[float, float, float, str]] = ()) -> bytes:
    """A photo of the capture with each detected sphere's outline drawn on it (PNG bytes).

    Parameters
    ----------
    picture : (H, W, 3) uint8 — display image (e.g. the mean of several photos, tonemapped).
    outlines : sequence of (S, 2) float — (u, v) pixel outlines, one per sphere.
    labels : sequence of str, optional — text put at each outline's centre.
    rejected : sequence of (u, v, r, label) — candidates not taken for spheres (pixels), drawn
        dashed in red with the label.
    """
    h, w = picture.shape[:2]
    fig = _figure(7.0, 7.0 * h / w + 0.5)
    ax = fig.add_subplot()
    # extent puts pixel (i, j)'s centre at (u, v) = (i, j), the project's pixel convention.
    ax.imshow(picture, extent=(-0.5, w - 0.5, h - 0.5, -0.5), interpolation="nearest")
    for k, line in enumerate(outlines):
        ax.plot(line[:, 0], line[:, 1], color="tab:orange", lw=1.2)
        if labels is not None:
            cu, cv = np.nanmean(line[:, 0]), np.nanmean(line[:, 1])
            ax.text(cu, cv, labels[k], color="tab:orange", ha="center", va="center", fontsize=9)
    ang = np.linspace(0.0, 2.0 * np.pi, 121)
    for u, v, r, label in rejected:
        ax.plot(u + r * np.cos(ang), v + r * np.sin(ang), color="tab:red", lw=1.0, ls="--")
        ax.text(u, v, label, color="tab:red", ha="center", va="center", fontsize=8)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_title(title, fontsize=10)
    ax.axis("off")
    return figure_png(fig)


# --------------------------------------------------------------------------------------------
# Table 1 of the paper: angular error binned by θ and φ
# --------------------------------------------------------------------------------------------


def error_table(theta_deg: ArrayLike, phi_deg: ArrayLike, errors_deg: ArrayLike,
                theta_step: float = 10.0, phi_step: float = 20.0,
                theta_max: float = 90.0) -> tuple[list[float], list[float], NDArray[np.float64],
                                                  NDArray[np.intp]]:
    """Mean angular error in θ × φ bins, laid out like the paper's table 1.

    φ is folded onto [0°, 180°] (the stage is left–right symmetric, as in the paper's table,
    whose φ runs 0…180 with 0 the camera direction); bin centres are multiples of the steps.

    Parameters
    ----------
    theta_deg, phi_deg : (N,) array_like — true direction angles (θ from the zenith, φ from
        the camera direction), degrees.
    errors_deg : (N,) array_like — angular errors, degrees.

    Returns
    -------
    thetas : list of float — column centres (θ).
    phis : list of float — row centres (φ).
    mean : (len(phis), len(thetas)) float — mean error per bin, NaN where empty.
    count : (len(phis), len(thetas)) int — photos per bin.
    """
    t = np.asarray(theta_deg, dtype=np.float64).ravel()
    p = np.abs(np.mod(np.asarray(phi_deg, dtype=np.float64).ravel() + 180.0, 360.0) - 180.0)
    e = np.asarray(errors_deg, dtype=np.float64).ravel()
    thetas = list(np.arange(0.0, theta_max + 1e-9, theta_step))
    phis = list(np.arange(0.0, 180.0 + 1e-9, phi_step))
    ti = np.clip(np.round(t / theta_step).astype(int), 0, len(thetas) - 1)
    pi = np.clip(np.round(p / phi_step).astype(int), 0, len(phis) - 1)
    ok = np.isfinite(e) & np.isfinite(t) & np.isfinite(p)
    total = np.zeros((len(phis), len(thetas)))
    count = np.zeros((len(phis), len(thetas)), dtype=np.intp)
    np.add.at(total, (pi[ok], ti[ok]), e[ok])
    np.add.at(count, (pi[ok], ti[ok]), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return [float(x) for x in thetas], [float(x) for x in phis], mean, count
