"""numpynerf's models in plain PyTorch, as a speed (and sanity) baseline for the benchmarks.

Only the benchmarks import this module, and only when torch is installed: PyTorch is never a
dependency of numpynerf.  Everything is float32 on the CPU with 2 intra-op threads, written
the obvious way (nn.Linear, torch.cat, autograd), no compilation.

Same layouts as numpynerf:
    gamma(x) = [x, sin(2^0 pi x), cos(2^0 pi x), ..., sin(2^{L-1} pi x), cos(2^{L-1} pi x)],
        one (sin, cos) block of d features per frequency (numpynerf/nn/encoding.py)
    Field2D:  gamma_L(x) -> n_hidden x [Linear width + ReLU] -> Linear 3 -> Sigmoid
    NeRFMLP:  trunk of `depth` Linear+ReLU, layer `skip` (1-based) sees [h, gamma_x(x)];
              sigma = ReLU(Linear_1(h)); f = Linear_width(h);
              rgb = sigmoid(Linear_3(ReLU(Linear_cw([f, gamma_d(d)]))))
    volrend:  T_i = exp(-sum_{j<i} sigma_j delta_j) (cumsum in log space, no cumprod),
              w_i = T_i (1 - exp(-sigma_i delta_i)), C = sum_i w_i c_i + (1 - sum_i w_i) c_bg
The `from_numpy` constructors copy a numpynerf model's parameters (numpy W is (Din, Dout),
torch's weight is (Dout, Din)), so both start from the same initialisation.  `TorchRun` is a
whole NeRF run trained by PyTorch, with the step()/iteration/train_s/evaluate() that
numpynerf.train.loop.train expects of a run.
"""
from __future__ import annotations

import math
import time

import numpy as np
import torch
from torch import nn

from numpynerf.data.scene import Scene
from numpynerf.nn.losses import image_psnr
from numpynerf.nn.optim import budget_schedule
from numpynerf.render.cameras import intrinsics
from numpynerf.render.pipeline import RaySamples, ray_samples
from numpynerf.render.rays import RaysData
from numpynerf.render.views import render_view
from numpynerf.train.runs import build_field, view_settings

torch.set_num_threads(2)

PHASE_FLOAT64_FROM_L = 13     # as numpynerf.nn.encoding: float64 phase for large L


def encoded_width(d: int, L: int) -> int:
    return d * (2 * L + 1)


def positional_encoding(x: torch.Tensor, L: int) -> torch.Tensor:
    """x (N, d) -> (N, d (2L + 1)) in numpynerf's feature order."""
    n, d = x.shape
    if L == 0:
        return x
    phase_dtype = torch.float64 if L >= PHASE_FLOAT64_FROM_L else x.dtype
    freqs = (2.0 ** torch.arange(L, dtype=torch.float64) * math.pi).to(phase_dtype)   # (L,)
    phase = x.to(phase_dtype)[:, None, :] * freqs[None, :, None]                    # (N, L, d)
    sc = torch.stack([torch.sin(phase), torch.cos(phase)], dim=2).to(x.dtype)        # (N, L, 2, d)
    return torch.cat([x, sc.reshape(n, 2 * L * d)], dim=1)


def _copy_linear(lin: nn.Linear, W: np.ndarray, b: np.ndarray) -> None:
    with torch.no_grad():
        lin.weight.copy_(torch.from_numpy(np.ascontiguousarray(W.T)))
        lin.bias.copy_(torch.from_numpy(np.ascontiguousarray(b)))


def n_params(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))


# ---------------------------------------------------------------- 2D field
class Field2DTorch(nn.Module):
    """coords (N, 2) in [0, 1] -> rgb (N, 3)."""

    def __init__(self, L=10, width=256, n_hidden=3):
        super().__init__()
        self.L = L
        layers, d = [], encoded_width(2, L)
        for _ in range(n_hidden):
            layers += [nn.Linear(d, width), nn.ReLU()]
            d = width
        layers += [nn.Linear(d, 3), nn.Sigmoid()]
        self.net = nn.Sequential(*layers)

    def forward(self, coords: torch.Tensor) -> torch.Tensor:
        return self.net(positional_encoding(coords, self.L))

    @classmethod
    def from_numpy(cls, np_model) -> "Field2DTorch":
        """A copy of a numpynerf.fields.mlp.Field2D (same shapes, same parameter values)."""
        model = cls(np_model.L, np_model.width, np_model.n_hidden)
        np_linears = [layer for layer in np_model.net.layers if "W" in layer.params]
        t_linears = [m for m in model.net if isinstance(m, nn.Linear)]
        assert len(np_linears) == len(t_linears)
        for src, dst in zip(np_linears, t_linears):
            _copy_linear(dst, src.params["W"], src.params["b"])
        return model


# ---------------------------------------------------------------- NeRF MLP
class NeRFTorch(nn.Module):
    """pts, dirs (P, 3) -> sigma (P,), rgb (P, 3).  Layers counted from 1 as in numpynerf."""

    def __init__(self, L_x=10, L_d=4, width=256, depth=8, skip=5, color_width=128):
        super().__init__()
        if skip and not 2 <= skip <= depth:
            raise ValueError(f"skip must be 0 or in [2, depth={depth}], got {skip}")
        self.L_x, self.L_d, self.skip = L_x, L_d, skip
        dx, dd = encoded_width(3, L_x), encoded_width(3, L_d)
        self.trunk = nn.ModuleList()
        for i in range(1, depth + 1):           # layer i; the skip layer sees [h, gamma_x]
            d_in = dx if i == 1 else width + (dx if i == skip else 0)
            self.trunk.append(nn.Linear(d_in, width))
        self.sigma_head = nn.Linear(width, 1)
        self.feature = nn.Linear(width, width)
        self.color_in = nn.Linear(width + dd, color_width)
        self.color_out = nn.Linear(color_width, 3)

    def forward(self, pts: torch.Tensor, dirs: torch.Tensor):
        pe_x = positional_encoding(pts, self.L_x)                 # (P, 63)
        pe_d = positional_encoding(dirs, self.L_d)                # (P, 27)
        h = pe_x
        for i, layer in enumerate(self.trunk, start=1):
            if i == self.skip:
                h = torch.cat([h, pe_x], dim=1)                   # [h_{skip-1}, gamma_x(x)]
            h = torch.relu(layer(h))
        sigma = torch.relu(self.sigma_head(h))[:, 0]              # (P,)
        f = self.feature(h)                                       # (P, width), no activation
        c = torch.relu(self.color_in(torch.cat([f, pe_d], dim=1)))
        rgb = torch.sigmoid(self.color_out(c))                    # (P, 3)
        return sigma, rgb

    @classmethod
    def from_numpy(cls, m) -> "NeRFTorch":
        """A copy of a numpynerf.fields.mlp.NeRFMLP with ReLU density (same shapes and values)."""
        if m.density_activation != "relu":
            raise ValueError("NeRFTorch implements the ReLU density only")
        width = m.head.params["W"].shape[0]          # head = [density | feature] in one Linear
        trunk_np = [l for l in m.trunk_a.layers if "W" in l.params]
        skip = 0
        if m.skip_layer is not None:
            skip = len(trunk_np) + 1
            trunk_np += [m.skip_layer] + [l for l in m.trunk_b.layers if "W" in l.params]
        color_width = m.color_head.first.params["Wa"].shape[1]
        model = cls(m.L_x, m.L_d, width, len(trunk_np), skip, color_width)
        for layer, src in zip(model.trunk, trunk_np):
            if "Wa" in src.params:          # LinearCat: [h, gamma] W = h Wa + gamma Wb
                W = np.concatenate([src.params["Wa"], src.params["Wb"]], axis=0)
            else:
                W = src.params["W"]
            _copy_linear(layer, W, src.params["b"])
        hW, hb = m.head.params["W"], m.head.params["b"]
        _copy_linear(model.sigma_head, hW[:, :1], hb[:1])
        _copy_linear(model.feature, hW[:, 1:], hb[1:])
        ci = m.color_head.first.params
        _copy_linear(model.color_in, np.concatenate([ci["Wa"], ci["Wb"]], axis=0), ci["b"])
        lin = [l for l in m.color_head.rest.layers if "W" in l.params][0]
        _copy_linear(model.color_out, lin.params["W"], lin.params["b"])
        return model


@torch.no_grad()
def copy_to_numpy(model: NeRFTorch, m) -> None:
    """The reverse of NeRFTorch.from_numpy: write model's parameters into the NeRFMLP m (same
    architecture), so numpynerf's renderer can score a PyTorch-trained model."""
    def w(lin):
        return lin.weight.detach().numpy().T, lin.bias.detach().numpy()
    trunk_np = [l for l in m.trunk_a.layers if "W" in l.params]
    if m.skip_layer is not None:
        trunk_np += [m.skip_layer] + [l for l in m.trunk_b.layers if "W" in l.params]
    for layer, dst in zip(model.trunk, trunk_np):
        W, b = w(layer)
        if "Wa" in dst.params:
            na = dst.params["Wa"].shape[0]
            dst.params["Wa"][...], dst.params["Wb"][...] = W[:na], W[na:]
        else:
            dst.params["W"][...] = W
        dst.params["b"][...] = b
    (sW, sb), (fW, fb) = w(model.sigma_head), w(model.feature)
    m.head.params["W"][...] = np.concatenate([sW, fW], axis=1)
    m.head.params["b"][...] = np.concatenate([sb, fb])
    W, b = w(model.color_in)
    na = m.color_head.first.params["Wa"].shape[0]
    m.color_head.first.params["Wa"][...], m.color_head.first.params["Wb"][...] = W[:na], W[na:]
    m.color_head.first.params["b"][...] = b
    lin = [l for l in m.color_head.rest.layers if "W" in l.params][0]
    lin.params["W"][...], lin.params["b"][...] = w(model.color_out)


def volrend(sigma: torch.Tensor, rgb: torch.Tensor, delta: torch.Tensor,
            background: torch.Tensor | None = None) -> torch.Tensor:
    """sigma (N, S), rgb (N, S, 3), delta (N, S) -> colour (N, 3); background (3,) or None
    (black)."""
    tau = sigma * delta
    log_T = -torch.cumsum(tau, dim=1)                                        # -sum_{j<=i}
    log_T = torch.cat([torch.zeros_like(log_T[:, :1]), log_T[:, :-1]], dim=1)  # -sum_{j<i}
    weights = torch.exp(log_T) * (-torch.expm1(-tau))                         # T_i alpha_i
    color = torch.einsum("ns,nsc->nc", weights, rgb)
    if background is not None:
        color = color + (1 - weights.sum(dim=1, keepdim=True)) * background  # T_{S+1} c_bg
    return color


# ---------------------------------------------------------------- training steps
def set_lr(opt: torch.optim.Optimizer, lr: float) -> None:
    for group in opt.param_groups:
        group["lr"] = lr


def make_adam(model: nn.Module, lr: float) -> torch.optim.Adam:
    """Adam as numpynerf.nn.optim.Adam: betas (0.9, 0.999), eps 1e-8, bias-corrected."""
    return torch.optim.Adam(model.parameters(), lr=lr, betas=(0.9, 0.999), eps=1e-8)


def field2d_step(model: Field2DTorch, opt, coords: np.ndarray, colors: np.ndarray) -> float:
    """One Adam step on MSE(F(coords), colors); numpy inputs (N, 2), (N, 3).  Returns the loss."""
    x, y = torch.from_numpy(coords), torch.from_numpy(colors)
    opt.zero_grad(set_to_none=False)
    loss = torch.mean((model(x) - y) ** 2)
    loss.backward()
    opt.step()
    return float(loss.detach())


@torch.no_grad()
def render_field(model: Field2DTorch, H: int, W: int, chunk: int = 65536) -> np.ndarray:
    """The whole image (H, W, 3) from the field, at numpynerf's pixel centres."""
    from numpynerf.train.fit2d import pixel_coords
    coords = torch.from_numpy(pixel_coords(H, W))
    out = torch.cat([model(coords[i:i + chunk]) for i in range(0, H * W, chunk)])
    return out.numpy().reshape(H, W, 3)


def nerf_step(model: NeRFTorch, opt, samples: RaySamples, target: np.ndarray,
              micro_batch: int, background: np.ndarray | None = None) -> float:
    """One Adam step on the batch MSE of rendered colours, as numpynerf's Trainer.step.

    Inputs (numpy float32) as numpynerf.render.pipeline.ray_samples returns them for N rays: target
    (N, 3), and for the M rays that meet the box samples.hit (M,) their indices, samples.dirs
    (M, 3), samples.pts (M, S, 3), samples.delta (M, S).  Missed rays render as the
    background (a constant loss, no gradient).  The hit rays go through `micro_batch` rays at
    a time, each chunk's loss weighted by 1 / (3 N) so the accumulated gradient is the
    full-batch one.  Every sample goes through the MLP (no occupancy grid).  Returns the MSE.
    """
    N = len(target)
    M, S = samples.delta.shape
    bg = np.zeros(3, np.float32) if background is None else np.asarray(background, np.float32)
    missed = np.ones(N, bool)
    missed[samples.hit] = False
    sq_sum = float(np.sum(np.square(target[missed] - bg, dtype=np.float64)))
    pts_t, d_t = torch.from_numpy(samples.pts), torch.from_numpy(samples.dirs)
    delta_t = torch.from_numpy(samples.delta)
    target_t = torch.from_numpy(np.ascontiguousarray(target[samples.hit]))
    bg_t = None if background is None else torch.from_numpy(bg)
    opt.zero_grad(set_to_none=False)
    for i in range(0, M, micro_batch):
        j = min(i + micro_batch, M)
        n = j - i
        dirs = d_t[i:j, None].expand(n, S, 3).reshape(-1, 3)
        sigma, rgb = model(pts_t[i:j].reshape(-1, 3), dirs)
        color = volrend(sigma.reshape(n, S), rgb.reshape(n, S, 3), delta_t[i:j], bg_t)
        sq = torch.sum((color - target_t[i:j]) ** 2)
        (sq / (3 * N)).backward()
        sq_sum += float(sq.detach())
    opt.step()
    return sq_sum / (3 * N)


class TorchRun:
    """A dense NeRF run trained by PyTorch: the baseline of bench_nerf and speed_vs_accuracy.

    What is not the point of the comparison is numpynerf's own: the initial parameters
    (training.build_field(cfg), copied by NeRFTorch.from_numpy), the rays (RaysData with a
    Generator(cfg.seed), as the Trainer draws them), the samples (pipeline.ray_samples:
    stratified, jittered, clipped to the box when cfg has an occupancy grid) and the lr
    schedule (as Trainer.set_schedule: over cfg.iters steps, or over cfg.minutes of
    training).  PyTorch does the forward, backward and Adam, on every sample (no occupancy
    grid).  The run keeps its own counters, as a Trainer does, so numpynerf.train.loop.train drives
    it; evaluate() copies the weights into the NeRFMLP `field` it owns and renders the views
    with numpynerf.render.views.render_view (dense, cfg.samples per ray).

    Args:
        rays, samples: rays per step and samples per ray (default cfg.rays, cfg.samples).
        micro_batch: rays per forward/backward chunk (default: the whole batch at once).
    """

    def __init__(self, cfg, scene: Scene, rays=None, samples=None, micro_batch=None):
        if cfg.importance:
            raise ValueError("TorchRun: no hierarchical sampling (cfg.importance must be 0)")
        self.cfg, self.scene = cfg, scene
        self.rays_per_step, self.samples = rays or cfg.rays, samples or cfg.samples
        self.micro_batch = micro_batch or self.rays_per_step
        self.field = build_field(cfg)                # init weights, later the scored copy
        self.model = NeRFTorch.from_numpy(self.field)
        self.opt = make_adam(self.model, cfg.lr)
        self.rng = np.random.default_rng(cfg.seed)
        H, W, focal = scene.H, scene.W, float(scene.focal)
        self.rays = RaysData(scene.images_train, intrinsics(focal, H, W), scene.c2ws_train)
        self.view = view_settings(cfg, H, W, focal)  # no occupancy grid: dense views
        self.box = cfg.box if cfg.occupancy else None
        self.iteration, self.train_s = 0, 0.0
        self.points_seen = self.rays_seen = 0

    @property
    def samples_per_ray(self) -> float:
        return self.points_seen / max(1, self.rays_seen)

    def lr_now(self) -> float:
        """The learning rate of the next step (Trainer.set_schedule's rule)."""
        cfg, run = self.cfg, self.cfg.run
        seconds = None if run.minutes is None else run.minutes * 60.0
        return budget_schedule(cfg.schedule, cfg.lr, cfg.lr_final, run.iters, seconds,
                               clock=lambda: self.train_s)(self.iteration + 1)

    def step(self) -> float:
        """One PyTorch step on rays_per_step rays; returns the batch MSE."""
        t0 = time.perf_counter()
        cfg = self.cfg
        rays_o, rays_d, target = self.rays.sample_rays(self.rays_per_step, self.rng)
        s = ray_samples(rays_o, rays_d, cfg.near, cfg.far, self.samples, self.box,
                        perturb=True, rng=self.rng)
        set_lr(self.opt, self.lr_now())
        loss = nerf_step(self.model, self.opt, s, target, self.micro_batch,
                         self.view["background"])
        self.iteration += 1
        self.rays_seen += len(target)
        self.points_seen += s.pts.shape[0] * s.pts.shape[1]
        self.train_s += time.perf_counter() - t0
        return loss

    def evaluate(self, n_views=None):
        """The mean PSNR of whole validation views (the first n_views, or all), the papers'
        score as Trainer.evaluate gives it.  Returns (psnr, the first view's image (H, W, 3))."""
        copy_to_numpy(self.model, self.field)
        images, c2ws = self.scene.images_val, self.scene.c2ws_val
        n = len(images) if n_views is None else min(n_views, len(images))
        preds = [render_view(self.field, c2ws[i], **self.view)[0] for i in range(n)]
        return float(np.mean([image_psnr(p, images[i]) for i, p in enumerate(preds)])), preds[0]
