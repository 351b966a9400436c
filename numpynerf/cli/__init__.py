"""The command line: flag types (flags) and `python -m numpynerf render / eval / export`.

The top layer: imports the rest, nothing imports it but the demos and benchmarks.
"""
