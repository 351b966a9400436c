"""Tests for numpynerf.eval.probe: the machine's speed, probed once at the start of a run and
again at its end, and recorded in every result file."""
import json

from numpynerf.eval import figures


def test_a_result_file_records_the_machine_speed_at_the_start_and_end_of_its_run(tmp_path,
                                                                                 monkeypatch):
    from numpynerf.eval import probe
    monkeypatch.setattr(probe, "_START", None)
    rates = probe.machine_probe(seconds=0.05, n=256, copy_mib=4)
    assert rates["matmul_gflops"] > 0.1 and rates["copy_gbs"] > 0.01     # finite, positive
    assert probe.at_start() is probe.at_start()                         # the first probe is kept
    figures.save_result(tmp_path / "r.json", {"x": 1})
    speed = json.loads((tmp_path / "r.json").read_text())["machine"]["speed"]
    assert speed["at_start"] == probe.at_start()
    assert speed["at_end"]["matmul_gflops"] > 0 and speed["at_end"]["copy_gbs"] > 0
    monkeypatch.setattr(probe, "_START", None)                          # a run that took none
    figures.save_result(tmp_path / "r2.json", {"x": 1})
    assert json.loads((tmp_path / "r2.json").read_text())["machine"]["speed"]["at_start"] is None
