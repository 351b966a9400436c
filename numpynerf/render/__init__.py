"""From cameras to pixels: camera maths and poses (the spiral of forward-facing captures), rays
and their samples, normalised device coordinates (ndc), the volume rendering equation and its
gradient, the occupancy grid, the one render path of every field (pipeline) and whole views.

Imports numpynerf.nn only (a field is passed in, never imported).
"""
