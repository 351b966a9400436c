"""Tests for numpynerf.eval.export: surface points of an analytic sphere, the PLY writer and reader."""
import numpy as np
import pytest
from tests.helpers import expect_error

from numpynerf.eval.export import read_ply, surface_cells, surface_points, write_ply
from numpynerf.fields.mlp import NeRFMLP

RADIUS, BOX, RES = 0.8, 1.5, 48
CELL = 2 * BOX / RES


class SphereField:
    """A solid ball of radius r (density 50 inside, 0 outside) whose colour depends on the
    view direction: c(x, d) = (1 - d) / 2, so d = -x / |x| gives c = (1 + x / |x|) / 2."""

    def __init__(self, radius=RADIUS, two_outputs=False):
        self.radius, self.two_outputs, self.calls = radius, two_outputs, 0

    def density(self, pts):
        self.calls += 1
        return np.where(np.linalg.norm(pts, axis=1) < self.radius, 50.0, 0.0).astype(np.float32)

    def forward(self, pts, dirs):
        rgb = (0.5 * (1 - dirs)).astype(np.float32)
        sigma = self.density(pts)
        return (sigma, rgb) if self.two_outputs else (sigma, rgb, None)


def test_sphere_surface_points_lie_within_a_cell_of_the_sphere():
    field = SphereField()
    xyz, rgb = surface_points(field, BOX, resolution=RES, chunk=5000)
    assert xyz.dtype == rgb.dtype == np.float32 and xyz.shape == rgb.shape and len(xyz) > 100
    assert field.calls >= RES ** 3 // 5000                   # the density went in chunks
    dist = np.linalg.norm(xyz, axis=1)
    # kept: |x| < r;  a neighbour x +- h e_j has |.| >= r, so |x| >= r - h
    assert dist.max() < RADIUS and dist.min() >= RADIUS - CELL - 1e-6
    np.testing.assert_allclose(rgb, 0.5 * (1 + xyz / dist[:, None]), atol=1e-6)  # d = -x/|x|
    u = np.random.default_rng(0).standard_normal((200, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    assert ((xyz / dist[:, None]) @ u.T).max(axis=0).min() > 0.99   # no direction uncovered
    solid = np.sum(np.linalg.norm(np.stack(np.meshgrid(*[(np.arange(RES) + 0.5) * CELL - BOX] * 3),
                                           -1), axis=-1) < RADIUS)
    assert len(xyz) < solid / 2                               # the shell, not the whole ball


def test_threshold_and_delta():
    # delta = 0.01: inside the ball 1 - exp(-50 * 0.01) = 0.393
    for delta in (1e-3, 0.01):
        xyz, rgb = surface_points(SphereField(), BOX, resolution=16, delta=delta, threshold=0.4)
        assert xyz.shape == rgb.shape == (0, 3)
    assert len(surface_points(SphereField(), BOX, resolution=16, delta=0.01, threshold=0.39)[0])


def test_two_output_forward_and_a_nerf_mlp():
    xyz2, rgb2 = surface_points(SphereField(two_outputs=True), BOX, resolution=16)
    xyz3, rgb3 = surface_points(SphereField(), BOX, resolution=16)
    np.testing.assert_array_equal(xyz2, xyz3)
    np.testing.assert_array_equal(rgb2, rgb3)
    mlp = NeRFMLP(L_x=2, L_d=1, width=16, depth=2, skip=0, color_width=8)
    res, cell = 12, 2 * BOX / 12
    centres = (np.arange(res) + 0.5) * cell - BOX
    grid = np.stack(np.meshgrid(centres, centres, centres, indexing="ij"), -1).reshape(-1, 3)
    opacity = 1 - np.exp(-mlp.density(grid.astype(np.float32)) * cell)     # (res^3,)
    threshold = float(np.median(opacity))
    xyz, rgb = surface_points(mlp, BOX, resolution=res, threshold=threshold, chunk=100)
    assert len(xyz) == surface_cells((opacity > threshold).reshape((res,) * 3)).sum() > 0
    dirs = -xyz / np.linalg.norm(xyz, axis=1, keepdims=True)
    np.testing.assert_allclose(rgb, mlp.forward(xyz, dirs.astype(np.float32))[1], atol=1e-6)


def test_surface_cells_against_a_loop():
    solid = np.random.default_rng(1).uniform(size=(5, 6, 4)) < 0.6
    expected = np.zeros_like(solid)
    for i, j, k in zip(*np.nonzero(solid)):
        for d in np.vstack([np.eye(3, dtype=int), -np.eye(3, dtype=int)]):
            n = np.array([i, j, k]) + d
            inside = np.all(n >= 0) and np.all(n < solid.shape)
            if not inside or not solid[tuple(n)]:
                expected[i, j, k] = True
    np.testing.assert_array_equal(surface_cells(solid), expected)


def test_ply_round_trip_and_header(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.standard_normal((57, 3)).astype(np.float32)
    rgb = rng.uniform(0, 1, (57, 3)).astype(np.float32)
    write_ply(tmp_path / "out" / "cloud.ply", xyz, rgb)
    data = (tmp_path / "out" / "cloud.ply").read_bytes()
    header, body = data.split(b"end_header\n")
    assert header.decode("ascii").splitlines() == [
        "ply", "format binary_little_endian 1.0", "comment written by numpynerf",
        "element vertex 57", "property float x", "property float y", "property float z",
        "property uchar red", "property uchar green", "property uchar blue"]
    assert len(body) == 57 * (3 * 4 + 3)
    xyz_back, rgb_back = read_ply(tmp_path / "out" / "cloud.ply")
    np.testing.assert_array_equal(xyz_back, xyz)
    np.testing.assert_array_equal(rgb_back, np.rint(rgb * 255).astype(np.float32) / 255)
    write_ply(tmp_path / "empty.ply", np.zeros((0, 3)), np.zeros((0, 3)))
    assert read_ply(tmp_path / "empty.ply")[0].shape == (0, 3)
    assert not list((tmp_path / "out").glob(".*"))           # no temporary file left


def test_read_ascii_and_big_endian_ply(tmp_path):
    (tmp_path / "a.ply").write_text(
        "ply\nformat ascii 1.0\ncomment by hand\nelement vertex 2\nproperty float x\n"
        "property float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
        "property uchar blue\nelement face 1\nproperty list uchar int vertex_indices\n"
        "end_header\n0 1 2 255 0 51\n-1.5 0.25 3 0 255 102\n3 0 1 0\n")
    xyz, rgb = read_ply(tmp_path / "a.ply")
    np.testing.assert_allclose(xyz, [[0, 1, 2], [-1.5, 0.25, 3]])
    np.testing.assert_allclose(rgb, [[1, 0, 0.2], [0, 1, 0.4]], atol=1e-7)
    record = np.array([(1.0, 2.0, 3.0)], dtype=[("z", ">f8"), ("x", ">f8"), ("y", ">f8")])
    (tmp_path / "b.ply").write_bytes(
        b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty double z\n"
        b"property double x\nproperty double y\nend_header\n" + record.tobytes())
    xyz, rgb = read_ply(tmp_path / "b.ply")
    np.testing.assert_array_equal(xyz, [[2.0, 3.0, 1.0]])
    assert rgb is None


@pytest.mark.parametrize("content, message", [
    (b"PLY?\n", "not a PLY"),
    (b"ply\nformat binary_little_endian 2.0\nend_header\n", "unsupported PLY format"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n", "end_header"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n1 2 3\n", "expected 2 vertex lines"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n"
     b"property float y\nproperty float z\nend_header\n" + b"\0" * 20, "truncated"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n", "lack"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\nend_header\n1\n",
     "unsupported vertex property"),
])
def test_bad_ply_names_the_file(tmp_path, content, message):
    (tmp_path / "bad.ply").write_bytes(content)
    expect_error(read_ply, tmp_path / "bad.ply", contains=("bad.ply", message))


def test_write_ply_rejects_bad_shapes(tmp_path):
    with pytest.raises(ValueError, match="write_ply"):
        write_ply(tmp_path / "x.ply", np.zeros((4, 3)), np.zeros((3, 3)))
