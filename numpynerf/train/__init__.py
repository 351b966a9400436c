"""Training: settings and presets (config), each field kind's settings and advice (kinds), what
a config builds (runs), train this configuration on this scene (api), the NeRF Trainer and the
2D fit, the one loop, guards (NaN, stall, collapse, floaters), checkpoints, the progress bar.

Imports everything below it (eval, data, render, fields, nn); never numpynerf.cli.
"""
