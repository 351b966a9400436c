"""What moves a voxel grid that has stopped improving: continue one checkpoint under variants.

    python -m benchmarks.voxel_plateau --checkpoint RUN/checkpoint.npz --seconds 120

A voxel run's validation curve flattens once the grid is at its final resolution.  Whether
that is the grid's capacity, the optimiser or the regulariser is a question one can answer
by measurement: take the run's checkpoint (parameters, Adam state, occupancy grid) and train
it `--seconds` more under each variant -- a constant learning rate and an opacity-prior weight
-- every variant from the same state, then score all validation views.  A variant that beats
the others by a margin larger than the noise between variants names the bottleneck.

docs/voxels.md reports it on the checkpoint of a 10-minute run with a decaying rate (lr
0.1 -> 0.01 exponential, acc_entropy 0.1: `python -m numpynerf train --preset voxels
--schedule exponential --lr-final 0.01 --acc-entropy 0.1 --minutes 10`): the plateau was the
decayed learning rate, which is why the voxels preset keeps lr 0.1 constant.  (Adam moves a
voxel by about lr whenever a ray touches it, whatever the gradient's scale, and a voxel is
touched in few of the steps: at lr 0.01 it moves too little in the steps it gets.)

Variants: `--variants "lr=0.01,acc_entropy=0.1;lr=0.1,acc_entropy=0.01"` (settings of
numpynerf.train.config.NeRFConfig that do not change the model; ';' between variants).  Writes
--results (default outputs/voxel_plateau/voxel_plateau.json).  Data: --data, $NUMPYNERF_DATA
or ./data (the checkpoint's data: restore refuses another).
"""
from __future__ import annotations

import argparse
import sys
import time

from benchmarks import sweep
from benchmarks.common import cpu_model, load_note, print_table, threads_info, write_json
from numpynerf import errors
from numpynerf.data import lookup
from numpynerf.eval import figures
from numpynerf.train.checkpoint import CheckpointError, load_checkpoint
from numpynerf.train.config import NeRFConfig
from numpynerf.train.loop import train
from numpynerf.train.runs import saved_config
from numpynerf.train.trainer import Trainer

DEFAULT_VARIANTS = ("lr=0.01,acc_entropy=0.1;lr=0.01,acc_entropy=0.01;lr=0.03,acc_entropy=0.01;"
                    "lr=0.1,acc_entropy=0.01;lr=0.3,acc_entropy=0.01")


def parse_variants(text: str) -> list:
    """'k=v,k=v;k=v' -> [{k: v, ...}, ...], values typed like the NeRFConfig field; ValueError
    names the variant and setting that are wrong."""
    types = {k: type(v) for k, v in NeRFConfig.preset("voxels").to_dict().items()}
    variants = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        settings = {}
        for item in part.split(","):
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep or key not in types:
                raise ValueError(f"--variants {part!r}: {item!r} is not setting=value with a "
                                 "setting of numpynerf.train.config.NeRFConfig")
            kind = float if types[key] in (float, type(None)) else types[key]
            try:
                settings[key] = kind(value)
            except ValueError:
                raise ValueError(f"--variants {part!r}: {key}={value!r} is not a {kind.__name__}") \
                    from None
        variants.append(settings)
    if not variants:
        raise ValueError("--variants: no variant given")
    return variants


def continue_run(ckpt_path, scene, settings: dict, seconds: float, saved=None) -> dict:
    """Restore the checkpoint, train `seconds` more with `settings` at a constant lr, score.

    saved: the checkpoint's NeRFConfig when the caller has it (a 128^3 checkpoint is ~350 MB:
    read it once per variant, in restore, not twice)."""
    if saved is None:
        saved = saved_config(load_checkpoint(ckpt_path))
    cfg = saved.routed(dict(minutes=None, schedule="constant", lr_final=None, **settings))
    tr = Trainer(cfg, scene)
    tr.restore(ckpt_path)
    start_iter, start_s = tr.iteration, tr.train_s
    t0 = time.perf_counter()
    train(tr, seconds=start_s + seconds)
    wall = time.perf_counter() - t0
    tr.evaluate()
    m = tr.last_metrics
    return {"settings": settings, "val_psnr": round(m["mean_psnr"], 4),
            "val_ssim": round(m["mean_ssim"], 4), "steps": tr.iteration - start_iter,
            "train_s": round(tr.train_s - start_s, 2), "wall_s": round(wall, 2),
            "lr_at_end": float(tr.opt.schedule(tr.opt.t))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.voxel_plateau", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a voxel run's checkpoint.npz")
    p.add_argument("--data", help="the run's data (lego npz or Blender folder)")
    p.add_argument("--seconds", type=float, default=120.0, help="training seconds per variant")
    p.add_argument("--variants", default=DEFAULT_VARIANTS)
    p.add_argument("--results", default="outputs/voxel_plateau/voxel_plateau.json")
    args = p.parse_args(argv)
    try:
        variants = parse_variants(args.variants)
        meta = load_checkpoint(args.checkpoint)["meta"]
    except (ValueError, CheckpointError) as e:
        raise errors.UsageError(str(e)) from None
    if meta["config"].get("field") != "voxels":
        raise errors.UsageError(f"--checkpoint {args.checkpoint}: not a voxel run "
                                f"(field {meta['config'].get('field')!r})")
    saved = NeRFConfig().replace(**meta["config"])
    note = load_note()
    scene, origin = lookup.load_scene(args.data, meta["config"]["resolution"])
    print(origin)
    rows = sweep.run(variants, lambda settings: continue_run(args.checkpoint, scene, settings,
                                                             args.seconds, saved),
                     done=lambda settings, r: print(
                         f"{settings}: {r['val_psnr']:.2f} dB, SSIM {r['val_ssim']:.4f}, "
                         f"{r['steps']} steps", flush=True))
    print_table([[", ".join(f"{k}={v:g}" for k, v in r["settings"].items()),
                  f"{r['val_psnr']:.2f}", f"{r['val_ssim']:.4f}", r["steps"]] for r in rows],
                ["variant", "val PSNR", "val SSIM", "steps"],
                title=f"{args.seconds:g} s more from iteration {meta['iteration']} "
                      f"({meta['train_s']:.0f} s trained)")
    write_json(args.results, {
        "values": {"seconds": args.seconds, "checkpoint_iteration": meta["iteration"],
                   "checkpoint_train_s": round(meta["train_s"], 1), "variants": rows},
        "command": figures.command_line(sys.argv), "checkpoint": str(args.checkpoint),
        "checkpoint_config": {k: meta["config"][k] for k in
                              ("lr", "lr_final", "schedule", "acc_entropy", "voxel_schedule")},
        "machine": {"cpu": cpu_model(), "threads": threads_info()}, "load_note": note})
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(errors.run(main))
