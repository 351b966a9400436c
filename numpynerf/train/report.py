"""What a finished NeRF run reports: its final score, metrics.json, figures and result file.

    final_score(trainer, snapshots)     every validation view scored, as the papers do
    run_metrics(trainer, preset)        the numbers of metrics.json
    write_figures(trainer, out, ...)    val_psnr.png, progress.png, rays.png, the novel-view GIFs
    write_result(path, metrics, ...)    the headline numbers as a small JSON (docs/results/)

`python -m numpynerf train`, demos/train_lego.py and the benchmarks report through these, so
every run is scored and described the same way.
"""
from __future__ import annotations

import numpy as np

from numpynerf.eval import figures
from numpynerf.render.ndc import world_points
from numpynerf.render.pipeline import ray_samples
from numpynerf.render.views import depth_to_image
from numpynerf.train.boxfit import box_summary

RESULT_KEYS = ("final_val_psnr", "final_val_ssim", "final_val_psnr_pooled", "iterations",
               "train_s", "sec_per_iter", "effective_samples_per_ray", "params")
SIZE_KEYS = ("checkpoint_mb", "field_mb")                  # written when the run has them


def final_score(trainer, snapshots: list) -> float:
    """Score every validation view; the curve's last point becomes that all-views score.

    snapshots: [(iteration, first validation view (H, W, 3)), ...], the last one replaced.
    Returns the mean per-view PSNR (trainer.last_metrics holds the full scores).
    """
    val, view = trainer.evaluate()
    last_loss = 10 ** (-trainer.curve[-1]["train_psnr"] / 10) if trainer.curve else float("nan")
    if trainer.curve and trainer.curve[-1]["iter"] == trainer.iteration:
        trainer.curve.pop()                                         # replaced by all the views
        if snapshots:
            snapshots.pop()
    trainer.record(val, last_loss)
    snapshots.append((trainer.iteration, view))
    return val


def run_metrics(trainer, preset: str | None = None) -> dict:
    """metrics.json of a scored run (after final_score): settings, curve, scores, speed."""
    scores, cfg = trainer.last_metrics, trainer.cfg
    return {"config": cfg.to_dict(), "preset": preset, "params": trainer.field.n_params,
            "curve": trainer.curve, "final_val_psnr": round(scores["mean_psnr"], 4),
            "final_val_ssim": round(scores["mean_ssim"], 4),
            "final_val_psnr_pooled": round(scores["pooled_psnr"], 4), "val_scores": scores,
            "iterations": trainer.iteration, "train_s": round(trainer.train_s, 2),
            "sec_per_iter": round(trainer.train_s / max(trainer.iteration, 1), 4),
            "effective_samples_per_ray": round(trainer.samples_per_ray, 2),
            "box_fit": box_summary(trainer.field)}


def sizes(out) -> dict:
    """The run's files on disk: checkpoint.npz (with Adam state) and field.npz (the field
    alone), in MB."""
    return {f"{name}_mb": round((out / f"{name}.npz").stat().st_size / 2 ** 20, 2)
            for name in ("checkpoint", "field")}


def write_result(path, metrics: dict, trainer, snapshots: list) -> None:
    """The headline numbers (RESULT_KEYS, the run's preset, field, its model in words and
    learning rates, resolution and image size, budget, data) to the small JSON `path`, with
    the last validation view beside its truth as a PNG."""
    cfg = trainer.cfg
    values = {k: metrics[k] for k in RESULT_KEYS + SIZE_KEYS if k in metrics} | {
        "preset": metrics["preset"], "field": cfg.field, "resolution": cfg.resolution,
        "width": trainer.W, "height": trainer.H, "space": cfg.space,
        "environment": cfg.environment,
        "minutes": cfg.run.minutes, "model": cfg.kind.banner(cfg.model), "lr": cfg.lr,
        "lr_final": cfg.lr_final, "data": trainer.scene.origin} | (
        {"box_fit": metrics["box_fit"]} if metrics.get("box_fit") else {})
    figures.save_result(path, values, np.concatenate([snapshots[-1][1],
                                                      trainer.scene.images_val[0]], axis=1))


def write_figures(trainer, out, snapshots: list, video: bool = True) -> None:
    """val_psnr.png (curves), progress.png (a validation view across training), rays.png
    (rays of three cameras, samples coloured by the occupancy grid) and, when the scene has
    test poses (or, a forward-facing capture, its spiral path) and `video`, novel_views.gif /
    novel_depth.gif."""
    cfg, scene, curve = trainer.cfg, trainer.scene, trainer.curve
    figures.plot_curves(out / "val_psnr.png", {
        "train (batch)": ([c["train_s"] for c in curve], [c["train_psnr"] for c in curve]),
        "validation": ([c["train_s"] for c in curve], [c["val_psnr"] for c in curve])},
        "training seconds", title=f"NeRF, {cfg.resolution} px")
    picks = [snapshots[int(round(i))]
             for i in np.linspace(0, len(snapshots) - 1, min(6, len(snapshots)))]
    figures.image_strip(out / "progress.png", [im for _, im in picks] + [scene.images_val[0]],
                        [f"iter {it}" for it, _ in picks] + ["ground truth"])
    write_rays_figure(trainer, out / "rays.png")
    path = scene.video_path                 # the test poses, else a capture's own video path
    if video and path is not None:
        views = [trainer.render_view(c2w) for c2w in path]
        figures.save_gif(out / "novel_views.gif", [rgb for rgb, _, _ in views])
        figures.save_gif(out / "novel_depth.gif", [depth_to_image(z, acc, cfg.near, cfg.far)
                                                   for _, z, acc in views])


def write_rays_figure(trainer, path) -> None:
    """96 rays of each of three training cameras and their samples, kept or skipped.  In NDC
    the samples are drawn in world space (ndc.world_points, depth capped at the data's far
    bound): spaced evenly in disparity, not in depth."""
    cfg, ndc = trainer.cfg, trainer.ndc
    rng = np.random.default_rng(1234)                               # not the training RNG
    ray_map, trainer.rays.ray_map = trainer.rays.ray_map, None      # world rays for the plot
    o, d, _ = trainer.rays.sample_rays_per_image(96, 3, rng)        # rays of three cameras
    trainer.rays.ray_map = ray_map
    o_s, d_s = (o, d) if ndc is None else ndc.rays(o, d)
    s = ray_samples(o_s, d_s, cfg.near, cfg.far, cfg.samples, trainer.box, perturb=True,
                    rng=rng, contract=cfg.space == "contract")      # contracted: in the ball
    kept = None if trainer.occupancy is None else \
        trainer.occupancy.query(s.pts.reshape(-1, 3)).reshape(s.t.shape)
    pts = s.pts
    if ndc is not None:
        far = trainer.scene.far
        z_max = 1.0 - 2.0 * ndc.near / float(1e3 if far is None else far)
        p = np.concatenate([pts[..., :2], np.minimum(pts[..., 2:], z_max)], axis=-1)
        pts = world_points(p.reshape(-1, 3), ndc.ax, ndc.ay, ndc.near).reshape(pts.shape)
    figures.plot_rays(path, trainer.rays.c2ws, o[s.hit], d[s.hit], pts, kept)
