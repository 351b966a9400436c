"""Tests for numpynerf.cli.flags: the capture flags (passed on as data.lookup.load_scene's
keywords) and how a command runs (argparse's exit code for --help or a bad flag, then run's)."""
import argparse

from numpynerf.cli import flags
from numpynerf.data.checks import DataError


def parser():
    p = argparse.ArgumentParser(prog="cmd")
    flags.add_capture_flags(p)
    return p


def test_the_capture_flags_become_load_scenes_keywords():
    assert flags.capture_options(parser().parse_args([])) == dict(downscale=1, skip_missing=False,
                                                                 holdout=8)
    args = parser().parse_args(["--downscale", "4", "--skip-missing", "--holdout", "10"])
    assert flags.capture_options(args) == dict(downscale=4, skip_missing=True, holdout=10)


def test_a_command_exits_with_argparses_code_else_with_runs(capsys):
    seen = []

    def action(args):
        seen.append(args.downscale)
        if args.downscale == 3:
            raise DataError("cap: no such folder")
        return 0
    parse = parser().parse_args
    assert flags.command(parse, action, ["--downscale", "2"]) == 0 and seen == [2]
    assert flags.command(parse, action, ["--downscale", "0"]) == 2       # argparse refused it
    assert "argument --downscale" in capsys.readouterr().err and seen == [2]   # no action
    assert flags.command(parse, action, ["--help"]) == 0
    assert "--skip-missing" in capsys.readouterr().out and seen == [2]
    assert flags.command(parse, action, ["--downscale", "3"]) == 2       # run: bad input
    assert capsys.readouterr().err == "error: cap: no such folder\n" and seen == [2, 3]
