"""The field kind "mlp": the NeRF MLP's settings, optimiser, advice and memory estimate.

The maths is numpynerf.fields.mlp (NeRFMLP); this module says how a run configures, builds
and trains it (numpynerf.train.kinds.kind.FieldKind).
"""
from __future__ import annotations

from dataclasses import dataclass

from numpynerf.fields.mlp import NeRFMLP
from numpynerf.nn.encoding import encoded_width
from numpynerf.nn.optim import Adam
from numpynerf.settings import setting
from numpynerf.train.kinds.kind import FieldKind, FieldMemory


@dataclass(frozen=True)
class MLPSettings:
    """The PE MLP's settings (--field mlp)."""
    width: int = setting(128, "trunk width of the MLP", "positive_int")
    trunk_layers: int = setting(4, "Linear layers of the MLP trunk", "positive_int")
    skip: int = setting(3, "trunk layer (1-based) re-fed gamma(x); 0 = none", "nonnegative_int")
    color_width: int = setting(64, "width of the colour branch", "positive_int")
    L_x: int = setting(10, "PE frequencies of the position", "nonnegative_int")
    L_d: int = setting(4, "PE frequencies of the direction", "nonnegative_int")
    density_activation: str = setting("relu", "sigma = act(raw)", choices=("relu", "softplus"))
    density_bias: float | None = setting(None, "initial bias of the raw density (default: the "
                                         "Linear init; -50 starts a ReLU density dead)", "float")


def _diverge_advice(lr: float, s: MLPSettings) -> str:
    softplus = " or use --density-activation softplus" if s.density_activation == "relu" else ""
    return f"lower the learning rate (e.g. --lr {lr / 10:.3g}){softplus}"


def mlp_memory(s: MLPSettings) -> FieldMemory:
    """The bytes of the MLP of settings s (float32; its shape is fixed, no stages):
        params   4 n, n = the weights and biases of trunk, skip input, head and colour branch
        training 4 n x 7: parameters, gradients, Adam's m and v, the guard's copy of three
        saved    4 n x 3: parameters, m and v
    Per point: gamma_x(x) and gamma_d(d), each Linear's output and its gradient (two buffers
    of its width: trunk, head, colour branch) and each ReLU's mask.
    """
    dx, dd, w, cw = encoded_width(3, s.L_x), encoded_width(3, s.L_d), s.width, s.color_width
    n = (dx * w + w + (s.trunk_layers - 1) * (w * w + w) + (dx * w if s.skip else 0)
         + w * (1 + w) + (1 + w) + (w + dd) * cw + cw + cw * 3 + 3)
    widths = s.trunk_layers * w + (1 + w) + cw + 3
    return FieldMemory(params=4 * n, training=28 * n, saved=12 * n, largest=4 * w * (1 + w),
                       per_point=4 * (dx + dd) + 8 * widths + s.trunk_layers * w)


KIND = FieldKind(
    name="mlp", summary="the PE MLP: a network of gamma(x) learns the scene (the lesson)",
    settings=MLPSettings,
    build=lambda s, box, seed: NeRFMLP(s.L_x, s.L_d, s.width, s.trunk_layers, s.skip,
                                       s.color_width, s.density_activation, seed=seed,
                                       density_bias=s.density_bias),
    optimizer=lambda field, lr, s: Adam(field.params, field.grads, lr=lr),
    arch_keys=("field", "width", "trunk_layers", "skip", "color_width", "L_x", "L_d",
               "density_activation", "occupancy"),
    banner=lambda s: f"mlp width {s.width}, {s.trunk_layers} trunk layers, skip {s.skip}",
    advice={"dead": "--density-activation softplus, a lower --lr, or more --samples",
            "fog": "a lower --lr",
            "stall": "try a lower learning rate (e.g. --lr {lr10:g}: too high a rate saturates "
                     "the units and the loss stops moving) or, if {lr:g} is already small, a "
                     "higher one",
            "diverge": _diverge_advice,
            "memory": "--width or --trunk-layers (or the points per call, --micro-batch)"},
    memory=mlp_memory)
