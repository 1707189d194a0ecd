"""Figures of the detector's uncertainty: Fig. 6 of the paper, the predicted standard
deviations against distance and azimuth (matplotlib, Agg backend; import this module
only to draw)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_binned(ax, x, y, step: float, label: str, color, min_count: int = 3) -> None:
    """The mean of ``y [N]`` in bins of width ``step`` of ``x [N]`` (edges at multiples
    of ``step``) as a line over the bin centres, with the 25-75% band shaded; bins with
    fewer than ``min_count`` samples are left out."""
    x, y = np.asarray(x), np.asarray(y)
    if len(x) == 0:
        return
    first = np.floor(x.min() / step)
    bins = (np.floor(x / step) - first).astype(int)
    rows = [
        (step * (first + b + 0.5), y[bins == b].mean(), *np.percentile(y[bins == b], [25, 75]))
        for b in range(bins.max() + 1)
        if np.sum(bins == b) >= min_count
    ]
    if not rows:
        return
    centre, mean, q25, q75 = np.array(rows).T
    ax.plot(centre, mean, color=color, marker="o", ms=3, label=label)
    ax.fill_between(centre, q25, q75, color=color, alpha=0.2, lw=0)


def plot_uncertainty_profiles(distance, azimuth, sigma: dict, quantities, title: str):
    """Fig. 6 of the paper: predicted stds ``sigma[kind] [N, Q]`` (one line per kind,
    e.g. total / epistemic / aleatoric, binned means with 25-75% bands) of the
    ``quantities [Q]`` against ``distance [N]`` (m, top row, 5 m bins) and ``azimuth
    [N]`` (deg, bottom row, 10 deg bins). Returns the figure."""
    fig, axes = plt.subplots(2, len(quantities), figsize=(4.2 * len(quantities), 7.0), squeeze=False)
    colors = dict(zip(("total", "epistemic", "aleatoric"), ("tab:red", "tab:blue", "tab:green")))
    rows = ((distance, "distance [m]", 5.0), (azimuth, "azimuth of observation [deg]", 10.0))
    for row, (x, xlabel, step) in enumerate(rows):
        for q, name in enumerate(quantities):
            ax = axes[row, q]
            for kind, s in sigma.items():
                plot_binned(ax, x, np.asarray(s)[:, q], step, kind, colors.get(kind))
            ax.set_xlabel(xlabel)
            ax.set_ylabel("predicted std [m]")
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(name)
    if axes[0, 0].get_legend_handles_labels()[0]:
        axes[0, 0].legend(fontsize=8)
    else:
        axes[0, 0].text(0.5, 0.5, "too few true positives", ha="center", transform=axes[0, 0].transAxes)
    fig.suptitle(title)
    fig.tight_layout()
    return fig
