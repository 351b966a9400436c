"""benchmarks/speed_vs_accuracy.py: the configurations, a report's capacity answers and charts,
and a tiny --quick run on two local worker processes."""
import json

import numpy as np
from tests.helpers import stub_scene

from benchmarks import common
from benchmarks import speed_vs_accuracy as sva
from numpynerf import errors
from numpynerf.data import lookup
from numpynerf.data.scenes import training_scene
from numpynerf.eval import figures
from numpynerf.train.kinds.voxels import voxel_stages
from numpynerf.train.runs import fit_to_scene


def test_budget_schedule_scales_the_stages_with_the_budget_and_ends_at_final_R():
    assert sva.budget_schedule(129, 30) == "33:0,65:90,129:240"
    assert sva.budget_schedule(65, 150) == "33:0,65:450"
    assert sva.budget_schedule(129, 0.01) == "33:0,65:1,129:2"        # steps still increase
    assert sva.budget_schedule(97, 30) == "33:0,97:90"               # 97 is not nested in 65
    preset = sva.nerf_config("voxels preset", 45)
    for name, (_, overrides) in sva.NERF_CONFIGS.items():
        if "final_R" in overrides:      # only the schedule and the named settings differ
            cfg = sva.nerf_config(name, 45)
            assert voxel_stages(cfg.model)[-1][0] == overrides["final_R"]
            others = {k: v for k, v in overrides.items() if k != "final_R"}
            assert cfg.replace(voxel_schedule=preset.model.voxel_schedule) == \
                preset.replace(**others)


def test_the_fitted_65_run_keeps_its_last_stage_where_the_image_would_ask_for_129():
    c2ws = np.tile(np.eye(4), (2, 1, 1))
    c2ws[:, 2, 3] = 4.03                                 # lego's footprint at 100 px: 0.029
    scene = stub_scene(focal=138.9, c2ws_train=c2ws)
    cfg = sva.nerf_config("voxels fitted, R 65", 150)
    assert cfg.model.fit_box == "on" and cfg.model.voxel_schedule == "33:0,65:450"
    fitted, _ = fit_to_scene(cfg, scene, ("voxel_schedule",))
    assert fitted.model.voxel_schedule == "33:0,65:450"
    assert fit_to_scene(cfg, scene)[0].model.voxel_schedule == "33:0,129:450"


def test_the_compact_fields_are_configured_with_their_presets_settings():
    vm = {name: sva.nerf_config(name, 150).model for name in sva.NERF_CONFIGS
          if name.startswith("tensorf VM")}
    assert sorted((m.tensorf_density_rank, m.tensorf_appearance_rank) for m in vm.values()) == \
        [(8, 24), (16, 48), (32, 96)]
    assert {m.tensorf_mode for m in vm.values()} == {"vm"}
    cp = sva.nerf_config("tensorf CP 48/144", 150)
    assert cp.model.tensorf_mode == "cp" and cp.field == "tensorf"
    hashes = [sva.nerf_config(n, 150).model.hash_table_log2 for n in sva.NERF_CONFIGS
              if n.startswith("hash 2^")]
    assert hashes == [13, 15, 17]
    at_200 = {sva.nerf_config(n, 150).field for n in sva.NERF_CONFIGS if n.endswith("200 px")}
    assert at_200 == {"mlp", "voxels", "tensorf", "hashgrid"}
    preset = sva.NeRFConfig.preset("hashgrid", minutes=2.5)
    assert sva.nerf_config("hash preset, 200 px", 150) == preset.replace(resolution=200)


def test_the_jobs_are_every_configuration_once_the_pytorch_baseline_last():
    forward = sva.forward_rows
    for quick in (False, True):
        names, fits = sva.jobs(sva.parse_args(["--quick"] if quick else []))
        assert names[-1] is None and len(set(names)) == len(names)
        assert names[:-1] == list(sva.QUICK_NERF if quick else sva.NERF_CONFIGS) + list(
            forward.QUICK_FORWARD if quick else forward.FORWARD_CONFIGS)
        assert fits == (sva.fit2d_runs.QUICK if quick else sva.fit2d_runs.CONFIGS)
        lego, _ = sva.jobs(sva.parse_args(["--group", "lego"] + ["--quick"] * quick))
        assert lego == list(sva.QUICK_NERF if quick else sva.NERF_CONFIGS) + [None]
    names, _ = sva.jobs(sva.parse_args(["--no-torch"]))
    assert None not in names
    names, fits = sva.jobs(sva.parse_args(["--group", "forward"]))
    assert names == list(forward.FORWARD_CONFIGS) and fits == []


def run_row(name, field="mlp", params=1000, psnr=20.0, resolution=100):
    """A report row as summary() writes it, without training."""
    curve = [{"iter": i, "train_s": 1.0 * i, "val_psnr": psnr - 3 + i, "train_psnr": psnr}
             for i in range(1, 4)]
    return {"name": name, "field": field, "config": {}, "resolution": resolution,
            "params": params, "params_mb": params * 4 / 1e6, "effective_samples_per_ray": 8.0,
            "iterations": 3, "train_s": 3.0, "final_val_psnr": psnr, "curve": curve}


def report_of(rows, fits, seconds=3.0):
    """A report as measure() writes it, of made-up rows."""
    fit = [{"name": n, "config": {}, "iterations": 10, "params": 5, "final_psnr": 20.0,
            "curve": [{"iter": 10, "train_s": 1.0, "psnr": 20.0}]} for n in fits]
    return {"quick": False, "seconds_per_config": seconds, "field_seconds_per_config": 2.0,
            "workers": 2, "scheduler": None, "wall_s": 10.0, "matmul_peak_gflops": 50.0,
            "threads": {}, "load_note": None, "speed": None, "torch_version": None,
            "nerf": rows, "field2d": fit}


FORWARD_ROW = dict(run_row("forward: voxels in NDC", "voxels", 3_000_000, 26.0),
                   scene="forward-facing cards_128x96, 128 x 96 px")
ROWS = [run_row(sva.TORCH_CONFIG, psnr=15.0), FORWARD_ROW,
        run_row("grid w64", params=30000, psnr=16.0),
        run_row("grid w256", params=350000, psnr=18.0),
        run_row("voxels preset", "voxels", 3_000_000, 27.0),
        run_row("hash preset, 200 px", "hashgrid", 430000, 22.0, 200),
        run_row(sva.MLP_DEFAULT, params=93000, psnr=17.0),
        run_row("voxels 65^3 rgb", "voxels", 1_100_000, 23.0),
        run_row("tensorf VM 8/24 (preset)", "tensorf", 3_200_000, 25.0),
        run_row("voxels preset, 200 px", "voxels", 3_000_000, 26.0, 200)]


def test_a_report_answers_the_capacity_questions_and_draws_every_chart(tmp_path):
    out, results = tmp_path / "out", tmp_path / "result.json"
    report = report_of(ROWS, ["L=6 w=128 constant", "L=6 w=128 cosine"])
    args = sva.parse_args(["--results", str(results)])
    assert sva.finish(report, args, out) == 0
    saved = json.loads((out / "speed_vs_accuracy.json").read_text())
    assert [r["name"] for r in saved["nerf"]] == [r["name"] for r in ROWS]
    values = json.loads(results.read_text())["values"]
    assert set(values["nerf"]) == {r["name"] for r in ROWS} and values["workers"] == 2
    assert values["nerf"]["hash preset, 200 px"]["resolution"] == 200
    assert values["capacity_mlp"]["target_psnr"] == 15.0                  # the dense model's
    assert values["capacity_mlp"]["smallest"] == "grid w64"
    assert {r["name"] for r in values["capacity_voxels"]["rows"]} == \
        {"voxels preset", "voxels 65^3 rgb"}                             # 100 px only
    assert values["nerf"][FORWARD_ROW["name"]]["scene"] == FORWARD_ROW["scene"]
    for png in ("nerf_curves.png", "nerf_pareto.png", "nerf_params.png", "field2d_curves.png",
                "forward_curves.png"):
        assert (out / png).stat().st_size > 0
    again = tmp_path / "again"
    assert sva.main(["--replot", str(out / "speed_vs_accuracy.json"), "--out", str(again)]) == 0
    assert (again / "nerf_params.png").is_file() and (again / "nerf_pareto.png").is_file()


def test_replot_of_a_file_that_is_not_a_report_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"nerf": []}))
    code = errors.run(lambda: sva.main(["--replot", str(bad), "--out", str(tmp_path / "o")]))
    err = capsys.readouterr().err.strip()
    assert code == errors.EXIT_BAD_INPUT and "\n" not in err and "--replot" in err


def test_quick_run_on_two_local_workers(tmp_path, monkeypatch):
    """The --quick sweep as tasks on two worker processes (forked after the monkeypatches,
    so they see the tiny scene): every configuration, in the list's order."""
    scene = training_scene(n_train=4, n_val=2, n_test=1, H=12, W=12, n_samples=16)
    monkeypatch.setattr(lookup, "load_scene", lambda *a, **k: (scene, "tiny synthetic scene"))
    monkeypatch.setattr(common, "matmul_peak", lambda seconds: {"gflops": 1.0})
    image = tmp_path / "tiny.png"
    figures.save_png(image, np.random.default_rng(0).random((16, 16, 3)).astype(np.float32))
    flags = ["--quick", "--group", "lego", "--scene", "synthetic", "--no-torch",
             "--seconds", "0.4",
             "--field-seconds", "0.2", "--image", str(image)]
    results = tmp_path / "result.json"
    assert sva.main(flags + ["--workers", "2", "--out", str(tmp_path / "out"),
                             "--results", str(results)]) == 0
    values = json.loads(results.read_text())["values"]
    assert set(values["nerf"]) == set(sva.QUICK_NERF)
    assert len(values["field2d"]) == len(sva.fit2d_runs.QUICK)
    fields = {v["field"] for v in values["nerf"].values()}
    assert fields == {"mlp", "voxels", "tensorf", "hashgrid"}
    voxels = {k: v for k, v in values["nerf"].items() if v["field"] == "voxels"}
    assert voxels["voxels 65^3 rgb"]["params"] == 4 * 65 ** 3         # the grids at the end
    for run in values["nerf"].values():
        assert run["params"] > 0 and np.isfinite(run["final_val_psnr"]) and run["train_s"] >= 0.4
        assert run["resolution"] == 100 and run["params_mb"] == round(run["params"] * 4 / 1e6, 3)
    assert values["capacity_voxels"]["target_psnr"] == \
        round(values["nerf"][sva.MLP_DEFAULT]["final_val_psnr"], 3)
    assert {r["name"] for r in values["capacity_voxels"]["rows"]} == set(voxels)
    for png in ("nerf_curves.png", "nerf_pareto.png", "nerf_params.png", "field2d_curves.png"):
        assert (tmp_path / "out" / png).is_file()


def test_a_quick_forward_run_trains_its_rows_on_the_capture_given(tmp_path, monkeypatch):
    from numpynerf.data.cards import save_cards
    monkeypatch.setattr(common, "matmul_peak", lambda seconds: {"gflops": 1.0})
    save_cards(tmp_path / "cards", 10, 24, 32)
    results = tmp_path / "result.json"
    assert sva.main(["--group", "forward", "--quick", "--forward-seconds", "0.3",
                     "--forward-data", str(tmp_path / "cards"), "--out", str(tmp_path / "out"),
                     "--results", str(results)]) == 0
    values = json.loads(results.read_text())["values"]
    assert set(values["nerf"]) == set(sva.forward_rows.QUICK_FORWARD)
    assert values["forward_seconds_per_config"] == 0.3 and values["field2d"] == {}
    for row in values["nerf"].values():
        assert row["scene"] == "forward-facing cards, 32 x 24 px" and row["train_s"] >= 0.3
        assert np.isfinite(row["final_val_psnr"])
    assert (tmp_path / "out/forward_curves.png").is_file()
    assert not (tmp_path / "out/nerf_curves.png").exists()
