"""Figures of datasets: simulated and real scans side by side (``python -m eval
sensor``) (matplotlib, Agg backend; import this module only to draw)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxav.data.sensor_stats import RANGE_BINS, FrameStats, summarize  # noqa: E402

COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple")


def plot_sensor_comparison(stats: dict[str, list[FrameStats]]):
    """Three panels, one colour per source: points per car against distance (each car a
    dot, the medians per range bin a line), the intensity of car and ground points
    (histograms; solid cars, dashed ground), the ground residual's standard deviation per
    range bin (what range noise leaves on the flat ground)."""
    fig, (ax_points, ax_intensity, ax_residual) = plt.subplots(1, 3, figsize=(16, 4.6))
    centres = 0.5 * (np.asarray(RANGE_BINS[:-1]) + np.asarray(RANGE_BINS[1:]))
    for (name, frames), colour in zip(stats.items(), COLOURS):
        summary = summarize(frames)
        distance = np.concatenate([s.car_distance for s in frames])
        points = np.concatenate([s.car_points for s in frames])
        ax_points.scatter(distance, np.maximum(points, 0.8), s=6, alpha=0.4, color=colour)
        medians = [np.nan if b["points_per_car_median"] is None else b["points_per_car_median"]
                   for b in summary["by_range"]]
        ax_points.plot(centres, medians, "-o", color=colour, label=f"{name}: median ({summary['cars']} cars)")
        bins = np.linspace(0.0, 1.0, 41)
        for part, style in (("car", "-"), ("ground", "--")):
            values = np.concatenate([getattr(s, f"{part}_intensity") for s in frames])
            if len(values):
                ax_intensity.hist(values, bins, density=True, histtype="step", ls=style, color=colour, lw=1.5,
                                  label=f"{name} {part} (median {np.median(values):.2f})")
        residual = [np.nan if b["ground_residual_std_m"] is None else b["ground_residual_std_m"]
                    for b in summary["by_range"]]
        ax_residual.plot(centres, residual, "-o", color=colour,
                         label=f"{name} (ground share {summary['ground_share']:.2f})")
    ax_points.set(yscale="log", xlabel="distance of the car m", ylabel="points inside the box",
                  title="Points per car")
    ax_intensity.set(xlabel="intensity", ylabel="density", title="Intensity: cars (solid), ground (dashed)")
    ax_residual.set(xlabel="distance m", ylabel="std of the height above the ground plane m",
                    title="Ground residual (range noise on a flat surface)")
    for ax in (ax_points, ax_intensity, ax_residual):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
