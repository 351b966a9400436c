"""What the renderer queries, as maths: the field interface (base), the 2D fields of Part 1
(field2d, grid2d), the NeRF MLP (mlp), the grid fields (voxels, tensorf, hashgrid) with what
they share (interp, lattice, total_variation, color_heads), and the environment map.

Imports numpynerf.nn only; no field module imports another field's.  How each kind is
configured and trained: numpynerf.train.kinds.
"""
