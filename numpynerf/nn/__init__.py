"""The learning machinery, independent of NeRF: positional encoding, layers with their
backward, losses, Adam (dense and sparse), finite-difference gradient checks.

Imports nothing else of numpynerf.
"""
