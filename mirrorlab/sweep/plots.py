"""Plots of a sweep: its figures against its parameters and the Pareto front of chosen figures (a rig's own
figures of merit are plotted by :mod:`mirrorlab.scene.metrics_plots`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["sweep_plots", "pareto_mask"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pareto_mask(values: np.ndarray, senses: Sequence[str]) -> np.ndarray:
    """Rows of ``values`` ``(N, K)`` not dominated by any other (``senses``: ``max`` or ``min`` per column;
    rows with a NaN are never on the front)."""
    v = np.asarray(values, float) * np.array([-1.0 if s == "max" else 1.0 for s in senses])
    ok = np.all(np.isfinite(v), 1)
    front = ok.copy()
    for i in np.nonzero(ok)[0]:
        others = v[ok]
        dom = np.all(others <= v[i], 1) & np.any(others < v[i], 1)
        front[i] = not dom.any()
    return front


def sweep_plots(rows: list[dict[str, Any]], params: Sequence[str], figures: Sequence[str], out_dir: str | Path, *,
                pareto: Sequence[tuple[str, str]] = ()) -> list[Path]:
    """``figures.png``: each figure against each parameter (one panel per pair); ``pareto.png``: the first
    two Pareto objectives against each other, the front marked."""
    plt = _plt()
    out = Path(out_dir)
    files = []
    ok_rows = [r for r in rows if r.get("status") == "ok"]
    num_params = [p for p in params if all(isinstance(r.get(p), (int, float)) for r in ok_rows) and ok_rows]
    if ok_rows and num_params and figures:
        one = len(num_params) == 1          # one parameter: the figures side by side, four to a row
        nr, nc = ((math.ceil(len(figures) / 4), min(4, len(figures))) if one else (len(figures), len(num_params)))
        fig, axs = plt.subplots(nr, nc, figsize=(3.6 * nc, 2.6 * nr), squeeze=False)
        for ax in axs.ravel()[len(figures):] if one else ():
            ax.set_visible(False)
        for i, f in enumerate(figures):
            for j, p in enumerate(num_params):
                ax = axs[i // 4][i % 4] if one else axs[i][j]
                others = [q for q in num_params if q != p]
                groups: dict[tuple, list] = {}
                for r in ok_rows:
                    groups.setdefault(tuple(r.get(q) for q in others), []).append(r)
                for key, g in sorted(groups.items(), key=lambda kv: str(kv[0])):
                    g = sorted(g, key=lambda r: r[p])
                    y = [np.nan if r.get(f) is None else r.get(f) for r in g]
                    ax.plot([r[p] for r in g], y, "o-", ms=3,
                            label=", ".join(f"{q}={v:g}" for q, v in zip(others, key)) if others else None)
                ax.set(xlabel=p if (one or i == nr - 1) else "", ylabel=f if (one or j == 0) else "")
                ax.tick_params(labelsize=7)
                ax.xaxis.label.set_size(8)
                ax.yaxis.label.set_size(8)
                if others and i == 0 and j == 0 and len(groups) <= 8:
                    ax.legend(fontsize=6)
        fig.tight_layout()
        files.append(out / "figures.png")
        fig.savefig(files[-1], dpi=100)
        plt.close(fig)
    if len(pareto) >= 2 and ok_rows:
        (f1, s1), (f2, s2) = pareto[0], pareto[1]
        V = np.array([[np.nan if r.get(f1) is None else r[f1], np.nan if r.get(f2) is None else r[f2]] for r in ok_rows], float)
        front = pareto_mask(np.array([[np.nan if r.get(f) is None else r[f] for f, _ in pareto] for r in ok_rows], float),
                            [s for _, s in pareto])
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.scatter(V[~front, 0], V[~front, 1], s=14, color="0.6", label="dominated")
        order = np.argsort(V[front, 0])
        ax.plot(V[front, 0][order], V[front, 1][order], "o-", color="C3", label="Pareto front")
        ax.set(xlabel=f"{f1} ({s1})", ylabel=f"{f2} ({s2})", title="Pareto front" + (f" (of {len(pareto)} objectives)" if len(pareto) > 2 else ""))
        ax.legend(fontsize=8)
        fig.tight_layout()
        files.append(out / "pareto.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files
