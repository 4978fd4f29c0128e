"""Pictures of the light estimation: ``lights.png`` (the hemisphere of lights) and the spheres
overview (each sphere outlined and numbered, for review).

``lights.png`` shows the upper hemisphere as the equal-area concentric disc of Shirley & Chiu
(1997) that the paper uses for its figures 6–8 (`ffls.conventions.direction_to_disc`: seen from
above, the camera at the bottom), one dot per accepted photo coloured by the irradiance it gave
at the scene centre, a cross per rejected photo (where its surviving spheres pointed, when any
did), and the coverage: the largest empty cap, outlined, and the share of the hemisphere
farther than 15° from every light (`ffls.lights.coverage`).

Drawing only: the numbers come from `ffls.lights.lightsfile.LightsData` and `ffls.lights.coverage`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ffls.conventions import direction_from_angles, direction_to_disc, normalize
from ffls.errors import LightsFileError
from ffls.lights.coverage import largest_empty_cap, uncovered_fraction
from ffls.lights.lightsfile import LightsData


def _figure(size: tuple[float, float]):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=size, dpi=110)


def _save(plt, fig, path: str | os.PathLike[str]) -> None:
    from ffls.files import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)


def cap_outline(center: NDArray, angle_deg: float, n: int = 361) -> NDArray:
    """(n, 3) directions on the boundary of the cap of angular radius `angle_deg` about
    `center` (stage frame)."""
    c = normalize(center)
    helper = np.array([1.0, 0.0, 0.0]) if abs(c[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = normalize(np.cross(c, helper))
    e2 = np.cross(c, e1)
    a = np.radians(angle_deg)
    t = np.linspace(0, 2 * np.pi, n)
    return (np.cos(a) * c[None] + np.sin(a) * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2))


def rejected_positions(data: LightsData) -> NDArray:
    """(R, 3) where each rejected photo's usable spheres pointed (mean of their stage
    directions); rejected photos without any sphere direction are left out."""
    out = []
    for e in data.entries:
        if e.ok:
            continue
        dirs = [np.asarray(p["direction"], float) for p in e.per_sphere
                if isinstance(p, dict) and p.get("direction") is not None]
        if dirs:
            out.append(normalize(np.mean(dirs, axis=0)))
    return np.array(out).reshape(-1, 3)


def draw_lights_disc(data: LightsData, path: str | os.PathLike[str],
                     title: str | None = None, max_angle_deg: float = 15.0) -> dict:
    """Write ``lights.png``: the light directions on the equal-area hemisphere disc.

    Returns
    -------
    dict — the coverage numbers drawn: ``largest_empty_cap_deg``, ``largest_empty_cap_center``
    (stage frame), ``uncovered_fraction``, ``accepted``, ``rejected``.
    """
    plt, fig = _figure((6.4, 6.0))
    ax = fig.add_axes([0.05, 0.1, 0.72, 0.8])
    try:
        _, dirs, irr = data.accepted()
    except LightsFileError:  # an .lp file without a stage frame: nothing to place
        dirs, irr = np.zeros((0, 3)), None
    n_rej = sum(1 for e in data.entries if not e.ok)
    center, cap = largest_empty_cap(dirs)
    share = uncovered_fraction(dirs, max_angle_deg)
    t = np.linspace(0, 2 * np.pi, 361)
    ax.plot(np.cos(t), np.sin(t), color="0.2", lw=1.2)
    for theta in (30, 60):
        r = np.sqrt(1 - np.cos(np.radians(theta)))
        ax.plot(r * np.cos(t), r * np.sin(t), color="0.8", lw=0.6, zorder=0)
        ax.text(r * np.cos(np.radians(100)), r * np.sin(np.radians(100)), f"{theta}°",
                fontsize=7, color="0.5")
    for phi in range(0, 360, 45):
        p = direction_to_disc(direction_from_angles([0.0, 90.0], [phi, phi]))
        ax.plot(p[:, 0], p[:, 1], color="0.88", lw=0.5, zorder=0)
    ax.text(0, -1.08, "camera", ha="center", va="top", fontsize=8)
    ax.text(1.05, 0, "camera right", ha="left", va="center", fontsize=8, rotation=90)
    if len(dirs):
        ring = cap_outline(center, cap)
        ring = ring[ring[:, 2] >= 0]
        if len(ring):
            q = direction_to_disc(ring)
            ax.plot(q[:, 0], q[:, 1], ".", ms=1.0, color="tab:orange")
        c2 = direction_to_disc(center)
        ax.plot(c2[0], c2[1], "+", color="tab:orange", ms=10, mew=1.5)
        p = direction_to_disc(dirs)
        colours = irr if irr is not None else np.ones(len(dirs))
        sc = ax.scatter(p[:, 0], p[:, 1], c=colours, s=18, cmap="viridis", edgecolors="k",
                        linewidths=0.3, zorder=3)
        if irr is not None:
            cax = fig.add_axes([0.8, 0.2, 0.03, 0.6])
            fig.colorbar(sc, cax=cax, label="irradiance at the scene centre")
    rej = rejected_positions(data)
    if len(rej):
        q = direction_to_disc(rej)
        ax.plot(q[:, 0], q[:, 1], "x", color="tab:red", ms=6, mew=1.5, zorder=4)
    ax.set_xlim(-1.15, 1.15)
    ax.set_ylim(-1.15, 1.15)
    ax.set_aspect("equal")
    ax.axis("off")
    fig.text(0.05, 0.04,
             f"{len(dirs)} lights, {n_rej} rejected (×)   largest empty cap {cap:.1f}°   "
             f"{100 * share:.1f} % of the hemisphere > {max_angle_deg:g}° from any light",
             fontsize=8)
    fig.text(0.05, 0.95, title or "Light directions (equal-area hemisphere, seen from above)",
             fontsize=10)
    _save(plt, fig, path)
    return {"largest_empty_cap_deg": cap, "largest_empty_cap_center": [float(x) for x in center],
            "uncovered_fraction": share, "accepted": len(dirs), "rejected": n_rej}


def draw_spheres_overview(image: NDArray, spheres, path: str | os.PathLike[str],
                          title: str | None = None) -> None:
    """Write the spheres overview: the percentile image with every sphere's fitted outline
    (eq. (1)) drawn and numbered as in ``lights.json``, and every candidate that was not taken
    for a sphere drawn dashed in red with the evidence it lacks (``plane``, ``shading``,
    ``colour``, …; the reasons are in ``lights.json`` ``candidates``).

    Parameters
    ----------
    image : (H, W) or (H, W, 3) float — linear (the percentile image or a photo).
    spheres : ffls.lights.spheres.SpheresResult
    """
    from ffls.lights.silhouette import silhouette_outline

    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 3:
        img = img.mean(axis=2)
    h, w = img.shape
    # The figure is ~800 px wide: a 12-MP image is shown block-averaged (same coordinates).
    step = max(1, int(max(h, w) // 1600))
    if step > 1:
        import cv2

        img = cv2.resize(img, (w // step, h // step), interpolation=cv2.INTER_AREA)
    hi = np.percentile(img, 99.7)
    shown = np.clip(img / hi if hi > 0 else img, 0, 1) ** (1 / 2.2)
    plt, fig = _figure((7.0, 7.0 * h / w + 0.5))
    ax = fig.add_axes([0, 0, 1, h / (h + 0.5 * w / 7.0)])
    ax.imshow(shown, cmap="gray", vmin=0, vmax=1, interpolation="nearest",
              extent=(-0.5, step * shown.shape[1] - 0.5, step * shown.shape[0] - 0.5, -0.5))
    for k, s in enumerate(spheres.spheres):
        o = silhouette_outline(s.center, s.radius, spheres.K, spheres.distortion, n=240)
        ax.plot(np.append(o[:, 0], o[0, 0]), np.append(o[:, 1], o[0, 1]), color="tab:orange",
                lw=1.0)
        u, v, r = s.circle_px
        ax.text(u, v - r - 2, f"{k}", color="tab:orange", ha="center", va="bottom",
                fontsize=11, weight="bold")
        ax.text(u, v + r + 2, f"{s.edge_residual_px:.2f} px", color="tab:orange",
                ha="center", va="top", fontsize=7)
    rejected = [c for c in getattr(spheres, "candidates", []) if c.get("reason")]
    ang = np.linspace(0.0, 2.0 * np.pi, 121)
    for c in rejected:
        u, v, r = c["circle_px"]
        ax.plot(u + r * np.cos(ang), v + r * np.sin(ang), color="tab:red", lw=0.9, ls="--")
        ax.text(u, v, f"✗ {c.get('evidence') or 'rejected'}", color="tab:red", ha="center",
                va="center", fontsize=7)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.axis("off")
    default = f"{len(spheres.spheres)} spheres (edge residual in pixels)"
    if rejected:
        default += f"; {len(rejected)} candidates rejected (dashed: the evidence they lack)"
    fig.text(0.01, 0.99, title or default, va="top", fontsize=9)
    _save(plt, fig, path)
