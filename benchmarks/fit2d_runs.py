"""The 2D half of speed_vs_accuracy.py: a positional-encoding MLP fits one image for a budget of
seconds, over L (frequencies) x width x learning-rate schedule (numpynerf.train.fit2d).

A fit's iterations are set from the time of 5 probe steps (iterations = budget / seconds per
step), so each configuration trains for about the same seconds; the image is scored whole
FIT_EVALS times along the way.
"""
from __future__ import annotations

from numpynerf.train.fit2d import FitConfig, fit_image

CONFIGS = [dict(L=L, width=w, schedule=s, lr=1e-2, lr_final=1e-4 if s == "cosine" else None)
           for L in (6, 12) for w in (128, 256) for s in ("constant", "cosine")]
QUICK = [dict(L=10, width=256, schedule="constant", lr=1e-2, lr_final=None),
         dict(L=12, width=256, schedule="cosine", lr=1e-2, lr_final=1e-4)]
FIT_EVALS = 10                                      # whole-image scores per fit (~1 s each)


def name_of(cfg_kw) -> str:
    """'L=6 w=128 constant': a fit's name in the report and on the chart."""
    return f"L={cfg_kw['L']} w={cfg_kw['width']} {cfg_kw['schedule']}"


def run_fit(cfg_kw, seconds, image) -> dict:
    """One fit of `image` (H, W, 3) float32 for about `seconds`; its report row (name, config,
    iterations, params, final_psnr, curve) and a printed line."""
    probe = fit_image(image, FitConfig(iters=5, **cfg_kw, eval_every=10 ** 9))
    iters = max(10, int(seconds / (probe.train_s / 5)))         # iterations that fit the budget
    result = fit_image(image, FitConfig(iters=iters, **cfg_kw,
                                        eval_every=max(1, iters // FIT_EVALS)))
    name = name_of(cfg_kw)
    print(f"  {name:28s} {result.curve[-1]['psnr']:6.2f} dB  {iters} it", flush=True)
    return {"name": name, "config": cfg_kw, "iterations": iters, "params": result.model.n_params,
            "final_psnr": result.curve[-1]["psnr"], "curve": result.curve}
