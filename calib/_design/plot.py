"""The figure of `calib.DesignTable.plot`: information gain over the candidates."""

from __future__ import annotations

import os

import numpy as np

from .._inference.results import save_figure


def _numeric_axes(table, limit=4) -> list:
    """Grid settings that vary and are numbers (not flags), among the candidates that
    have them (a shear's U, a channel's G); at most `limit`, the most varied first."""
    axes = []
    for key in table.columns():
        if key in ("rank", "index", "gain", "gain_se", "lower", "cost", "gain_per_cost",
                   "no_flow", "failed", "wall_stress", "heights") or key.startswith(
                       ("sd_", "rel_sd_")):
            continue
        values = [row[key] for row in table.rows if key in row]
        numbers = [v for v in values if isinstance(v, int | float) and not isinstance(
            v, bool)]
        if len(numbers) == len(values) and len(set(numbers)) > 1:
            axes.append((len(set(numbers)), key))
    return [key for _, key in sorted(axes, key=lambda a: -a[0])[:limit]]


def plot_table(table, path, *, top: int = 30):
    """Ranked bars (left) and the gain against each varying numeric setting; returns
    the path."""
    import matplotlib.pyplot as plt

    axes_keys = _numeric_axes(table)
    rows = table.rows[:top]
    width = 6.5 + 3.6 * len(axes_keys)
    height = max(3.5, 0.22 * len(rows) + 1.2)
    fig = plt.figure(figsize=(width, height), constrained_layout=True)
    grid = fig.add_gridspec(1, 1 + len(axes_keys), width_ratios=[6.5] + [3.6] * len(axes_keys))
    ax = fig.add_subplot(grid[0, 0])
    kinds = sorted({r["kind"] for r in table.rows})
    colours = {k: f"C{i}" for i, k in enumerate(kinds)}
    pos = np.arange(len(rows))[::-1]
    gains = np.array([r["gain"] for r in rows], dtype=float)
    errors = np.array([r["gain_se"] for r in rows], dtype=float)
    finite = np.isfinite(gains)
    ax.barh(pos[finite], gains[finite], xerr=errors[finite],
            color=[colours[r["kind"]] for r, f in zip(rows, finite, strict=True) if f],
            alpha=0.8, error_kw=dict(lw=0.8))
    for p, r, f in zip(pos, rows, finite, strict=True):
        if not f:
            ax.text(0.0, p, "  " + r["status"].split(":")[0], va="center", fontsize=7,
                    color="0.4")
    ax.set_yticks(pos, [r["label"] for r in rows], fontsize=7)
    ax.set_xlabel("expected information gain [nats]")
    shown = f"best {len(rows)} of {len(table.rows)}" if len(table.rows) > len(rows) else \
        f"{len(rows)} candidates"
    ax.set_title(f"{table.method.name}: {shown}, about {', '.join(table.infer)}",
                 fontsize=9)
    for k in kinds:
        ax.bar(0, 0, color=colours[k], label=k)
    ax.legend(fontsize=7, loc="lower right")
    for j, key in enumerate(axes_keys):
        ax2 = fig.add_subplot(grid[0, j + 1])
        for k in kinds:
            for flag, marker in ((False, "o"), (True, "s")):
                sel = [r for r in table.rows if r["kind"] == k and bool(
                    r.get("wall_stress", False)) == flag and key in r]
                if not sel:
                    continue
                x = np.array([r[key] for r in sel], dtype=float)
                g = np.array([r["gain"] for r in sel], dtype=float)
                ax2.plot(x[np.isfinite(g)], g[np.isfinite(g)], marker, color=colours[k],
                         mfc="none" if not flag else colours[k], ms=5, ls="",
                         label=f"{k}{' + wall stress' if flag else ''}")
                bad = ~np.isfinite(g)
                if bad.any():
                    ax2.plot(x[bad], np.zeros(bad.sum()), "x", color="0.5", ms=6,
                             label="not scored" if j == 0 else None)
        values = np.array([r[key] for r in table.rows if key in r], dtype=float)
        if values.min() > 0 and values.max() / values.min() > 10:
            ax2.set_xscale("log")
        ax2.set(xlabel=key, ylabel="gain [nats]")
        ax2.legend(fontsize=6)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    save_figure(fig, path)
    return path
