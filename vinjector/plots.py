"""Figures: the six panels of the paper's Figs. 3-8 (the characteristic's figure is
``vinjector.sweep.plots.save_map_plot``)."""

from __future__ import annotations

from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from vinjector.physics.result import ShotResult, ShotTrace  # noqa: E402

# (trace field, scale to the plotted unit, axis label, paper figure)
SHOT_PANELS = (
    ("voltage_v", 1.0, "Voltage (V)", "Fig. 3 - control signal"),
    ("armature_lift_m", 1e3, "Solenoid movement (mm)", "Fig. 4 - solenoid movement"),
    ("chamber_pressure_pa", 1e-5, "Working chamber pressure (bar)",
     "Fig. 5 - working-chamber pressure"),
    ("needle_lift_m", 1e3, "Needle movement (mm)", "Fig. 6 - needle movement"),
    ("injection_rate_kg_per_s", 1e3, "Injection rate (mg/ms)", "Fig. 7 - injection rate"),
    ("quantity_kg", 1e6, "Injection quantity (mg)", "Fig. 8 - injection quantity"),
)


def shot_figure(traces: Sequence[tuple[str, ShotTrace]], title: str = ""):
    fig, axes = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    for ax, (name, scale, label, fig_title) in zip(axes.T.flat, SHOT_PANELS):
        for legend, trace in traces:
            ax.plot(trace.time_s * 1e3, getattr(trace, name) * scale, label=legend, lw=1.2)
        ax.set_ylabel(label)
        ax.set_title(fig_title, fontsize=9)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("Time (ms)")
    if len(traces) > 1:
        axes[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def save_shot_plot(result: ShotResult, path: str, title: str = "") -> None:
    if result.trace is None:
        raise ValueError("the shot has no trace; simulate it with sample_interval_s")
    fig = shot_figure([("", result.trace)], title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
