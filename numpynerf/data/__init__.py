"""Inputs: validation (checks), the lookup and loaders (lookup, npz, blender, llff, ngp,
images), the Scene every loader returns (scene), a cache of prepared arrays, and the built-in
synthetic scene and image.

Imports numpynerf.render and numpynerf.fields (the synthetic scene renders through them).
"""
