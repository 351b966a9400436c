"""Training seconds a preset needs to reach a validation PSNR (all validation views).

    python -m benchmarks.time_to_psnr --target 22.43             # the default (grid) preset
    python -m benchmarks.time_to_psnr --reference cpu-dense       # first find the target: what
                                                                  # cpu-dense reaches in 10 min

The run trains `--preset` (default cpu) with the lr schedule of a `--minutes` run (default 10,
as `python demos/train_lego.py --minutes 10`) and scores all validation views every `--every`
seconds of training (evaluation is not counted); it stops at the first score >= target, or at
`--budget` seconds (numpynerf.train.loop.train, through common.train_scored).  The speed-up is
reference seconds / seconds to reach.  Data: lookup.load_scene at 100 px (lego_200x200.npz via
--data, $NUMPYNERF_DATA or ./data; else, or with --scene synthetic, the built-in scene).
Writes OUT/time_to_psnr.json (default OUT = outputs/time_to_psnr).
"""
from __future__ import annotations

import argparse
import sys

from benchmarks import common
from numpynerf import errors
from numpynerf.data import lookup
from numpynerf.eval import figures
from numpynerf.settings import positive_float
from numpynerf.train import api
from numpynerf.train.config import PRESETS
from numpynerf.train.trainer import Trainer


def run_preset(preset, minutes, target, budget_s, every_s, scene):
    """Train preset with a `minutes` schedule; score every every_s; stop at target or budget."""
    setup = api.configure(scene, preset, {"minutes": minutes})   # the data's scene box
    trainer = Trainer(setup.cfg, scene)

    def log(point):
        print(f"  [{preset}] {point['train_s']:6.1f} s  it {point['iter']:5d}  "
              f"val {point['val_psnr']:5.2f} dB  {trainer.samples_per_ray:5.1f} samples/ray",
              flush=True)
    curve, reached = common.train_scored(trainer, budget_s, every_s, target, log)
    return {"preset": preset, "minutes_schedule": minutes, "reached_s": reached,
            "final_val_psnr": curve[-1]["val_psnr"], "iterations": trainer.iteration,
            "effective_samples_per_ray": round(trainer.samples_per_ray, 2), "curve": curve}


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.time_to_psnr", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    p.add_argument("--target", type=positive_float, help="validation PSNR to reach (dB)")
    p.add_argument("--reference", choices=sorted(PRESETS),
                   help="train this preset for --minutes first; its final PSNR is the target")
    p.add_argument("--reference-seconds", type=positive_float,
                   help="with --target: the reference's seconds, for the speed-up (default "
                        "--minutes * 60)")
    p.add_argument("--minutes", type=positive_float, default=10.0,
                   help="the run's lr schedule spans this budget (default 10)")
    p.add_argument("--budget", type=positive_float, default=600.0, help="give up after (s)")
    p.add_argument("--every", type=positive_float, default=20.0, help="seconds between scores")
    p.add_argument("--data")
    p.add_argument("--scene", choices=["synthetic"])
    p.add_argument("--out", default="outputs/time_to_psnr")
    args = p.parse_args(argv)
    if (args.target is None) == (args.reference is None):
        raise errors.UsageError("give one of --target DB or --reference PRESET")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    out = errors.output_dir(args.out)
    note = common.load_note()                       # before the matmul peak raises the load
    scene, origin = lookup.load_scene(args.data, 100, args.scene == "synthetic")
    print(origin)
    peak = common.matmul_peak(2.0)
    print(f"numpy matmul peak {peak['gflops']:.0f} GFLOP/s")
    report = {"matmul_peak_gflops": peak["gflops"], "threads": common.threads_info(),
              "load_note": note, "data": origin}
    target, ref_s = args.target, args.reference_seconds or args.minutes * 60
    if args.reference:
        ref = run_preset(args.reference, args.minutes, None, args.minutes * 60,
                          args.minutes * 60 / 5, scene)
        target, report["reference"] = ref["final_val_psnr"], ref
    run = run_preset(args.preset, args.minutes, target, args.budget, args.every, scene)
    speedup = None if run["reached_s"] is None else ref_s / run["reached_s"]
    report.update(target_psnr=target, reference_seconds=ref_s, run=run, speedup=speedup)
    figures.save_json(out / "time_to_psnr.json", report)
    if speedup is None:
        print(f"{args.preset}: did not reach {target:.2f} dB within {args.budget:.0f} s")
    else:
        print(f"{args.preset}: {target:.2f} dB after {run['reached_s']:.0f} s of training "
              f"(scored every {args.every:.0f} s) = {speedup:.2f}x faster than {ref_s:.0f} s")
    print(f"-> {out}/time_to_psnr.json")
    return 0


if __name__ == "__main__":
    sys.exit(errors.run(main))
