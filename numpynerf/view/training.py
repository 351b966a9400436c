"""The viewer of a run that trains (`train --view`), and the viewer class, imported on demand.

viser is an optional extra: `viewer_class` imports numpynerf.view.server only when a viewer is
asked for, and says in one line (UsageError) how to install it when it is missing.  The
`view` command (numpynerf.cli.view), `train --view` and benchmarks/bench_viewer.py build
their viewers through it.
"""
from __future__ import annotations

from numpynerf.errors import UsageError

INSTALL = 'the viewer needs viser, an optional extra: pip install -e ".[viewer]"'


def viewer_class(flag: str = "view"):
    """numpynerf.view.server.Viewer, imported only now (viser is an optional extra);
    UsageError naming `flag` and how to install viser when it is missing."""
    try:
        from numpynerf.view.server import Viewer
    except ImportError:
        raise UsageError(f"{flag}: {INSTALL}") from None
    return Viewer


def say(line: str) -> None:
    print(line, flush=True)


def training_viewer(trainer, port: int, share: float, host: str = "127.0.0.1"):
    """The viewer of `train --view`: the live Trainer's field, renders within `share` of the
    wall time (RenderBudget), a still camera rendered again every second as the field trains."""
    return viewer_class("--view")(trainer, port, host, share=share, refresh_s=1.0, log=say)
