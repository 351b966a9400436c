"""Scoring and showing results: PSNR/SSIM of views (metrics, ssim), the PNG/GIF/JSON writers
(figures), the surface as a point cloud (export).

Imports numpynerf.data, numpynerf.render, numpynerf.fields, numpynerf.nn.
"""
