"""The charts of speed_vs_accuracy.py, drawn from its report rows (so --replot
draw them from a JSON alone).

A run row is a dict with name, field, params, final_val_psnr, effective_samples_per_ray,
resolution and curve (a list of {train_s, val_psnr, ...}); a 2D row has no field and its
curve holds psnr.  Every chart marks a run by its kind (KIND_STYLE):

    nerf_curves.png    validation PSNR against training seconds, one curve per run
    nerf_pareto.png    final PSNR against the seconds to reach a target PSNR, with the front
                       of the runs that nothing is both faster and better than
    nerf_params.png    final PSNR against the parameter count (log axis), a panel per image
                       size and one per forward-facing capture (panel_of), with the front of
                       the runs that nothing smaller beats
    forward_curves.png held-out PSNR against training seconds of the forward-facing rows
    field2d_curves.png PSNR of the 2D fits against training seconds
"""
from __future__ import annotations

import matplotlib.pyplot as plt

from numpynerf.eval import figures

# How each kind of run is drawn: marker and colour on the scatter charts, marker and line on
# the curves (the 2D fields have no "field" key and are drawn as the MLP they are).
KIND_STYLE = {"mlp": dict(marker="o", color="tab:blue", ls="-", label="MLP (numpynerf)"),
              "voxels": dict(marker="^", color="tab:orange", ls="-.", label="voxel grids"),
              "tensorf": dict(marker="D", color="tab:red", ls="--", label="TensoRF (VM, CP)"),
              "hashgrid": dict(marker="P", color="tab:purple", ls=(0, (6, 2, 1, 2, 1, 2)),
                               label="hash grid"),
              "torch": dict(marker="s", color="tab:green", ls=":", label="MLP (PyTorch)")}


def kind_of(run) -> str:
    """'torch' for the PyTorch baseline, else the run's field ('mlp', 'voxels', 'tensorf',
    'hashgrid'; a 2D fit, which has none, is 'mlp')."""
    return "torch" if run.get("framework") else run.get("field", "mlp")


def resolution_of(run) -> int:
    """The run's image size in px.  Reports written before rows held it: the config's
    resolution override, else 100 (every preset the benchmark used then trains at 100 px)."""
    return int(run.get("resolution") or run.get("config", {}).get("resolution", 100))


def panel_of(run) -> str:
    """The nerf_params.png panel of a run: a forward-facing row's capture (its "scene"),
    else its image size ("100 px")."""
    return run.get("scene") or f"{resolution_of(run)} px"


def is_forward(run) -> bool:
    """A forward-facing row (forward_rows.py): it names its capture."""
    return bool(run.get("scene"))


def count(n: int) -> str:
    """A parameter count in a label: 92612 -> '93k', 27262976 -> '27.3M'."""
    return f"{n / 1e6:.1f}M" if n >= 1e6 else f"{n / 1e3:.0f}k"


def label_of(run) -> str:
    """'93k params, 7 samples/ray': the size and the effective samples of a run."""
    return f"{count(run['params'])} params, {run['effective_samples_per_ray']:.0f} samples/ray"


def time_to_reach(run, target):
    """Training seconds of the first evaluation at or above target (None: never)."""
    return next((c["train_s"] for c in run["curve"] if c["val_psnr"] >= target), None)


def pareto_front(items, cost=lambda p: p[0], quality=lambda p: p[1]) -> list:
    """The items no other item beats on both (less cost and more quality), sorted by cost:
    (seconds, psnr) points on nerf_pareto.png, runs by parameters on nerf_params.png.  Of
    items with equal cost only the best can be on the front (the first of exact ties)."""
    front, best = [], -float("inf")
    for item in sorted(items, key=lambda p: (cost(p), -quality(p))):
        if quality(item) > best:
            front.append(item)
            best = quality(item)
    return front


def params_front(runs) -> list:
    """The runs on the parameter front: no other run has fewer (or as many) parameters and a
    higher final PSNR; sorted by parameters."""
    return pareto_front(runs, cost=lambda r: r["params"], quality=lambda r: r["final_val_psnr"])


def scatter_by_kind(ax, points):
    """points: [(x, run)]: one marker per run, by kind (KIND_STYLE), a legend entry per kind."""
    for kind in [k for k in KIND_STYLE if k in {kind_of(r) for _, r in points}]:
        style = KIND_STYLE[kind]
        runs = [(x, r) for x, r in points if kind_of(r) == kind]
        ax.scatter([x for x, _ in runs], [r["final_val_psnr"] for _, r in runs],
                   marker=style["marker"], color=style["color"], label=style["label"], zorder=3)


def draw_points(ax, reached):
    """The runs that reach the target, by kind, each labelled with its size and samples."""
    scatter_by_kind(ax, reached)
    for t, r in reached:
        ax.annotate(f"{r['name']}\n{label_of(r)}", (t, r["final_val_psnr"]), fontsize=6,
                    xytext=(6, 2), textcoords="offset points")


def plot_pareto(path, runs, target):
    """Final PSNR against the training seconds to reach `target` (the dense model's PSNR at
    the end of its budget).  "Time to reach the final PSNR" would put every point at the
    budget here, since no configuration has converged in a few minutes.  Runs that never
    reach the target are listed in a box."""
    budget = max(c["train_s"] for r in runs for c in r["curve"])
    fig, ax = plt.subplots(figsize=(9.5, 5.4))
    timed = [(time_to_reach(r, target), r) for r in runs]
    reached = [(t, r) for t, r in timed if t is not None]
    never = [r for t, r in timed if t is None]
    front = pareto_front([(t, r["final_val_psnr"]) for t, r in reached])
    ax.plot([t for t, _ in front], [q for _, q in front], "o", ms=14, mfc="none", color="0.5",
            label="Pareto front (nothing is both faster and better)")
    if len(front) > 1:
        ax.step([t for t, _ in front], [q for _, q in front], where="post", color="0.6", lw=1)
    draw_points(ax, reached)
    if never:
        lines = [f"{r['name']}: {r['final_val_psnr']:.2f} dB ({label_of(r)})"
                 for r in never]
        ax.text(0.98, 0.97, f"never reached {target:.2f} dB in {budget:.0f} s:\n" + "\n".join(lines),
                transform=ax.transAxes, ha="right", va="top", fontsize=7,
                bbox=dict(boxstyle="round", fc="white", ec="0.7"))
    ax.set_xlim(0, budget * 1.7)                    # room for the labels and the box
    ax.set_xlabel(f"training seconds to reach {target:.2f} dB (the dense model's PSNR at "
                  f"{budget:.0f} s)")
    ax.set_ylabel(f"validation PSNR at {budget:.0f} s (dB), all views")
    ax.set_title("NeRF, MLP and grid fields: accuracy against speed, same budget each")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8)  # off the points
    ax.grid(alpha=0.3)
    figures._save_fig(fig, path)


def draw_params_panel(ax, runs, panel, seconds):
    """One panel of nerf_params.png: the runs of one image size, labelled, and their front as
    a step line (at P parameters or more, the best PSNR any run reached)."""
    scatter_by_kind(ax, [(r["params"], r) for r in runs])
    front = params_front(runs)
    ax.plot([r["params"] for r in front], [r["final_val_psnr"] for r in front], "o", ms=13,
            mfc="none", color="0.5", label="front (nothing smaller is better)")
    if len(front) > 1:
        ax.step([r["params"] for r in front], [r["final_val_psnr"] for r in front],
                where="post", color="0.6", lw=1, zorder=1)
    for r in runs:
        ax.annotate(r["name"], (r["params"], r["final_val_psnr"]), fontsize=6, xytext=(5, 3),
                    textcoords="offset points")
    ax.set_xscale("log")
    ax.margins(x=0.12, y=0.08)                      # room for the labels of the extremes
    ax.set_xlabel("parameters at the end of training (log scale)")
    ax.set_title(f"{panel}, {seconds:.0f} s of training each", fontsize=9)
    ax.grid(alpha=0.3, which="both")


def plot_params(path, runs, seconds, forward_seconds=None):
    """Final validation PSNR against parameter count after `seconds` of training each
    (`forward_seconds` for the forward-facing rows), one panel per image size present (the
    same axes on each, so that the sizes compare) and one per forward-facing capture (axes of
    its own: another scene), one legend for all."""
    sizes = sorted({resolution_of(r) for r in runs if not is_forward(r)})
    panels = [f"{size} px" for size in sizes] + sorted({panel_of(r) for r in runs
                                                        if is_forward(r)})
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 5.2), squeeze=False,
                             sharex=len(panels) == len(sizes), sharey=len(panels) == len(sizes))
    for ax, panel in zip(axes[0], panels):
        shown = [r for r in runs if panel_of(r) == panel]
        draw_params_panel(ax, shown, panel, forward_seconds if is_forward(shown[0]) and
                          forward_seconds else seconds)
    axes[0][0].set_ylabel("validation PSNR at the end (dB), all views")
    handles = {h.get_label(): h for ax in axes[0] for h in ax.get_legend_handles_labels()[0]}
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=len(handles),
               fontsize=8, bbox_to_anchor=(0.5, -0.04))
    fig.suptitle("NeRF: accuracy against size, equal training time")
    figures._save_fig(fig, path)


def plot_runs(path, runs, key, ylabel, title):
    """One curve per run (PSNR `key` against training seconds), the legend beside the axes;
    marker and line style by kind (KIND_STYLE), a colour per run."""
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for i, r in enumerate(runs):
        style = KIND_STYLE[kind_of(r)]
        ax.plot([c["train_s"] for c in r["curve"]], [c[key] for c in r["curve"]],
                marker=style["marker"], ms=4, ls=style["ls"], color=plt.cm.tab20(i % 20),
                label=r["name"])
    ax.set_xlabel("training seconds (evaluation not counted)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
              ncol=2 if len(runs) > 16 else 1)
    figures._save_fig(fig, path)


def plot_all(out, report, target) -> list:
    """Every chart of a report (speed_vs_accuracy.json's keys) that its rows allow; returns
    the names written.  nerf_pareto.png needs `target` (None in a shard without the dense
    run); a shard without 3D or 2D runs draws none of their charts."""
    everything, fields, written = report["nerf"], report["field2d"], []
    runs = [r for r in everything if not is_forward(r)]
    forward = [r for r in everything if is_forward(r)]
    if runs:
        plot_runs(out / "nerf_curves.png", runs, "val_psnr", "validation PSNR (dB), all views",
                  f"NeRF: {report['seconds_per_config']:.0f} s of training each")
        written.append("nerf_curves.png")
    if forward:
        seconds = report.get("forward_seconds_per_config") or report["seconds_per_config"]
        plot_runs(out / "forward_curves.png", forward, "val_psnr",
                  "held-out PSNR (dB), every 8th view", f"{panel_of(forward[0])}: "
                  f"{seconds:.0f} s of training each")
        written.append("forward_curves.png")
    if everything:
        plot_params(out / "nerf_params.png", everything, report["seconds_per_config"],
                    report.get("forward_seconds_per_config"))
        written.append("nerf_params.png")
    if runs and target is not None:
        plot_pareto(out / "nerf_pareto.png", runs, target)
        written.append("nerf_pareto.png")
    if fields:
        plot_runs(out / "field2d_curves.png", fields, "psnr", "PSNR (dB), whole image",
                  f"2D field: ~{report['field_seconds_per_config']:.0f} s of training each "
                  "(L x width x lr schedule)")
        written.append("field2d_curves.png")
    return written
