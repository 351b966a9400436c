"""`python -m numpynerf export`: a trained field's surface as a coloured point cloud (PLY).

    python -m numpynerf export --checkpoint outputs/train_lego/checkpoint.npz --out scene.ply

The scene box [-b, b]^3 is sampled at the centres of R^3 cells; a cell whose opacity
1 - exp(-sigma h) crosses --threshold and that has an empty neighbour is a surface point,
coloured by the field (numpynerf.eval.export.surface_points).  With an occupancy grid in the
checkpoint, points in its empty cells are not evaluated (sigma = 0 there, as in rendering).
MeshLab, Blender (File > Import > PLY) and CloudCompare open the file.

A field that lives in other coordinates than the world's is sampled in its own box and its
points are mapped back: a contracted capture (--space contract) through the inverse
contraction (render.contraction.uncontract_points; points at the edge of the ball, far
away, are left out); a forward-facing capture in NDC through the inverse of its NDC map
(render.ndc.world_points), which needs the capture's camera: --data FOLDER (with its
--downscale), the points then in the frame of the capture's mean camera.
"""
from __future__ import annotations

import argparse

import numpy as np

from numpynerf.cli import flags as cli
from numpynerf.cli.render import load_model
from numpynerf.data import lookup
from numpynerf.eval.export import SkipEmpty, surface_points, write_ply
from numpynerf.render.contraction import uncontract_points
from numpynerf.render.ndc import NDC, world_points
from numpynerf.train.runs import field_box


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m numpynerf export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a checkpoint of demos/train_lego.py")
    p.add_argument("--out", required=True, help="the .ply file to write")
    p.add_argument("--resolution", type=cli.positive_int, default=128,
                   help="cells per side of the sampling grid (default 128)")
    p.add_argument("--threshold", type=cli.open_unit_float, default=0.5,
                   help="opacity of a cell that counts as solid (default 0.5)")
    p.add_argument("--data", help="an NDC field's capture folder (LLFF): its camera maps the "
                   "points back to the world")
    cli.add_capture_flags(p)
    return p.parse_args(argv)


def to_world(args, cfg, xyz: np.ndarray) -> np.ndarray:
    """Surface points of the field's own coordinates -> world points (module docstring);
    rows that have no world point (far past the contracted ball) become NaN."""
    if cfg.space == "contract":
        return uncontract_points(xyz)
    if cfg.ndc != "on":
        return xyz
    if args.data is None:
        raise cli.UsageError(f"--data: {args.checkpoint} is a field in normalised device "
                             "coordinates; give its capture folder to map the points back")
    scene, _ = lookup.load_scene(args.data, **cli.capture_options(args))
    ndc = NDC.of_camera(scene.K, scene.H, scene.W)
    xyz = np.array(xyz, np.float64)
    xyz[:, 2] = np.minimum(xyz[:, 2], 1 - 2 * ndc.near / (10 * scene.far))   # z' = 1: infinity
    return world_points(xyz, ndc.ax, ndc.ay, ndc.near)


def export(args) -> int:
    field, cfg, occupancy = load_model(args.checkpoint)
    source = field if occupancy is None else SkipEmpty(field, occupancy)
    box = field_box(cfg)
    xyz, rgb = surface_points(source, box, args.resolution, args.threshold)
    xyz = to_world(args, cfg, xyz)
    keep = np.isfinite(xyz).all(axis=1)
    xyz, rgb = xyz[keep].astype(np.float32), rgb[keep]
    if not len(xyz):
        raise cli.UsageError(f"--threshold {args.threshold}: no cell of {args.checkpoint} is "
                             "that opaque; try a lower threshold")
    write_ply(args.out, xyz, rgb)
    print(f"{len(xyz)} surface points ({args.resolution}^3 cells over [-{box:g}, "
          f"{box:g}]^3" + ("" if cfg.space != "contract" and cfg.ndc != "on" else
                          ", mapped back to the world") + f") -> {args.out}")
    return 0


def main(argv=None) -> int:
    """`python -m numpynerf export ...`; returns the exit code (2 for bad input)."""
    return cli.command(parse_args, export, argv)
