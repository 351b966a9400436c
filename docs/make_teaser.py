"""Make docs/teaser.png from committed results (so the README's picture cannot go stale).

    python docs/make_teaser.py

Reads docs/results/fox_fast.json + .png (demos/fit_fox.py --preset fast --results ...) and
docs/results/lego_10min.json + .png (demos/train_lego.py --preset cpu --minutes 10 --results
...: the MLP) and docs/results/tensorf_vm8_10min_1core.json + .png (the default preset,
TensoRF, 10 minutes on one core), and lays them out with the numbers from the JSON files in
the titles.
"""
from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from numpynerf.files import atomic_write  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
PANELS = [
    ("fox_fast", lambda v: f"2D field, {v['params'] / 1e3:.0f}k params\n"
                           f"{v['final_psnr']:.2f} dB after {v['train_s']:.0f} s"),
    ("lego_10min", lambda v: f"lego NeRF ({v['field']}), {v['resolution']} px | truth\n"
                             f"{v['final_val_psnr']:.2f} dB after {v['train_s'] / 60:.0f} min"),
    ("tensorf_vm8_10min_1core", lambda v: f"lego NeRF ({v['field']}), {v['resolution']} px "
                                          f"| truth\n{v['final_val_psnr']:.2f} dB after "
                                          f"{v['train_s'] / 60:.0f} min"),
]


def main() -> None:
    panels = [(n, t) for n, t in PANELS if (RESULTS / f"{n}.json").is_file()]
    widths = [iio.imread(RESULTS / f"{n}.png").shape[1] / iio.imread(RESULTS / f"{n}.png").shape[0]
              for n, _ in panels]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * sum(widths), 3.6),
                             gridspec_kw={"width_ratios": widths})
    for ax, (name, title) in zip(list(axes) if len(panels) > 1 else [axes], panels):
        values = json.loads((RESULTS / f"{name}.json").read_text())["values"]
        ax.imshow(iio.imread(RESULTS / f"{name}.png"))
        ax.set_title(title(values), fontsize=10)
        ax.axis("off")
    fig.suptitle("numpynerf: from scratch in NumPy, trained on a 2-core CPU", fontsize=11)
    atomic_write(RESULTS.parent / "teaser.png",
                 lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"), ".png")
    print(f"-> {RESULTS.parent / 'teaser.png'}")


if __name__ == "__main__":
    main()
