"""The interactive viewer: what `python -m numpynerf view` and `train --view` draw, and how.

scene: plain functions (no viser) that turn cameras, samples and renders into what is drawn;
server: the one module that imports viser (an optional extra), a thin layer over scene.
Sits above train (it reads a run's settings and a live Trainer), below cli.
"""
