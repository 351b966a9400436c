"""The commands, `python -m numpynerf train / render / eval / export / view`, and their
plumbing (flags: the capture flags, the command wrapper).

The top layer: imports the rest of numpynerf; nothing imports it (the demos and benchmarks use
the library: numpynerf.train.api, numpynerf.settings, numpynerf.errors).
"""
