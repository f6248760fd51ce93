"""The summary figure of a finished sweep (``DIR/_figures/summary.png``).

With two numeric design axes (each with at least two values): one heat map per metric over
those two axes, the median over every other axis, failed points marked. Otherwise one box plot
per metric, a box per combination of the axes other than ``seed`` (so, with a seed axis, each
box is the spread over the seeds), failed rows left out and counted in the title.
"""

from __future__ import annotations

from pathlib import Path
from types import MappingProxyType

import numpy as np

from .spec import Spec
from .tasks import STATUS_OK

#: What each study's figure shows: (column or derived name, axis label, log scale).
PANELS = MappingProxyType({
    "run": (("max_error_mm", "max error [mm]", True), ("rms_error_mm", "RMS error [mm]", True),
            ("max_theta_error_deg", "max theta drift [deg]", True)),
    "resolve": (("max_cost", "largest cost (Eq. 19)", False),
                ("min_margin_mm", "smallest margin to a limit [mm]", False)),
    "workspace": (("theta_range_deg", "orientation range [deg]", False),
                  ("area_mm2", "workspace area [mm^2]", False)),
})
MAX_BOXES = 40


def _values(frame, name: str):
    if name == "theta_range_deg":
        return frame["theta_max_deg"] - frame["theta_min_deg"]
    return frame[name]


def heatmap_axes(spec: Spec) -> tuple[str, str] | None:
    """The two design axes of the heat maps (the first two numeric ones with two values or
    more), or None."""
    values = dict(spec.axes)
    numeric = [n for n in spec.design_axes() if len(values[n]) >= 2
               and spec.column_type(n) in ("int", "float")]
    return (numeric[0], numeric[1]) if len(numeric) >= 2 else None


def plot_summary(frame, spec: Spec, path: str | Path) -> Path:
    """Draw the summary of ``frame`` (the sweep's rows) into ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = PANELS[spec.study]
    pair = heatmap_axes(spec)
    fig, axs = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.4), squeeze=False)
    ok = frame[frame["status"] == STATUS_OK]
    n_failed = len(frame) - len(ok)
    for ax, (name, label, log) in zip(axs[0], panels):
        if pair is not None:
            _heatmap(fig, ax, frame, spec, pair, name, label)
        else:
            _boxes(ax, ok, spec, name, label, log)
    title = f"sweep: study {spec.study}, {len(frame)} tasks"
    if n_failed:
        title += f", {n_failed} failed"
    fig.suptitle(title + (f" ({spec.description})" if spec.description else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
    return Path(path)


def _heatmap(fig, ax, frame, spec: Spec, pair: tuple[str, str], name: str, label: str) -> None:
    xs, ys = (list(dict(spec.axes)[a]) for a in pair)
    grid = np.full((len(ys), len(xs)), np.nan)
    failed = np.zeros(grid.shape, dtype=bool)
    for (i, y), (j, x) in ((iy, jx) for iy in enumerate(ys) for jx in enumerate(xs)):
        cell = frame[(frame[pair[0]] == x) & (frame[pair[1]] == y)]
        good = cell[cell["status"] == STATUS_OK]
        if len(good):
            grid[i, j] = float(np.median(_values(good, name).to_numpy(dtype=float)))
        failed[i, j] = len(good) < len(cell)
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    fig.colorbar(im, ax=ax, label=label + (" (median)" if len(frame) > grid.size else ""))
    ax.set_xticks(range(len(xs)), [f"{x:.4g}" for x in xs], rotation=45)
    ax.set_yticks(range(len(ys)), [f"{y:.4g}" for y in ys])
    ax.set_xlabel(pair[0])
    ax.set_ylabel(pair[1])
    for i, j in zip(*np.nonzero(failed)):
        ax.text(j, i, "x", ha="center", va="center", color="red", fontsize=12)
    ax.set_title(label + ("; x: failed" if failed.any() else ""), fontsize=9)


def _boxes(ax, ok, spec: Spec, name: str, label: str, log: bool) -> None:
    groups = [n for n in spec.names if n != "seed"]
    data, labels = [], []
    keys = [()] if not groups else sorted({tuple(r) for r in ok[groups].astype(str).to_numpy()})
    for key in keys[:MAX_BOXES]:
        sel = ok
        for g, v in zip(groups, key):
            sel = sel[sel[g].astype(str) == v]
        vals = _values(sel, name).to_numpy(dtype=float)
        vals = vals[np.isfinite(vals)]
        if len(vals):
            data.append(vals)
            labels.append("\n".join(key) if key else "all")
    if data:
        ax.boxplot(data, whis=(0, 100))  # whiskers at the extremes: the worst point is shown
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
        if log and all((d > 0).all() for d in data):
            ax.set_yscale("log")
    more = f" (first {MAX_BOXES} of {len(keys)} groups)" if len(keys) > MAX_BOXES else ""
    over = " over seeds" if "seed" in spec.names else ""
    ax.set_title(f"{label}{over}{more}", fontsize=9)
    ax.set_ylabel(label)
    ax.grid(True, axis="y", alpha=0.3)


__all__ = ("PANELS", "heatmap_axes", "plot_summary")
