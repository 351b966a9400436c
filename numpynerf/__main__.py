"""`python -m numpynerf <command> [flags]`: the package's command line.

    python -m numpynerf train [--preset voxels|cpu|cpu-dense|cs180] [--minutes M] --out DIR
    python -m numpynerf render --checkpoint CKPT --poses POSES.npz --out DIR
    python -m numpynerf eval --checkpoint CKPT --data DATA --split val --out DIR
    python -m numpynerf export --checkpoint CKPT --out scene.ply
    python -m numpynerf view --data DATA [--checkpoint CKPT] [--port 8080]
    python -m numpynerf calibrate PHOTOS --tag-size M --out camera.json
    python -m numpynerf capture SCAN --camera camera.json --tag-size M --out object.npz

`python -m numpynerf <command> --help` lists a command's flags.  `train` writes the
checkpoint that the others read (numpynerf/cli/: one module per command).
"""
from __future__ import annotations

import importlib
import sys

COMMANDS = {"train": "train a NeRF (TensoRF by default; --preset cpu: the PE MLP)",
            "render": "novel views (PNGs and a GIF) of a trained NeRF checkpoint",
            "eval": "PSNR and SSIM of a checkpoint on a split, as the papers report them",
            "export": "the surface of a checkpoint as a coloured point cloud (.ply)",
            "view": "cameras, rays, samples and live renders in a browser (viser)",
            "calibrate": "a phone camera's K and lens from photos of ArUco tags (OpenCV)",
            "capture": "photos of your own object beside a tag -> a data set (object.npz)"}
MODULES = {"train": "cli.train", "render": "cli.render", "eval": "cli.eval", "export": "cli.export",
           "view": "cli.view", "calibrate": "cli.calibrate", "capture": "cli.capture"}


def usage() -> str:
    lines = ["usage: python -m numpynerf <command> [flags]", "", "commands:"]
    lines += [f"  {name:9s} {text}" for name, text in COMMANDS.items()]
    return "\n".join(lines + ["", "python -m numpynerf <command> --help lists its flags"])


def main(argv=None) -> int:
    """Dispatch to a command's main(argv); no or an unknown command prints usage, exit 2."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    if not argv or argv[0] not in COMMANDS:
        problem = f"unknown command {argv[0]!r}" if argv else "no command given"
        print(f"{usage()}\n\nerror: {problem}", file=sys.stderr)
        return 2
    # imported here, not at the top: matplotlib loads slowly
    module = importlib.import_module(f"numpynerf.{MODULES[argv[0]]}")
    return module.main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
