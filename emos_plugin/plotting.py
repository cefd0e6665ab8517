"""Pareto-front output: PNG plot and CSV (2 or 3 objectives)."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np


OBJECTIVE_NAMES = {  # MO-Gymnasium's reward components (thesis 5.1)
    "mo-hopper-2d-v4": ("forward speed", "jump height"),
    "mo-hopper-v4": ("forward speed", "jump height", "energy"),
    "mo-halfcheetah-v4": ("forward speed", "energy efficiency"),
}


def objective_names(env_id: str, reward_dim: int) -> list[str]:
    """Axis labels of an env's objectives ("objective i" for envs without known names)."""
    names = OBJECTIVE_NAMES.get(env_id)
    return list(names) if names and len(names) == reward_dim else [f"objective {i + 1}" for i in range(reward_dim)]


def write_front_csv(points: Sequence[np.ndarray], path: str | Path) -> Path:
    """Write one row per front point, columns objective_1..m (atomic: written to a temporary file first)."""
    path = Path(path)
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([f"objective_{i + 1}" for i in range(pts.shape[1])])
        w.writerows(pts.tolist())
    tmp.replace(path)
    return path


def plot_fronts(fronts: Mapping[str, Sequence[np.ndarray]], path: str | Path, title: str = "",
                objective_names: Sequence[str] | None = None, colors: Mapping[str, Any] | None = None) -> Path:
    """Scatter the fronts (label -> points) of 2 or 3 objectives into a PNG (atomic write).

    ``colors`` (label -> matplotlib colour) fixes a front's colour, e.g. the same algorithm's colour as in
    other figures; labels without one take the next colour of matplotlib's cycle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    dims = {np.atleast_2d(np.asarray(p)).shape[1] for p in fronts.values() if len(p)}
    dim = dims.pop() if len(dims) == 1 else 2
    fig = plt.figure(figsize=(5.5, 4.5))
    ax = fig.add_subplot(projection="3d") if dim == 3 else fig.add_subplot()
    for label, pts in fronts.items():
        pts = np.atleast_2d(np.asarray(pts, dtype=float))
        if not len(pts) or pts.shape[1] == 0:
            continue
        color = {"color": colors[label]} if colors and label in colors else {}
        if dim == 2:
            order = np.argsort(pts[:, 0])
            ax.plot(pts[order, 0], pts[order, 1], "o-", label=label, alpha=0.8, **color)
        else:
            ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], label=label, **color)
    names = list(objective_names or [f"objective {i + 1}" for i in range(dim)])
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    if dim == 3:
        ax.set_zlabel(names[2])
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(fig, path, dpi=120)


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Lay out, write (atomically: a temporary file, then a rename) and close a matplotlib figure."""
    import matplotlib.pyplot as plt

    path = Path(path)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    tmp.replace(path)
    return path
