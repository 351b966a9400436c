"""Inputs: validation (checks), the lookup and loaders (lookup, npz, blender, images), a cache
of prepared arrays, and the built-in synthetic scene and image.

Imports numpynerf.render and numpynerf.fields (the synthetic scene renders through them).
"""
