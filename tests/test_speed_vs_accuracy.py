"""benchmarks/speed_vs_accuracy.py: a tiny --quick run, MLP and voxel grids side by side."""
import json

import common
import numpy as np
import speed_vs_accuracy as sva

from numpynerf.data import lookup
from numpynerf.data.scenes import training_scene
from numpynerf.eval import figures
from numpynerf.fields.voxels import voxel_stages


def test_budget_schedule_scales_the_stages_with_the_budget_and_ends_at_final_R():
    assert sva.budget_schedule(129, 30) == "33:0,65:90,129:240"
    assert sva.budget_schedule(65, 150) == "33:0,65:450"
    assert sva.budget_schedule(129, 0.01) == "33:0,65:1,129:2"        # steps still increase
    assert sva.budget_schedule(97, 30) == "33:0,97:90"               # 97 is not nested in 65
    preset = sva.nerf_config("voxels preset", 45)
    for name, (_, overrides) in sva.NERF_CONFIGS.items():
        if "final_R" in overrides:           # the sweep: only R and colour differ, on the cube
            cfg = sva.nerf_config(name, 45)
            assert voxel_stages(cfg.model)[-1][0] == overrides["final_R"]
            assert cfg.replace(voxel_schedule=preset.model.voxel_schedule) == \
                preset.replace(voxel_color=overrides["voxel_color"], fit_box="off")

def test_quick_run_reports_voxels_beside_the_mlp(tmp_path, monkeypatch):
    scene = training_scene(n_train=4, n_val=2, n_test=1, H=12, W=12, n_samples=16)
    monkeypatch.setattr(lookup, "load_scene", lambda *a, **k: (scene, "tiny synthetic scene"))
    monkeypatch.setattr(common, "matmul_peak", lambda seconds: {"gflops": 1.0})
    image = tmp_path / "tiny.png"
    figures.save_png(image, np.random.default_rng(0).random((16, 16, 3)).astype(np.float32))
    results = tmp_path / "result.json"
    assert sva.main(["--quick", "--scene", "synthetic", "--no-torch", "--seconds", "0.4",
                     "--field-seconds", "0.2", "--image", str(image), "--out",
                     str(tmp_path / "out"), "--results", str(results)]) == 0
    values = json.loads(results.read_text())["values"]
    assert set(values["nerf"]) == set(sva.QUICK_NERF)
    voxels = {k: v for k, v in values["nerf"].items() if v["field"] == "voxels"}
    assert len(voxels) == 3
    assert voxels["voxels 65^3 rgb"]["params"] == 4 * 65 ** 3         # the grids at the end
    for run in values["nerf"].values():
        assert run["params"] > 0 and np.isfinite(run["final_val_psnr"]) and run["train_s"] >= 0.4
    assert values["capacity_voxels"]["target_psnr"] == \
        round(values["nerf"][sva.MLP_DEFAULT]["final_val_psnr"], 3)
    assert {r["name"] for r in values["capacity_voxels"]["rows"]} == set(voxels)
    for png in ("nerf_curves.png", "nerf_pareto.png", "field2d_curves.png"):
        assert (tmp_path / "out" / png).is_file()
