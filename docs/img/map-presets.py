"""docs/img/map-<preset>.png: the modern presets' characteristic, whole and where pilots live.

    .venv/bin/python docs/img/map-presets.py
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vinjector import InjectorParameters, simulate_shot  # noqa: E402
from vinjector.physics.presets import preset_info  # noqa: E402

RAILS_BAR = {"passenger-car": [200, 400, 800, 1200, 1600, 2000],
             "heavy-duty": [300, 600, 1000, 1400, 1800, 2000]}
PILOT_ZOOM = {"passenger-car": (0.15, 0.6, 12.0), "heavy-duty": (0.15, 0.6, 25.0)}
ETS_S = np.arange(100, 3000 + 0.5, 5) * 1e-6


def plot(name: str, path: Path) -> None:
    rails = np.array(RAILS_BAR[name], dtype=float)
    params = InjectorParameters.preset(name)
    quantity_mg = np.array([[simulate_shot(et, bar * 1e5, params).quantity_mg for et in ETS_S]
                            for bar in rails])
    fig, (whole, zoom) = plt.subplots(1, 2, figsize=(12, 5))
    for k, bar in enumerate(rails):
        for ax in (whole, zoom):
            ax.plot(ETS_S * 1e3, quantity_mg[k], lw=1.3, label=f"{bar:.0f} bar")
    whole.set_title(f"{name}: quantity against energizing time")
    t0, t1, q1 = PILOT_ZOOM[name]
    zoom.set_xlim(t0, t1)
    zoom.set_ylim(0, q1)
    zoom.axhspan(0.5, 3.0, color="0.85", zorder=0, label="pilots 0.5-3 mg")
    zoom.set_title("the ballistic region (pilots, minimum energizing time)")
    for ax in (whole, zoom):
        ax.set_xlabel("Energizing time (ms)")
        ax.set_ylabel("Injected quantity (mg)")
        ax.grid(True, alpha=0.3)
    zoom.legend(fontsize=8, loc="upper left")
    info = preset_info(name)
    fig.suptitle(f"{info.drive}; plausible from public data, not validated", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    here = Path(__file__).resolve().parent
    for preset in RAILS_BAR:
        plot(preset, here / f"map-{preset}.png")
