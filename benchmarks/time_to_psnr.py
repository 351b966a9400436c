"""Training seconds a preset needs to reach a validation PSNR (all validation views).

    python benchmarks/time_to_psnr.py --target 22.43             # the default (grid) preset
    python benchmarks/time_to_psnr.py --reference cpu-dense       # first find the target: what
                                                                  # cpu-dense reaches in 10 min

The run trains `--preset` (default cpu) with the lr schedule of a `--minutes` run (default 10,
as `python demos/train_lego.py --minutes 10`) and scores all validation views every `--every`
seconds of training (evaluation is not counted); it stops at the first score >= target, or at
`--budget` seconds.  The speed-up is reference seconds / seconds to reach.  Writes
OUT/time_to_psnr.json (default OUT = outputs/time_to_psnr).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "demos"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import common                                                     # noqa: E402
import train_lego                                                 # noqa: E402
from numpynerf import cli, figures                                # noqa: E402
from numpynerf.training import NeRFConfig, Trainer                # noqa: E402


def train_until(preset, minutes, target, budget_s, every_s, scene):
    """Train preset with a `minutes` schedule; score every every_s; stop at target or budget."""
    cfg = NeRFConfig(**{**train_lego.PRESETS[preset], "iters": 10 ** 9, "minutes": minutes,
                        "checkpoint_every": 10 ** 9})
    trainer = Trainer(cfg, scene)
    next_eval, reached = every_s, None
    while trainer.train_s < budget_s:
        loss = trainer.step()
        if trainer.train_s >= next_eval or trainer.train_s >= budget_s:
            next_eval += every_s
            val = trainer.evaluate()[0]
            trainer.record(val, loss)
            print(f"  [{preset}] {trainer.train_s:6.1f} s  it {trainer.iteration:5d}  "
                  f"val {val:5.2f} dB  {trainer.samples_per_ray:5.1f} samples/ray", flush=True)
            if target is not None and val >= target:
                reached = trainer.train_s
                break
    return {"preset": preset, "minutes_schedule": minutes, "reached_s": reached,
            "final_val_psnr": trainer.curve[-1]["val_psnr"], "iterations": trainer.iteration,
            "effective_samples_per_ray": round(trainer.samples_per_ray, 2),
            "curve": trainer.curve}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(train_lego.PRESETS), default="cpu")
    p.add_argument("--target", type=cli.positive_float, help="validation PSNR to reach (dB)")
    p.add_argument("--reference", choices=sorted(train_lego.PRESETS),
                   help="train this preset for --minutes first; its final PSNR is the target")
    p.add_argument("--reference-seconds", type=cli.positive_float,
                   help="with --target: the reference's seconds, for the speed-up (default "
                        "--minutes * 60)")
    p.add_argument("--minutes", type=cli.positive_float, default=10.0,
                   help="the run's lr schedule spans this budget (default 10)")
    p.add_argument("--budget", type=cli.positive_float, default=600.0, help="give up after (s)")
    p.add_argument("--every", type=cli.positive_float, default=20.0, help="seconds between scores")
    p.add_argument("--data")
    p.add_argument("--scene", choices=["synthetic"])
    p.add_argument("--out", default="outputs/time_to_psnr")
    args = p.parse_args(argv)
    if (args.target is None) == (args.reference is None):
        raise cli.UsageError("give one of --target DB or --reference PRESET")
    out = cli.output_dir(args.out)
    note = common.load_note()                       # before the matmul peak raises the load
    scene = train_lego.load_scene(argparse.Namespace(data=args.data, scene=args.scene), 100)
    peak = common.matmul_peak(2.0)
    print(f"numpy matmul peak {peak['gflops']:.0f} GFLOP/s")
    report = {"matmul_peak_gflops": peak["gflops"], "threads": common.threads_info(),
              "load_note": note}
    target, ref_s = args.target, args.reference_seconds or args.minutes * 60
    if args.reference:
        ref = train_until(args.reference, args.minutes, None, args.minutes * 60,
                          args.minutes * 60 / 5, scene)
        target, report["reference"] = ref["final_val_psnr"], ref
    run = train_until(args.preset, args.minutes, target, args.budget, args.every, scene)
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
    sys.exit(cli.run(main))
