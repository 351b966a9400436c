"""Tests for numpynerf.cli.view, the view command: without viser it says how to install it.  The
command in a real browser: tests/view/test_server.py."""
import sys


def test_view_without_viser_says_how_to_install(monkeypatch, capsys):
    from numpynerf.cli import view
    monkeypatch.setitem(sys.modules, "viser", None)          # import viser -> ImportError
    monkeypatch.delitem(sys.modules, "numpynerf.view.server", raising=False)
    assert view.main(["--scene", "synthetic"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install -e ".[viewer]"' in err[0]
