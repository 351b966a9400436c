"""Tests for numpynerf.fields.color_heads: each head's backward against finite differences
(float64), the spherical-harmonics constants against their defining integrals, and the extremes."""
import numpy as np
import pytest

from numpynerf.fields.color_heads import MLPHead, RGBHead, SHHead, make_head, sh_basis
from numpynerf.nn.gradcheck import check_backward, check_params


def unit_dirs(n, rng):
    d = rng.standard_normal((n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def head_pair(head, dirs):
    def forward(f):
        return head.forward(f, dirs)

    def backward(drgb, cache):
        return (head.backward(drgb, cache),)
    return forward, backward


@pytest.mark.parametrize("head", [RGBHead(), SHHead(0), SHHead(1), SHHead(2),
                                  MLPHead(features=4, hidden=8, L_d=2, dtype=np.float64)],
                         ids=["rgb", "sh0", "sh1", "sh2", "mlp"])
def test_grad_head_wrt_features(head):
    rng = np.random.default_rng(0)
    dirs = unit_dirs(6, rng)
    f = rng.standard_normal((6, head.channels))
    result = check_backward(*head_pair(head, dirs), [f], full=True)
    assert result, result.failures[:3]
    assert result.max_rel_error < 1e-6


def test_grad_mlp_head_wrt_its_parameters():
    rng = np.random.default_rng(1)
    head = MLPHead(features=4, hidden=8, L_d=2, dtype=np.float64)
    dirs, f = unit_dirs(7, rng), rng.standard_normal((7, 4))
    drgb = rng.standard_normal((7, 3))
    for g in head.grads.values():
        g.fill(0)
    _, cache = head.forward(f, dirs)
    head.backward(drgb, cache)
    result = check_params(lambda: float(np.sum(drgb * head.forward(f, dirs)[0])),
                          head.params, head.grads, full=False, n_random=6)
    assert result, result.failures[:3]


def test_mlp_head_from_a_generator_with_reused_buffers_computes_the_same():
    """rng= draws the same initialisation as seed=; reuse=True changes where the layers keep
    their arrays, not a single bit of the outputs or gradients."""
    rng = np.random.default_rng(3)
    dirs, f, drgb = unit_dirs(9, rng), rng.standard_normal((9, 4)), rng.standard_normal((9, 3))
    plain = MLPHead(features=4, hidden=8, L_d=2, seed=5, dtype=np.float64)
    shared = MLPHead(features=4, hidden=8, L_d=2, dtype=np.float64,
                     rng=np.random.default_rng(5), reuse=True)
    assert list(shared.params) == ["in.Wa", "in.Wb", "in.b", "out.1.W", "out.1.b"]
    for head in (plain, shared):
        for g in head.grads.values():
            g.fill(0)
    for _ in range(2):                                        # the buffers' second use too
        outputs = []
        for head in (plain, shared):
            rgb, cache = head.forward(f, dirs)
            rgb = rgb.copy()
            outputs.append((rgb, head.backward(drgb.copy(), cache).copy()))
        for a, b in zip(*outputs):
            np.testing.assert_array_equal(a, b)
    for k in plain.params:
        np.testing.assert_array_equal(plain.params[k], shared.params[k], err_msg=k)
        np.testing.assert_array_equal(plain.grads[k], shared.grads[k], err_msg=k)


def test_wrong_sh_backward_fails():
    rng = np.random.default_rng(2)
    head, dirs = SHHead(1), unit_dirs(5, rng)
    forward, _ = head_pair(head, dirs)

    def without_sigmoid_derivative(drgb, cache):
        rgb, Y = cache
        return ((drgb[:, :, None] * Y[:, None, :]).reshape(len(drgb), -1),)
    assert not check_backward(forward, without_sigmoid_derivative,
                              [rng.standard_normal((5, 12))], full=True)


def test_sh_basis_is_orthonormal_on_the_sphere():
    """int Y_i Y_j dOmega = [i = j]: Monte-Carlo-free, on a Fibonacci lattice of 20k points."""
    n = 20000
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z * z)
    dirs = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    Y = sh_basis(dirs, 2)                                       # (n, 9)
    gram = Y.T @ Y * (4 * np.pi / n)
    np.testing.assert_allclose(gram, np.eye(9), atol=1e-3)


def test_sh_degree_0_is_view_independent_and_bad_degrees_raise():
    rng = np.random.default_rng(3)
    head = SHHead(0)
    f = rng.standard_normal((1, 3)).repeat(4, axis=0)
    rgb, _ = head.forward(f, unit_dirs(4, rng))
    np.testing.assert_allclose(rgb, rgb[:1].repeat(4, axis=0), rtol=1e-14)
    with pytest.raises(ValueError, match="degree"):
        SHHead(3)
    with pytest.raises(ValueError, match="colour model"):
        make_head("plenoctree")


@pytest.mark.parametrize("kind, options", [("rgb", {}), ("sh", {"degree": 2}),
                                           ("mlp", {"features": 3, "hidden": 4})])
def test_heads_stay_finite_for_huge_features(kind, options):
    rng = np.random.default_rng(4)
    head = make_head(kind, **options)
    f = np.array([1e4, -1e4, 0.0] * head.channels, np.float32)[:head.channels][None].repeat(2, 0)
    f = f.astype(np.float32)
    dirs = unit_dirs(2, rng).astype(np.float32)
    rgb, cache = head.forward(f, dirs)
    df = head.backward(np.ones((2, 3), np.float32), cache)
    assert np.isfinite(rgb).all() and ((rgb >= 0) & (rgb <= 1)).all()
    assert np.isfinite(df).all()
