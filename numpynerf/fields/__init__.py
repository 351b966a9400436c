"""What the renderer queries: the field interface (base), the PE-MLP NeRF (mlp), the 2D
fields (field2d, grid2d), the voxel grids (voxels, with interp for trilinear lookups and
colour heads), and the registry that says, per field kind, how it is built and trained.

Imports numpynerf.nn only.
"""
