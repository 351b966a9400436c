"""The benchmarks: measurements of numpynerf's speed and accuracy, and the helpers they share.

Each benchmark is a module of this package, run from the repository root as

    python -m benchmarks.NAME --help          # e.g. python -m benchmarks.speed_vs_accuracy --quick

and writes what it measured as JSON: its full report under outputs/ (--out, each benchmark's
own default folder), and with --results a small result file for the docs under docs/results/
(figures.save_result: the values, the command, the machine).

The benchmarks: bench_fit2d, bench_nerf, bench_render, bench_scatter, bench_viewer,
bench_voxel_step, bench_scaling (seconds per step or view, against a matmul peak or a baseline);
speed_vs_accuracy, stability_map, fit2d_budget, voxel_plateau (sweeps over configurations);
time_to_psnr, psnr_vs_minutes, llff_synthetic.  What they share: common (timing, matmul peak,
threads, scored runs, FLOP counts, output), sweep (the runner of the sweeps: a list of
configurations, each a task on local processes, --workers N, or a dask.distributed cluster,
--scheduler tcp://HOST:PORT),
step_breakdown (time per stage), speed_charts and fit2d_runs (speed_vs_accuracy's charts and
2D fits), stability (stability_map's cells), torch_models (the PyTorch baselines),
render_worker (bench_render's worker process).

They use numpynerf as a library (numpynerf.settings for flag types, numpynerf.errors for
one-line errors and exit codes), never the package of the `python -m numpynerf` commands.
"""
