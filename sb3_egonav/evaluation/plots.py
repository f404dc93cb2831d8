"""Headless figures: top-down trajectories, odometry error histograms, metric bar charts.

Figures are drawn with matplotlib's object-oriented API on an Agg canvas (no pyplot, no display,
the global backend is left alone) and written to files; every function returns the file's path.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle

from sb3_egonav.evaluation.records import METRIC_LABELS, EpisodeRecord

__all__ = ["plot_trajectory", "plot_error_histograms", "plot_metric_bars"]

#: Colours of the top-down map (as in the paper's Figure 3).
MAP_COLORS = {
    "outside": (1.0, 1.0, 1.0),
    "blocked": (0.35, 0.35, 0.38),
    "navigable": (0.86, 0.86, 0.86),
}
PATH_COLORS = {"shortest": "tab:green", "true": "tab:blue", "estimated": "tab:red"}


def _new_figure(size: tuple[float, float]) -> Figure:
    """A figure bound to an Agg canvas."""
    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike[str], dpi: int) -> Path:
    """Write ``fig`` to ``path`` (parents created) and return the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, bbox_inches="tight")
    return out


def _draw_navgrid(ax: Any, grid: Any) -> None:
    """Draw a NavGrid: outside the floor white, blocked dark, navigable light."""
    free = np.asarray(grid.free, dtype=bool)
    floor = np.asarray(getattr(grid, "floor", np.ones_like(free)), dtype=bool)
    img = np.where(free, 2, np.where(floor, 1, 0)).astype(np.int8)
    ny, nx = img.shape
    x0, y0 = float(grid.origin[0]), float(grid.origin[1])
    res = float(grid.resolution)
    cmap = ListedColormap([MAP_COLORS["outside"], MAP_COLORS["blocked"], MAP_COLORS["navigable"]])
    ax.imshow(
        img,
        origin="lower",
        extent=(x0, x0 + nx * res, y0, y0 + ny * res),
        cmap=cmap,
        vmin=0,
        vmax=2,
        interpolation="nearest",
    )


def _draw_scene(ax: Any, scene: Any) -> None:
    """Draw a SceneSpec: floor regions light, box footprints dark."""
    for xmin, ymin, xmax, ymax in scene.floor_regions:
        ax.add_patch(
            Rectangle(
                (xmin, ymin), xmax - xmin, ymax - ymin, color=MAP_COLORS["navigable"], zorder=0
            )
        )
    for box in scene.boxes:
        ax.add_patch(Polygon(box.footprint(), closed=True, color=MAP_COLORS["blocked"], zorder=1))
    xmin, ymin, xmax, ymax = scene.bounds
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)


def _as_record(record: EpisodeRecord | Mapping[str, Any]) -> EpisodeRecord:
    """Coerce a dict to :class:`EpisodeRecord`."""
    if isinstance(record, EpisodeRecord):
        return record
    if isinstance(record, Mapping):
        return EpisodeRecord.from_dict(record)
    raise TypeError(f"record must be an EpisodeRecord or a dict, got {type(record).__name__}")


def plot_trajectory(
    record: EpisodeRecord | Mapping[str, Any],
    navgrid_or_scene: Any,
    path: str | os.PathLike[str],
    *,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Top-down view of one episode, as in the paper's Figure 3.

    Navigable area light, obstacles dark, the geodesic shortest path green, the true path blue,
    the agent's estimated path red (dashed), the start a circle and the goal a star.

    Args:
        record: an :class:`EpisodeRecord` (or its dict form) with a trajectory.
        navgrid_or_scene: the episode's navigation grid (``env.unwrapped.navgrid``: ``.free``,
            ``.origin``, ``.resolution``), a :class:`~sb3_egonav.scenes.spec.SceneSpec`, or
            ``None`` for the paths alone.
        path: output image file (PNG, PDF, SVG... by suffix).
        title: figure title (default: episode id and metrics).
        dpi: resolution.

    Returns:
        The written file's path.

    Raises:
        TypeError: ``navgrid_or_scene`` is neither a grid, a scene nor ``None``.
        ValueError: the record has no trajectory.
    """
    rec = _as_record(record)
    if not rec.trajectory:
        raise ValueError(f"episode {rec.episode_id!r} has no trajectory to plot")
    fig = _new_figure((6.0, 6.0))
    ax = fig.add_subplot(1, 1, 1)
    if navgrid_or_scene is None:
        pass
    elif hasattr(navgrid_or_scene, "free") and hasattr(navgrid_or_scene, "resolution"):
        _draw_navgrid(ax, navgrid_or_scene)
    elif hasattr(navgrid_or_scene, "floor_regions") and hasattr(navgrid_or_scene, "boxes"):
        _draw_scene(ax, navgrid_or_scene)
    else:
        raise TypeError(
            "navgrid_or_scene must be a NavGrid, a SceneSpec or None, got "
            f"{type(navgrid_or_scene).__name__}"
        )
    true_xy = np.asarray(rec.trajectory)[:, :2]
    if rec.shortest_path:
        sp = np.asarray(rec.shortest_path)
        ax.plot(sp[:, 0], sp[:, 1], color=PATH_COLORS["shortest"], lw=2.0, label="shortest path")
    ax.plot(true_xy[:, 0], true_xy[:, 1], color=PATH_COLORS["true"], lw=2.0, label="true path")
    if rec.estimated_trajectory and not np.allclose(rec.estimated_trajectory, rec.trajectory):
        est = np.asarray(rec.estimated_trajectory)[:, :2]
        ax.plot(
            est[:, 0],
            est[:, 1],
            color=PATH_COLORS["estimated"],
            lw=1.5,
            ls="--",
            label="estimated path",
        )
    start = rec.start_pose[:2] if rec.start_pose else true_xy[0]
    ax.plot(*start, marker="o", ms=9, color=PATH_COLORS["true"], mec="k", ls="", label="start")
    if rec.goal:
        ax.plot(*rec.goal, marker="*", ms=15, color="gold", mec="k", ls="", label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title is None:
        m = rec.metrics
        parts = [f"{k}={m[k]:.2f}" for k in ("success", "spl", "softspl") if k in m]
        if "distance_to_goal" in m:
            parts.append(f"d_T={m['distance_to_goal']:.2f} m")
        title = f"{rec.agent} | {rec.episode_id}\n" + ", ".join(parts)
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=7, frameon=False)
    return _save(fig, path, dpi)


#: Axis labels of the egomotion components.
_COMPONENT_UNITS = {"x": "m", "y": "m", "z": "m", "yaw": "rad", "theta": "rad"}


def plot_error_histograms(
    errors: Mapping[str, np.ndarray],
    path: str | os.PathLike[str],
    *,
    bins: int = 50,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Histograms of per-component visual-odometry errors (predicted minus true egomotion).

    Args:
        errors: ``{component: errors}``, e.g. keys ``x``, ``y``, ``z``, ``yaw``; one panel each,
            in the mapping's order.
        path: output image file.
        bins: histogram bins.
        title: figure title.
        dpi: resolution.

    Returns:
        The written file's path.

    Raises:
        ValueError: no components, an empty array, or non-finite errors.
    """
    if not errors:
        raise ValueError("errors is empty: give at least one component, e.g. {'x': array}")
    arrays = {}
    for name, values in errors.items():
        arr = np.asarray(values, dtype=np.float64).ravel()
        if arr.size == 0:
            raise ValueError(f"errors[{name!r}] is empty")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"errors[{name!r}] contains NaN or infinite values")
        arrays[str(name)] = arr
    k = len(arrays)
    fig = _new_figure((3.2 * k, 3.0))
    for j, (name, arr) in enumerate(arrays.items()):
        ax = fig.add_subplot(1, k, j + 1)
        ax.hist(arr, bins=int(bins), color="tab:blue", alpha=0.8)
        ax.axvline(0.0, color="k", lw=0.8)
        unit = _COMPONENT_UNITS.get(name.lower(), "")
        ax.set_xlabel(f"error {name}" + (f" ({unit})" if unit else ""))
        ax.set_title(f"mean {arr.mean():.2e}, std {arr.std():.2e}", fontsize=8)
        if j == 0:
            ax.set_ylabel("count")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, dpi)


def plot_metric_bars(
    rows: Mapping[str, Mapping[str, Mapping[str, float]]],
    path: str | os.PathLike[str],
    *,
    metrics: Sequence[str] = ("softspl", "spl", "success"),
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Grouped bar chart of aggregated metrics with confidence-interval error bars.

    Args:
        rows: ``{agent name: aggregate dict}`` as for :func:`~.records.format_table`.
        path: output image file.
        metrics: metrics to show (one group each).
        title: figure title.
        dpi: resolution.

    Returns:
        The written file's path.

    Raises:
        ValueError: no rows or no metrics.
        KeyError: a row lacks a metric.
    """
    if not rows:
        raise ValueError("plot_metric_bars needs at least one row")
    metrics = list(metrics)
    if not metrics:
        raise ValueError("metrics is empty")
    for name, agg in rows.items():
        for m in metrics:
            if m not in agg:
                raise KeyError(f"row {name!r} has no metric {m!r}; it has {sorted(agg)}")
    names = list(rows)
    width = 0.8 / len(names)
    x = np.arange(len(metrics), dtype=np.float64)
    fig = _new_figure((max(4.0, 1.4 * len(metrics) * max(1, len(names)) ** 0.5), 3.5))
    ax = fig.add_subplot(1, 1, 1)
    for j, name in enumerate(names):
        agg = rows[name]
        means = np.array([agg[m]["mean"] for m in metrics])
        lows = np.array([agg[m].get("low", agg[m]["mean"]) for m in metrics])
        highs = np.array([agg[m].get("high", agg[m]["mean"]) for m in metrics])
        yerr = np.vstack([np.maximum(means - lows, 0.0), np.maximum(highs - means, 0.0)])
        ax.bar(
            x + (j - (len(names) - 1) / 2) * width,
            means,
            width,
            yerr=yerr,
            capsize=3,
            label=str(name),
        )
    ax.set_xticks(x)
    ax.set_xticklabels([METRIC_LABELS.get(m, m) for m in metrics])
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path, dpi)
