"""Tests for numpynerf.data.scenes: the analytic field, its cameras, its images and its npz file."""
import numpy as np
import pytest

from numpynerf.data import scenes
from numpynerf.data.npz import load_lego
from numpynerf.data.scene import Scene
from numpynerf.render import poses
from numpynerf.render.cameras import get_rays, intrinsics
from numpynerf.render.rays import deltas, sample_along_rays
from numpynerf.render.volrend import volrend

H = W = 32
N_TRAIN, N_VAL, N_TEST = 6, 2, 60


@pytest.fixture(scope="module")
def dataset():
    """make_scene's data set: a dict of uint8 images and float32 poses, as an npz holds them."""
    return scenes.make_scene(n_train=N_TRAIN, n_val=N_VAL, n_test=N_TEST, H=H, W=W)


def primitive(name):
    return next(prim for prim in scenes.PRIMITIVES if prim.name == name)


def test_layout_shapes_dtypes(dataset):
    assert dataset["images_train"].shape == (N_TRAIN, H, W, 3)
    assert dataset["images_val"].shape == (N_VAL, H, W, 3)
    assert dataset["images_train"].dtype == dataset["images_val"].dtype == np.uint8
    for key, n in (("c2ws_train", N_TRAIN), ("c2ws_val", N_VAL), ("c2ws_test", N_TEST)):
        assert dataset[key].shape == (n, 4, 4) and dataset[key].dtype == np.float32
    assert dataset["acc_train"].shape == (N_TRAIN, H, W)
    assert dataset["acc_train"].dtype == np.float32
    assert dataset["focal"] == pytest.approx(277.78 / 200 * W, rel=1e-4)
    assert isinstance(dataset["focal"], float)
    assert (dataset["near"], dataset["far"]) == (2.0, 6.0)


def test_images_show_the_object(dataset):
    for split in ("train", "val"):
        images, acc = dataset[f"images_{split}"], dataset[f"acc_{split}"]
        assert images.mean() > 15
        covered = (acc > 0.5).mean(axis=(1, 2))                      # (N,) share of the frame
        assert np.all((covered > 0.1) & (covered < 0.7)), covered
        assert images[acc < 1e-3].max() <= 1                        # over black
        assert np.all((acc >= 0) & (acc <= 1 + 1e-6))


def test_poses_are_rigid_and_look_at_the_origin(dataset):
    c2ws = np.concatenate([dataset["c2ws_train"], dataset["c2ws_val"], dataset["c2ws_test"]])
    R, eye = c2ws[:, :3, :3].astype(np.float64), c2ws[:, :3, 3].astype(np.float64)
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-6)
    np.testing.assert_array_equal(c2ws[:, 3], np.broadcast_to([0, 0, 0, 1], (len(c2ws), 4)))
    np.testing.assert_allclose(np.linalg.norm(eye, axis=1), poses.RADIUS, rtol=1e-6)
    forward = R[:, :, 2]                                             # camera +z in the world
    closest = eye - np.einsum("nj,nj->n", eye, forward)[:, None] * forward   # (N, 3)
    assert np.abs(closest).max() < 1e-5                              # principal ray hits 0
    assert np.all(np.einsum("nj,nj->n", eye, forward) < 0)           # looking towards it
    elevation = np.degrees(np.arcsin(eye[:, 2] / poses.RADIUS))
    assert np.all((elevation > 9.99) & (elevation < 60.01))
    np.testing.assert_allclose(elevation[-N_TEST:], scenes.TEST_ELEVATION, atol=1e-4)
    assert np.all(R[:, 2, 1] < 0)                                    # camera +y points down
    np.testing.assert_allclose(R[:, 2, 0], 0, atol=1e-6)             # horizon is level


def test_test_poses_go_round_a_circle(dataset):
    azimuth = np.degrees(np.arctan2(dataset["c2ws_test"][:, 1, 3], dataset["c2ws_test"][:, 0, 3]))
    steps = np.diff(np.unwrap(np.radians(azimuth)))
    np.testing.assert_allclose(np.degrees(steps), 360 / N_TEST, atol=1e-3)


def test_deterministic_in_the_seed(dataset):
    again = scenes.make_scene(n_train=N_TRAIN, n_val=N_VAL, n_test=N_TEST, H=H, W=W)
    for key in dataset:
        np.testing.assert_array_equal(again[key], dataset[key], err_msg=key)
    other = scenes.make_scene(n_train=2, n_val=1, n_test=3, H=8, W=8, seed=1)
    assert not np.allclose(other["c2ws_train"], dataset["c2ws_train"][:2])


def test_saved_npz_loads_as_lego(dataset, tmp_path):
    path = tmp_path / "scene.npz"
    scenes.save_scene(path, dataset)
    lego = load_lego(path)
    assert (lego.H, lego.W) == (H, W)
    assert lego.focal == pytest.approx(dataset["focal"])
    np.testing.assert_array_equal(lego.images_train, dataset["images_train"] / np.float32(255))
    for key in ("c2ws_train", "c2ws_val", "c2ws_test"):
        np.testing.assert_array_equal(getattr(lego, key), dataset[key])
    with np.load(path) as npz:
        assert npz["focal"].shape == () and npz["focal"].dtype == np.float64


def test_training_scene_is_the_data_set_as_a_scene(dataset):
    scene = scenes.training_scene(n_train=N_TRAIN, n_val=N_VAL, n_test=N_TEST, H=H, W=W)
    assert isinstance(scene, Scene) and scene.layout == "synthetic"
    assert (scene.H, scene.W) == (H, W) and scene.focal == dataset["focal"]
    assert (scene.near, scene.far, scene.box, scene.K) == (2.0, 6.0, None, None)
    for split in ("train", "val"):
        images = getattr(scene, f"images_{split}")
        assert images.dtype == np.float32
        np.testing.assert_array_equal(images, dataset[f"images_{split}"] / np.float32(255))
        np.testing.assert_array_equal(getattr(scene, f"acc_{split}"), dataset[f"acc_{split}"])
    np.testing.assert_array_equal(scene.c2ws_test, dataset["c2ws_test"])
    np.testing.assert_array_equal(scene.video_path, dataset["c2ws_test"])


def test_field_values_and_overlap_rule():
    inside = np.array([prim.centre for prim in scenes.PRIMITIVES], dtype=np.float32)  # (K, 3)
    sigma, rgb = scenes.scene_density_color(inside)
    assert sigma.dtype == rgb.dtype == np.float32 and rgb.shape == (len(inside), 3)
    np.testing.assert_allclose(sigma, scenes.SIGMA_MAX, rtol=1e-3)
    corners = np.array([[1.2, 1.2, 1.2], [-1.2, 1.2, -1.2], [0.0, 0.0, 1.19]])
    sigma, rgb = scenes.scene_density_color(corners)
    np.testing.assert_array_equal(sigma, 0)
    np.testing.assert_array_equal(rgb, 0)
    # Plate top meets the red block's bottom at z = -0.48: both are at SIGMA_MAX / 2 there,
    # and just above (below) the contact the red block (plate) is the denser and gives colour.
    plate, red = primitive("plate"), primitive("red block")
    contact = np.array([[-0.45, -0.25, -0.48], [-0.45, -0.25, -0.47], [-0.45, -0.25, -0.49]])
    sigma, rgb = scenes.scene_density_color(contact)
    np.testing.assert_allclose(sigma[0], scenes.SIGMA_MAX / 2, rtol=1e-3)
    top = scenes.AMBIENT + (1 - scenes.AMBIENT) * scenes.LIGHT[2]    # shade of a +z face
    bottom = scenes.AMBIENT                                          # a -z face, unlit
    np.testing.assert_allclose(rgb[1], bottom * np.array(red.albedo), rtol=1e-5)
    np.testing.assert_allclose(rgb[2], top * np.array(plate.albedo), rtol=1e-5)
    assert sigma[1] > sigma[0] and sigma[2] > sigma[0]


def test_ties_keep_the_first_primitive():
    # Exact ties are rare in float32, so force one: the same box twice, the second with
    # another albedo; the colour of the first must stay.
    plate = primitive("plate")
    twin = plate._replace(name="twin", albedo=(0.0, 0.0, 1.0))
    sigma = np.zeros(1, np.float32)
    rgb = np.zeros((1, 3), np.float32)
    x = np.zeros((1, 3), np.float32)                                 # the centre of both
    scenes._add_primitive(plate, x, np.array([0]), sigma, rgb)
    first = rgb.copy()
    scenes._add_primitive(twin, x, np.array([0]), sigma, rgb)
    np.testing.assert_array_equal(rgb, first)


def test_primitives_fit_in_the_cube():
    for prim in scenes.PRIMITIVES:
        extent = np.abs(prim.centre) + np.broadcast_to(prim.size, (3,)) + scenes.MARGIN
        assert np.all(extent <= 1.2), prim.name


@pytest.mark.parametrize("name, surface, direction", [
    ("red block", (-0.45, -0.55, -0.28), (0.0, -1.0, 0.35)),        # its -y face
    ("blue pillar", (0.79, -0.45, 0.5), (1.0, 0.0, 0.3)),            # its +x face
    ("green ball", None, (0.0, -1.0, 0.35)),                         # front of the ball
])
def test_centre_pixel_has_the_primitive_colour(name, surface, direction):
    prim = primitive(name)
    direction = np.array(direction) / np.linalg.norm(direction)
    if surface is None:
        surface = np.array(prim.centre) + prim.size * direction
    eye = np.array(surface) + 3.5 * direction
    rgb, acc = scenes.render_scene_view(9, 9, 12.5, poses.look_at(eye, surface))
    # Odd size: pixel (4, 4) is centred on the principal point, the ray through `surface`.
    just_inside = np.array(surface) - 0.03 * direction                # beneath the soft edge
    expected = scenes.scene_density_color(just_inside[None])[1][0]
    np.testing.assert_allclose(rgb[4, 4], expected, atol=0.02)
    assert acc[4, 4] > 0.99


def test_render_matches_brute_force_volrend():
    """The clipped, culled renderer against plain volrend over [near, far], many samples."""
    c2w = poses.sphere_poses(np.array([40.0]), np.array([25.0]))[0]
    rays_o, rays_d = get_rays(12, 12, intrinsics(17.0, 12, 12), c2w.astype(np.float64))
    rays_o, rays_d = rays_o.astype(np.float32), rays_d.astype(np.float32)
    t, pts = sample_along_rays(rays_o, rays_d, 2.0, 6.0, 4096, perturb=False)
    sigma, color = scenes.scene_density_color(pts.reshape(-1, 3))
    ref, _ = volrend(sigma.reshape(t.shape), color.reshape(t.shape + (3,)), deltas(t, 6.0))
    rgb, acc = scenes.render_scene_rays(rays_o, rays_d, n_samples=512)
    assert 0.2 < ref["acc"].mean() < 0.9                             # the view shows both
    np.testing.assert_allclose(acc, ref["acc"], atol=0.01)
    np.testing.assert_allclose(rgb, ref["rgb"], atol=0.03)
    assert np.abs(rgb - ref["rgb"]).mean() < 3e-3


def test_rays_that_miss_are_black():
    rays_o = np.array([[0.0, 0.0, 4.0], [4.0, 0.0, 0.0]])
    rays_d = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])            # away from the scene
    rgb, acc = scenes.render_scene_rays(rays_o, rays_d)
    np.testing.assert_array_equal(rgb, 0)
    np.testing.assert_array_equal(acc, 0)
