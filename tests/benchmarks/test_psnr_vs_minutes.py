"""benchmarks/psnr_vs_minutes.py: curves read back from training folders, numbers per minute."""
import json

import pytest

from benchmarks import psnr_vs_minutes as pvm


def write_run(folder, field, finals, per_minute):
    """A metrics.json as train writes it: in-training points, then the all-views final point."""
    curve = [{"iter": 10 * (i + 1), "train_s": 30.0 * (i + 1), "val_psnr": q}
             for i, q in enumerate(per_minute)]
    curve.append({"iter": 10 * len(per_minute), "train_s": 30.0 * len(per_minute),
                  "val_psnr": finals})
    folder.mkdir()
    (folder / "metrics.json").write_text(json.dumps({
        "config": {"field": field, "val_views": 2}, "curve": curve, "final_val_psnr": finals,
        "final_val_ssim": 0.9, "iterations": 10 * len(per_minute), "train_s": curve[-1]["train_s"],
        "params": 1234, "field_mb": 0.1}))
    return folder


def test_at_minutes_takes_the_last_point_at_or_before_each_minute():
    curve = [{"train_s": 30, "val_psnr": 10.0}, {"train_s": 60, "val_psnr": 11.0},
             {"train_s": 90, "val_psnr": 12.0}, {"train_s": 125, "val_psnr": 13.0},
             {"train_s": 125, "val_psnr": 99.0}]                # the final, all-views point
    assert pvm.at_minutes(curve) == {"1": 11.0, "2": 12.0}


def test_chart_and_result_file(tmp_path):
    a = write_run(tmp_path / "a", "voxels", 25.0, [15.0, 18.0, 20.0, 21.0])
    b = write_run(tmp_path / "b", "hashgrid", 22.0, [14.0, 16.0, 17.0, 17.5])
    out, res = tmp_path / "chart.png", tmp_path / "res.json"
    assert pvm.main(["--run", f"vox={a}", "--run", f"hash={b}", "--out", str(out),
                     "--results", str(res)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = json.loads(res.read_text())["values"]["runs"]
    assert [r["label"] for r in rows] == ["vox", "hash"]
    assert rows[0]["final_val_psnr"] == 25.0 and rows[1]["field"] == "hashgrid"
    assert rows[0]["psnr_at_minute"] == {"1": 18.0, "2": 21.0}


@pytest.mark.parametrize("text", ["novalue", "=dir", "label="])
def test_bad_run_flag_is_one_line(text, capsys):
    with pytest.raises(SystemExit) as e:
        pvm.parse_args(["--run", text, "--out", "x.png"])
    assert e.value.code == 2
    assert "--run" in capsys.readouterr().err


def test_missing_metrics_is_named(tmp_path, capsys):
    with pytest.raises(SystemExit):
        pvm.parse_args(["--run", f"x={tmp_path}", "--out", "x.png"])
    assert "metrics.json not found" in capsys.readouterr().err


def test_end_labels_close_together_are_pushed_apart_and_far_ones_stay():
    offsets = pvm.label_offsets([31.38, 23.40, 31.25, 27.93], span=9.0)
    height = lambda i, v: v * 300 / 9.0 + offsets[i]
    assert offsets[1] == offsets[3] == offsets[2] == 0.0          # the lowest of a pair stays
    assert height(0, 31.38) - height(2, 31.25) == pytest.approx(9.0)
    assert pvm.label_offsets([20.0, 30.0], span=11.0) == [0.0, 0.0]
