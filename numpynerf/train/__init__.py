"""Training: settings and presets (config), what a config builds (runs), the NeRF Trainer and
the 2D fit, the one loop, guards (NaN, stall, collapse, floaters), checkpoints, the progress bar.

Imports everything below it (eval, data, render, fields, nn); never numpynerf.cli.
"""
