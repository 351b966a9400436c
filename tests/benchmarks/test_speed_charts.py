"""benchmarks/speed_charts.py: the kinds of run and how each is drawn, the image size of older
reports, and the fronts of the charts."""
from benchmarks import speed_charts as charts


def test_kind_of_knows_the_compact_fields_and_each_kind_is_drawn_differently():
    assert charts.kind_of({"field": "tensorf"}) == "tensorf"
    assert charts.kind_of({"field": "hashgrid"}) == "hashgrid"
    assert charts.kind_of({"field": "mlp", "framework": "torch"}) == "torch"
    assert charts.kind_of({"name": "L=6 w=128 constant"}) == "mlp"          # a 2D fit
    styles = charts.KIND_STYLE.values()
    for key in ("marker", "color", "label"):
        assert len({str(s[key]) for s in styles}) == len(charts.KIND_STYLE)


def test_resolution_of_reads_older_reports_from_their_config():
    assert charts.resolution_of({"resolution": 200, "config": {}}) == 200
    assert charts.resolution_of({"config": {"preset": "cpu", "resolution": 200}}) == 200
    assert charts.resolution_of({"config": {"preset": "cpu"}}) == 100


def test_params_front_keeps_the_runs_nothing_smaller_beats():
    runs = [dict(name=n, params=p, final_val_psnr=q) for n, p, q in [
        ("a", 1000, 20.0), ("b", 2000, 19.0), ("c", 3000, 25.0), ("d", 3000, 24.0),
        ("e", 500, 18.0), ("f", 10 ** 6, 25.0), ("g", 10 ** 7, 26.5)]]
    assert [r["name"] for r in charts.params_front(runs)] == ["e", "a", "c", "g"]
    assert charts.params_front([]) == []
    assert charts.pareto_front([(3, 1.0), (1, 2.0), (2, 2.0)]) == [(1, 2.0)]
