"""Exporting a trained field: a coloured point cloud of its surface, as a PLY file.

Surface.  The field's density is queried at the centres of an R^3 grid of cells covering the
scene box [-b, b]^3 (cell size h = 2b / R).  A cell is *solid* when a sample of length delta
there would be mostly opaque,
    alpha = 1 - exp(-sigma delta) > threshold          (delta = h unless given),
and on the *surface* when it is solid and at least one of its 6 neighbours is not (cells
outside the grid count as not solid, so a solid touching the box gets a surface there too).
Only surface cells are kept: the inside of a solid is invisible and would only bloat the file.

Colour.  The colour of a NeRF depends on the view direction d.  Each point x is coloured as seen
by a camera on an origin-centred sphere, outside x and looking at it:
    d = -x / |x|        (d = -z at the origin),
the direction from such a camera towards the point, as the training cameras (on a sphere around
the object, looking inwards) saw it.

PLY 1.0 (Turk 1994; what MeshLab, Blender and CloudCompare open): an ASCII header, then one
record per vertex.  write_ply writes binary_little_endian records (float x, y, z; uchar red,
green, blue); read_ply also reads ASCII and big-endian files with any property order.
"""
from __future__ import annotations

import numpy as np

from numpynerf.data.checks import DataError
from numpynerf.files import atomic_save
from numpynerf.render.pipeline import compact, density_at

PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
             "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
             "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
             "float64": "f8"}
PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
VERTEX_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                         ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def _centres(box: float, resolution: int) -> np.ndarray:
    """(R,) float32 cell centres along one axis:  -b + (i + 1/2) h,  h = 2b / R."""
    return (-box + (np.arange(resolution) + 0.5) * (2.0 * box / resolution)).astype(np.float32)


def _grid_points(axis: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """(P, 3) points of the cells with flat indices (P,) into the (R, R, R) grid (x, y, z)."""
    i, j, k = np.unravel_index(flat, (len(axis),) * 3)
    return np.stack([axis[i], axis[j], axis[k]], axis=1)                 # (P, 3)


def surface_cells(solid: np.ndarray) -> np.ndarray:
    """(R, R, R) bool: solid cells with at least one of their 6 neighbours not solid."""
    padded = np.pad(solid, 1, constant_values=False)                     # (R+2, R+2, R+2)
    inner = padded[1:-1, 1:-1, 1:-1]
    for axis in range(3):
        for shift in (-1, 1):
            inner = inner & np.roll(padded, shift, axis=axis)[1:-1, 1:-1, 1:-1]
    return solid & ~inner


def surface_points(field, box: float, resolution: int = 128, threshold: float = 0.5,
                   delta: float | None = None, chunk: int = 65536):
    """Points and colours of the field's surface (module docstring).

    Args:
        field: has density(pts (P, 3)) -> (P,) and forward(pts, dirs) -> (sigma, rgb[, cache]).
        box: b, the half-size of the scene box [-b, b]^3.
        resolution: R cells per axis (R^3 density queries, `chunk` at a time).
        threshold: opacity 1 - exp(-sigma delta) above which a cell is solid.
        delta: sample length for that opacity; None: the cell size 2b / R.
    Cost: R^3 density queries, then one forward per surface point.  The default NeRFMLP
    (width 256, depth 8) answers ~24k density queries per second on one CPU core, so R = 128
    (2.1M queries) takes ~1.5 minutes and R = 64 ~11 s.
    Returns:
        xyz: (M, 3) float32 surface cell centres.   rgb: (M, 3) float32 in [0, 1].
    """
    axis = _centres(box, resolution)
    delta = 2.0 * box / resolution if delta is None else float(delta)
    sigma = np.empty(resolution ** 3, dtype=np.float32)                  # flat (R, R, R)
    for start in range(0, sigma.size, chunk):
        flat = np.arange(start, min(start + chunk, sigma.size))
        sigma[start:start + chunk] = field.density(_grid_points(axis, flat))
    solid = (1.0 - np.exp(-sigma * delta) > threshold).reshape((resolution,) * 3)
    xyz = _grid_points(axis, np.flatnonzero(surface_cells(solid)))      # (M, 3)
    norm = np.linalg.norm(xyz, axis=1, keepdims=True)                    # (M, 1)
    dirs = np.where(norm > 0, -xyz / np.maximum(norm, 1e-12), [0.0, 0.0, -1.0])
    rgb = np.empty((len(xyz), 3), dtype=np.float32)
    for start in range(0, len(xyz), chunk):
        out = field.forward(xyz[start:start + chunk], dirs[start:start + chunk].astype(np.float32))
        rgb[start:start + chunk] = out[1]                                # (sigma, rgb[, cache])
    return xyz.astype(np.float32), np.clip(rgb, 0.0, 1.0)


class SkipEmpty:
    """A field whose density is 0 in the occupancy grid's empty cells, without evaluating them
    there (the same skipping as rendering); colour comes from the field itself."""

    def __init__(self, field, occupancy):
        self.field, self.occupancy = field, occupancy

    def density(self, pts):
        return density_at(self.field, pts, compact(self.occupancy, pts))

    def forward(self, pts, dirs):
        return self.field.forward(pts, dirs)


def ply_header(n_vertices: int) -> bytes:
    """The header write_ply writes: PLY 1.0, binary little-endian, x y z red green blue."""
    lines = ["ply", "format binary_little_endian 1.0", "comment written by numpynerf",
             f"element vertex {n_vertices}"]
    lines += [f"property {'float' if np.dtype(t).kind == 'f' else 'uchar'} {name}"
              for name, (t, _) in VERTEX_DTYPE.fields.items()]
    return ("\n".join(lines + ["end_header"]) + "\n").encode("ascii")


def write_ply(path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    """Write a coloured point cloud as a binary PLY, atomically (files.atomic_save).

    Args:
        xyz: (M, 3) float positions.   rgb: (M, 3) float in [0, 1] (stored as 8 bits) or uint8.
    """
    xyz, rgb = np.asarray(xyz), np.asarray(rgb)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or rgb.shape != xyz.shape:
        raise ValueError(f"write_ply: xyz {xyz.shape} and rgb {rgb.shape}; expected (M, 3) each")
    colour = rgb if rgb.dtype == np.uint8 else np.rint(np.clip(rgb, 0, 1) * 255).astype(np.uint8)
    vertices = np.empty(len(xyz), dtype=VERTEX_DTYPE)
    for c, name in enumerate("xyz"):
        vertices[name] = xyz[:, c]
    for c, name in enumerate(("red", "green", "blue")):
        vertices[name] = colour[:, c]

    def write(f):
        f.write(ply_header(len(xyz)))
        f.write(vertices.tobytes())
    atomic_save(path, write, ".ply", size=len(ply_header(len(xyz))) + vertices.nbytes)


def _parse_header(f, path):
    """(format, number of vertices, [(name, PLY type)] of the vertex element); f at the data."""
    if f.readline().strip() != b"ply":
        raise DataError(f"{path}: is not a PLY file (the first line is not 'ply')")
    fmt, n_vertices, props, element = None, None, [], None
    for line in iter(f.readline, b""):
        words = line.decode("ascii", "replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            if fmt is None or n_vertices is None:
                raise DataError(f"{path}: PLY header lacks a format or an 'element vertex' line")
            return fmt, n_vertices, props
        if words[0] == "format":
            if len(words) != 3 or words[1] not in PLY_FORMATS or words[2] != "1.0":
                raise DataError(f"{path}: unsupported PLY format line {line.strip()!r}")
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            element = words[1]
            if element == "vertex":
                n_vertices = int(words[2])
            elif n_vertices is None and int(words[2]) > 0:
                raise DataError(f"{path}: element {element!r} comes before 'vertex'; only files "
                                "that start with their vertices are supported")
        elif words[0] == "property" and element == "vertex":
            if len(words) != 3 or words[1] not in PLY_TYPES:
                raise DataError(f"{path}: unsupported vertex property {line.strip()!r}")
            props.append((words[2], words[1]))
        elif words[0] not in ("element", "property"):
            raise DataError(f"{path}: unexpected PLY header line {line.strip()!r}")
    raise DataError(f"{path}: PLY header has no end_header line (truncated?)")


def _read_vertices(f, path, fmt: str, n: int, props) -> dict:
    """name -> (n,) array of each vertex property, from the data after the header."""
    if fmt == "ascii":
        rows = [line.split() for line in f.read().decode("ascii", "replace").splitlines()
                if line.strip()][:n]
        if len(rows) < n or any(len(row) != len(props) for row in rows):
            raise DataError(f"{path}: expected {n} vertex lines of {len(props)} numbers each "
                            "(truncated?)")
        table = np.array(rows, dtype=np.float64).reshape(n, len(props))  # (n, n_props)
        return {name: table[:, c] for c, (name, _) in enumerate(props)}
    dtype = np.dtype([(name, PLY_FORMATS[fmt] + PLY_TYPES[kind]) for name, kind in props])
    data = f.read(n * dtype.itemsize)
    if len(data) < n * dtype.itemsize:
        raise DataError(f"{path}: {len(data)} bytes of vertex data, expected "
                        f"{n * dtype.itemsize} for {n} vertices (truncated?)")
    records = np.frombuffer(data, dtype=dtype, count=n)
    return {name: records[name] for name, _ in props}


def read_ply(path):
    """Read the vertices of a PLY file (what write_ply writes, ASCII and big-endian too).

    Returns:
        xyz: (M, 3) float32.
        rgb: (M, 3) float32 in [0, 1] (integer colours / their maximum, 255 for uchar), or
            None when the vertices have no red, green, blue properties.
    """
    with open(path, "rb") as f:
        fmt, n, props = _parse_header(f, path)
        columns = _read_vertices(f, path, fmt, n, props)
    kinds = dict(props)
    missing = [name for name in "xyz" if name not in kinds]
    if missing:
        raise DataError(f"{path}: vertices lack property {', '.join(missing)}; they have "
                        f"{', '.join(kinds) or 'none'}")
    xyz = np.stack([columns[name] for name in "xyz"], axis=1).astype(np.float32)
    names = ("red", "green", "blue")
    if not all(name in kinds for name in names):
        return xyz, None
    scale = [1.0 if np.dtype(PLY_TYPES[kinds[name]]).kind == "f"
             else float(np.iinfo(PLY_TYPES[kinds[name]]).max) for name in names]
    rgb = np.stack([columns[name] / s for name, s in zip(names, scale)], axis=1)
    return xyz, rgb.astype(np.float32)
