"""benchmarks/stability_map.py: a map's cells are the product of its axes, in the order its
panels draw them."""
import pytest

from benchmarks import stability_map


@pytest.mark.parametrize("size", ["quick", "full"])
def test_forward_map_axes(monkeypatch, tmp_path, size):
    """One cell per (rank, lr, TV) of FORWARD[size], one panel per rank in map_forward.png."""
    calls = []

    def fake_cell(scene, lr, tv, density_rank, iters):
        calls.append((density_rank, lr, tv, iters))
        return {"lr": lr, "tv": tv, "density_rank": density_rank, "psnr": 20.0 + lr,
                "class": "trained", "diagnosis": ""}

    monkeypatch.setattr(stability_map, "run_forward_cell", fake_cell)
    cells = stability_map.map_forward(None, tmp_path, quick=size == "quick")
    ranks, lrs, tvs, iters = stability_map.FORWARD[size]
    assert calls == [(r, lr, tv, iters) for r in ranks for lr in lrs for tv in tvs]
    assert len(cells) == len(calls) and (tmp_path / "map_forward.png").stat().st_size > 0
    assert {"tv", "density_rank"} <= set(stability_map.KEEP)


def test_the_forward_maps_capture_is_the_cards_with_every_8th_view_held_out(tmp_path):
    scene = stability_map.forward_scene(tmp_path)
    views, H, W = stability_map.CARDS
    assert scene.forward_facing and scene.images_train.shape == (views - 2, H, W, 3)
    assert len(scene.images_val) == 2 and (tmp_path / f"cards_{W}x{H}").is_dir()
    again = stability_map.forward_scene(tmp_path)                  # the folder is kept
    assert (again.images_train == scene.images_train).all()


@pytest.mark.parametrize("size", ["quick", "full"])
def test_tensorf_map_axes(monkeypatch, tmp_path, size):
    """One cell per (rank, TV, lr, L1) of TENSORF[size], one panel per rank and TV weight in
    map_tensorf.png (named by its rank alone where the map has one TV weight: --quick)."""
    calls = []

    def fake_cell(scene, lr, l1, density_rank, tv, iters):
        calls.append((density_rank, tv, lr, l1, iters))
        return {"lr": lr, "l1": l1, "tv": tv, "density_rank": density_rank, "psnr": 20.0 + lr,
                "class": "trained", "diagnosis": ""}

    monkeypatch.setattr(stability_map, "run_tensorf_cell", fake_cell)
    cells = stability_map.map_tensorf(None, tmp_path, quick=size == "quick")
    ranks, tvs, lrs, l1s, iters = stability_map.TENSORF[size]
    assert calls == [(r, tv, lr, l1, iters) for r in ranks for tv in tvs for lr in lrs
                     for l1 in l1s]
    assert len(cells) == len(calls) and (tmp_path / "map_tensorf.png").stat().st_size > 0
    assert len({c["panel"] for c in cells}) == len(ranks) * len(tvs)
    assert cells[0]["panel"] == ("density rank 4 (appearance 12)" + ", TV 0" * (len(tvs) > 1))
    assert {"l1", "density_rank"} <= set(stability_map.KEEP)
    assert stability_map.map_names("voxels,tensorf") == ["voxels", "tensorf"]


def test_the_2d_nerf_and_voxel_maps_run_their_cells_row_by_row(monkeypatch, tmp_path):
    """Each map's cells in the order its heatmap reads them: rows (lr) outer, columns inner;
    a panelled map panel by panel."""
    calls = []

    def fake(kind, **keys):
        calls.append((kind, *keys.values()))
        return {**keys, "psnr": 20.0, "class": "trained", "diagnosis": ""}

    monkeypatch.setattr(stability_map, "crop_image", lambda flag: None)
    monkeypatch.setattr(stability_map, "run_2d_cell",
                        lambda img, lr, L, iters: fake("2d", lr=lr, L=L))
    monkeypatch.setattr(stability_map, "run_nerf_cell",
                        lambda scene, lr, density_activation, samples, iters: fake(
                            "nerf", lr=lr, density_activation=density_activation,
                            samples=samples))
    monkeypatch.setattr(stability_map, "run_voxel_cell",
                        lambda scene, lr, tv, alpha_init, iters: fake(
                            "voxels", alpha_init=alpha_init, lr=lr, tv=tv))
    cells = stability_map.map_2d(None, tmp_path, quick=True)
    assert [c[1:] for c in calls] == [(lr, L) for lr in [1e-3, 1e-2, 1e-1, 1.0]
                                      for L in [0, 4, 10]]
    assert len(cells) == 12 and (tmp_path / "map_2d.png").is_file()
    calls.clear()
    stability_map.map_nerf(None, tmp_path, quick=True)
    assert [c[1:] for c in calls] == [(lr, act, 16) for lr in stability_map.LRS_NERF
                                      for act in ("relu", "softplus")]
    calls.clear()
    stability_map.map_voxels(None, tmp_path, quick=True)
    lrs, tvs, alphas, _ = stability_map.VOXELS["quick"]
    assert [c[1:] for c in calls] == [(a, lr, tv) for a in alphas for lr in lrs for tv in tvs]
