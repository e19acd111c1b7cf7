"""Figures of a sweep: the fan chart of a study, and the map with its small-quantity region."""

from __future__ import annotations

from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

def _series(summary: Sequence[dict[str, Any]], rail_bar: float, key: str):
    rows = [r for r in summary if r["rail_pressure_bar"] == rail_bar]
    x = np.array([r[key] for r in rows], dtype=object)
    stat = {s: np.array([np.nan if r["quantity_mg"][s] is None else r["quantity_mg"][s]
                         for r in rows]) for s in ("p1", "p5", "p50", "p95", "p99", "mean")}
    return x, stat


def save_fan_chart(summary: Sequence[dict[str, Any]], path: str, title: str = "",
                   kind: str = "grid") -> None:
    """Left: quantity against energizing time, one colour per rail pressure, the median line,
    P5-P95 shaded, P1-P99 lighter. Right: how wide the fleet spreads there (P5-P95 solid,
    P1-P99 dashed, mg), which is largest in the small-quantity region. A pattern study is
    drawn against its patterns."""
    rails = sorted({r["rail_pressure_bar"] for r in summary})
    fig, (ax, spread) = plt.subplots(1, 2, figsize=(12, 5.2))
    colours = plt.cm.viridis(np.linspace(0.05, 0.9, max(1, len(rails))))
    for rail, colour in zip(rails, colours):
        if kind == "grid":
            x, stat = _series(summary, rail, "energizing_time_us")
            x = x.astype(float) / 1e3
        else:
            x, stat = _series(summary, rail, "program")
            x = np.arange(len(x))
        ax.fill_between(x, stat["p1"], stat["p99"], color=colour, alpha=0.15, lw=0)
        ax.fill_between(x, stat["p5"], stat["p95"], color=colour, alpha=0.35, lw=0)
        ax.plot(x, stat["p50"], color=colour, lw=1.4, label=f"{rail:g} bar")
        marker = "." if kind == "grid" else "o"
        spread.plot(x, stat["p95"] - stat["p5"], color=colour, lw=1.4, marker=marker, ms=3,
                    label=f"{rail:g} bar")
        spread.plot(x, stat["p99"] - stat["p1"], color=colour, lw=1.0, ls="--")
    for a in (ax, spread):
        a.grid(True, alpha=0.3)
        if kind == "grid":
            a.set_xlabel("Energizing time (ms)")
        else:
            names = [r["program"] for r in summary if r["rail_pressure_bar"] == rails[0]]
            a.set_xticks(range(len(names)), names, rotation=15, fontsize=8)
    ax.set_ylabel("Injected quantity (mg)")
    ax.set_title("Median, P5-P95 (dark), P1-P99 (light)", fontsize=9)
    ax.legend(fontsize=8, ncol=2)
    spread.set_ylabel("Fleet spread (mg)")
    spread.set_title("Spread of the fleet: P95 - P5 (solid), P99 - P1 (dashed)", fontsize=9)
    spread.set_ylim(bottom=0)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save_map_plot(energizing_time_s: np.ndarray, rail_pressure_pa: np.ndarray,
                  quantity_mg: np.ndarray, path: str, title: str = "") -> None:
    """The characteristic: quantity against energizing time per rail pressure, beside the
    same on log axes, where the short pulses and small quantities (0.1-10 mg) are
    readable."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2))
    colours = plt.cm.viridis(np.linspace(0.05, 0.9, max(1, len(rail_pressure_pa))))
    for k, (rail, colour) in enumerate(zip(rail_pressure_pa, colours)):
        q = np.asarray(quantity_mg[k], dtype=float)
        for ax in axes:
            ax.plot(energizing_time_s * 1e3, np.where(q > 0, q, np.nan) if ax is axes[1]
                    else q, marker=".", ms=3, color=colour, label=f"{rail / 1e5:g} bar")
    axes[0].set_title(title or "Injector characteristic", fontsize=10)
    axes[1].set_xscale("log")
    axes[1].set_yscale("log")
    axes[1].set_ylim(bottom=0.05)
    axes[1].set_title("The same on log axes: short pulses, small quantities", fontsize=10)
    for ax in axes:
        ax.set_xlabel("Energizing time (ms)")
        ax.set_ylabel("Injected quantity (mg)")
        ax.grid(True, alpha=0.3, which="both")
    axes[0].legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
