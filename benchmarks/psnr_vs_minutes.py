"""Validation PSNR against training minutes for runs trained side by side (one chart, one file).

    python -m benchmarks.psnr_vs_minutes \\
        --run "voxels=outputs/lego400_voxels_30min" --run "hash grid=outputs/lego400_hashgrid_30min" \\
        --title "lego at 400 px, white" --out docs/lego400_psnr_vs_minutes.png \\
        --results docs/results/lego400_psnr_vs_minutes.json

Each --run LABEL=DIR names a training output folder (python -m numpynerf train --out DIR): its
metrics.json holds the curve the run scored while it trained -- PSNR on --val-views validation
views (2 by default) every --eval-every steps, against training seconds (evaluation not
counted) -- and, as the curve's last point, the final score on all validation views.  The chart
draws the in-training points as a line and the final score as a marker; the result file keeps,
per run, the final PSNR and SSIM, the steps, the parameters and the PSNR at every whole
minute of the curve (the last in-training point at or before it), so a reader can read the
curve off the numbers.  Nothing is trained here: this only reads what the runs wrote, so the
runs must have been trained side by side (same machine, same sitting) for the chart to compare
them.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib.pyplot as plt

from numpynerf.eval import figures


def run_flag(text: str) -> tuple[str, Path]:
    """--run LABEL=DIR, DIR holding a metrics.json."""
    label, sep, folder = text.partition("=")
    if not sep or not label or not folder:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LABEL=DIR")
    if not (Path(folder) / "metrics.json").is_file():
        raise argparse.ArgumentTypeError(f"{text!r}: {folder}/metrics.json not found (a "
                                         f"`python -m numpynerf train --out DIR` folder)")
    return label, Path(folder)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.psnr_vs_minutes", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=run_flag, action="append", required=True, metavar="LABEL=DIR")
    p.add_argument("--title", default="validation PSNR against training time")
    p.add_argument("--out", required=True, help="the chart (PNG)")
    p.add_argument("--results", metavar="JSON", help="the numbers behind the chart")
    return p.parse_args(argv)


def at_minutes(curve: list) -> dict:
    """{minute: PSNR of the last in-training point at or before it} for every whole minute."""
    points = curve[:-1]                          # the last point is the all-views final score
    last = int(points[-1]["train_s"] // 60) if points else 0
    out = {}
    for m in range(1, last + 1):
        before = [c for c in points if c["train_s"] <= 60 * m]
        if before:
            out[str(m)] = round(before[-1]["val_psnr"], 3)
    return out


def summary(label: str, metrics: dict) -> dict:
    """One run's row in the result file."""
    curve = metrics["curve"]
    return {"label": label, "field": metrics["config"].get("field"),
            "final_val_psnr": metrics["final_val_psnr"],
            "final_val_ssim": metrics.get("final_val_ssim"),
            "iterations": metrics["iterations"], "train_s": metrics["train_s"],
            "params": metrics["params"], "field_mb": metrics.get("field_mb"),
            "val_views_during_training": metrics["config"].get("val_views"),
            "psnr_at_minute": at_minutes(curve)}


def label_offsets(values: list, span: float, points: float = 9.0) -> list:
    """Vertical offsets in points for end labels at `values` (dB) so that none sits within
    `points` of another (on an axis of ~300 points for `span` dB): from the lowest up, a label
    closer than that to the one below it is pushed up; the lowest stays."""
    order = sorted(range(len(values)), key=lambda i: values[i])
    y = [values[i] * 300 / span for i in order]                  # label heights in points
    for k in range(1, len(y)):
        y[k] = max(y[k], y[k - 1] + points)
    offsets = [0.0] * len(values)
    for k, i in enumerate(order):
        offsets[i] = y[k] - values[i] * 300 / span
    return offsets


def plot(path, runs: list, title: str) -> None:
    """In-training curves as lines, the final all-views score as a marker at the end."""
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    finals = [m["curve"][-1]["val_psnr"] for _, m in runs]
    nudge = label_offsets(finals, span=max(finals) - min(finals) + 1.0)
    for i, (label, metrics) in enumerate(runs):
        color = plt.cm.tab10(i % 10)
        points, final = metrics["curve"][:-1], metrics["curve"][-1]
        ax.plot([c["train_s"] / 60 for c in points], [c["val_psnr"] for c in points],
                color=color, lw=1.2, label=f"{label}: {metrics['params'] / 1e6:.1f}M params, "
                                           f"{metrics['iterations']} steps")
        ax.plot(final["train_s"] / 60, final["val_psnr"], "o", color=color, ms=7)
        ax.annotate(f"{final['val_psnr']:.2f} dB", (final["train_s"] / 60, final["val_psnr"]),
                    xytext=(6, -3 + nudge[i]), textcoords="offset points", fontsize=8,
                    color=color)
    views = runs[0][1]["config"].get("val_views")
    ax.set_xlabel("training minutes (evaluation not counted)")
    ax.set_ylabel("validation PSNR (dB)")
    ax.set_title(f"{title}\nlines: {views} validation views while training; "
                 "dots: all validation views at the end", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    figures._save_fig(fig, path)


def main(argv=None) -> int:
    args = parse_args(argv)
    runs = [(label, json.loads((folder / "metrics.json").read_text()))
            for label, folder in args.run]
    plot(args.out, runs, args.title)
    rows = [summary(label, metrics) for label, metrics in runs]
    for row in rows:
        print(f"{row['label']:20s} {row['final_val_psnr']:6.2f} dB  {row['iterations']:6d} steps"
              f"  {row['params']} params")
    print(f"-> {args.out}")
    if args.results:
        figures.save_result(args.results, {"title": args.title, "runs": rows})
        print(f"-> {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
