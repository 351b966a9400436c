"""The interactive viewer: what `python -m numpynerf view` and `train --view` draw, and how.

scene: plain functions (no viser) that turn cameras, samples and renders into what is drawn;
server: the one module that imports viser (an optional extra), a thin layer over scene;
training: the viewer of a run that trains (`train --view`), and the viewer class imported on
demand (one line saying how to install viser when it is missing).
Sits above train (it reads a run's settings and a live Trainer), below cli.
"""
