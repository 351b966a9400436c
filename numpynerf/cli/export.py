"""`python -m numpynerf export`: a trained field's surface as a coloured point cloud (PLY).

    python -m numpynerf export --checkpoint outputs/train_lego/checkpoint.npz --out scene.ply

The scene box [-b, b]^3 is sampled at the centres of R^3 cells; a cell whose opacity
1 - exp(-sigma h) crosses --threshold and that has an empty neighbour is a surface point,
coloured by the field (numpynerf.eval.export.surface_points).  With an occupancy grid in the
checkpoint, points in its empty cells are not evaluated (sigma = 0 there, as in rendering).
MeshLab, Blender (File > Import > PLY) and CloudCompare open the file.
"""
from __future__ import annotations

import argparse

from numpynerf.cli import flags as cli
from numpynerf.cli.render import load_model
from numpynerf.eval.export import SkipEmpty, surface_points, write_ply


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m numpynerf export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a checkpoint of demos/train_lego.py")
    p.add_argument("--out", required=True, help="the .ply file to write")
    p.add_argument("--resolution", type=cli.positive_int, default=128,
                   help="cells per side of the sampling grid (default 128)")
    p.add_argument("--threshold", type=cli.open_unit_float, default=0.5,
                   help="opacity of a cell that counts as solid (default 0.5)")
    return p.parse_args(argv)


def export(args) -> int:
    field, cfg, occupancy = load_model(args.checkpoint)
    source = field if occupancy is None else SkipEmpty(field, occupancy)
    xyz, rgb = surface_points(source, cfg.box, args.resolution, args.threshold)
    if not len(xyz):
        raise cli.UsageError(f"--threshold {args.threshold}: no cell of {args.checkpoint} is "
                             "that opaque; try a lower threshold")
    write_ply(args.out, xyz, rgb)
    print(f"{len(xyz)} surface points ({args.resolution}^3 cells over [-{cfg.box:g}, "
          f"{cfg.box:g}]^3) -> {args.out}")
    return 0


def main(argv=None) -> int:
    """`python -m numpynerf export ...`; returns the exit code (2 for bad input)."""
    return cli.command(parse_args, export, argv)
