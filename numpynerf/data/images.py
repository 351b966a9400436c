"""Reading one image for the 2D fit: any common file -> (H, W, 3) float32 in [0, 1].

For the Blender scene folders of blender.py: `load_rgba` keeps the alpha channel instead, and
`composite` puts an RGBA image over a background b, box-filtered first when asked:
    premultiplied colour p = rgb * a,      C = p + (1 - a) b.

The policy (in `load_image`) is what a student would want from a photo: 8- and 16-bit integers
scaled to [0, 1], grayscale replicated to RGB, alpha composited over black like the lego data,
and every problem -- a missing, empty or undecodable file, a float image outside [0, 1] or with
NaN, a 1-pixel image -- a data.DataError that names the file.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from numpynerf.data.checks import DataError, _check_file, _to_unit_float


def sample_image_path() -> Path:
    """grace_hopper.jpg, a 600 x 512 (H x W) RGB photo shipped in matplotlib's sample_data.

    A stand-in for fox.jpg when no data folder is at hand.
    """
    import matplotlib
    path = Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"
    if not path.is_file():
        raise DataError(f"{path}: matplotlib's sample photo is missing from this install")
    return path


def _decode_image(path: Path) -> np.ndarray:
    """The pixel array of one image file, (H, W, C) with C in 1-4 and H, W >= 2, any dtype."""
    _check_file(path, "image file")
    # Our own file object: imageio leaks the handles it opens when no plugin can read a file.
    with open(path, "rb") as f, warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # imageio's legacy plugins' noise
        try:
            arr = np.asarray(iio.imread(f, extension=path.suffix or None))
        except Exception as err:  # imageio's plugins raise OSError, ValueError, SyntaxError...
            reason = (str(err).splitlines() or [""])[0].replace(repr(f), path.name)
            raise DataError(f"{path}: is not a readable image ({type(err).__name__}: "
                            f"{reason})") from err
    if arr.ndim == 4 and arr.shape[0] == 1:
        arr = arr[0]                   # a one-frame GIF or TIFF stack: (1, H, W, C) -> (H, W, C)
    if arr.ndim == 2:
        arr = arr[:, :, None]          # (H, W) -> (H, W, 1)
    if arr.ndim != 3 or arr.shape[-1] not in (1, 2, 3, 4):
        raise DataError(f"{path}: image array has shape {arr.shape}; expected one frame of "
                        "shape (H, W) or (H, W, C) with C in 1-4")
    if arr.shape[0] < 2 or arr.shape[1] < 2:
        raise DataError(f"{path}: image is {arr.shape[0]} x {arr.shape[1]} pixels; need at "
                        "least 2 x 2")
    return arr


def load_image(path) -> np.ndarray:
    """Read one image with imageio.v3 as (H, W, 3) float32 in [0, 1].

    Policy:
        - missing path, 0-byte file, a file imageio cannot decode, several frames, or an
          image smaller than 2 x 2 -> DataError naming the path;
        - uint8 / 255; 16-bit (uint16) / 65535 (Pillow itself reduces 16-bit RGB PNGs to uint8,
          so in practice this is 16-bit grayscale and TIFF);
        - float images must be finite and already in [0, 1]; NaN or inf -> DataError;
        - grayscale (H, W) or (H, W, 1) -> the one channel replicated to 3;
        - RGBA (or gray + alpha) -> composited over black, rgb * alpha (premultiplied, as in the
          lego data), with a UserWarning saying so.
    """
    path = Path(path)
    img = _to_unit_float(_decode_image(path), str(path))  # (H, W, C), C in 1-4
    if img.shape[-1] in (2, 4):
        warnings.warn(f"{path}: has an alpha channel; compositing over black (rgb * alpha, "
                      "premultiplied as in the lego data)", UserWarning, stacklevel=2)
        img = img[..., :-1] * img[..., -1:]  # (H, W, C - 1), alpha broadcast over colours
    if img.shape[-1] == 1:
        img = np.repeat(img, 3, axis=-1)     # (H, W, 1) -> (H, W, 3)
    return np.ascontiguousarray(img, dtype=np.float32)


def load_rgba(path) -> np.ndarray:
    """Read one image as (H, W, 4) float32 in [0, 1]: straight colour and alpha.

    The decoding and scaling policy of load_image (DataError naming the path; uint8 / 255,
    uint16 / 65535; gray replicated to RGB), but the alpha channel is kept, not composited:
    RGBA and gray + alpha keep their alpha, RGB and gray get alpha = 1 (opaque).
    """
    path = Path(path)
    img = _to_unit_float(_decode_image(path), str(path))  # (H, W, C), C in 1-4
    if img.shape[-1] == 4:
        return img                                        # RGBA already
    n_colour = 3 if img.shape[-1] >= 3 else 1
    colour = img[..., :n_colour]                          # (H, W, 3) or (H, W, 1)
    if n_colour == 1:
        colour = np.repeat(colour, 3, axis=-1)            # (H, W, 1) -> (H, W, 3)
    alpha = img[..., n_colour:] if img.shape[-1] in (2, 4) else np.ones_like(img[..., :1])
    return np.concatenate([colour, alpha], axis=-1).astype(np.float32)  # (H, W, 4)


def check_background(background) -> np.ndarray:
    """(3,) float32 in [0, 1] from one number (gray) or three (R, G, B); DataError otherwise."""
    try:
        b = np.broadcast_to(np.asarray(background, dtype=np.float64), (3,))
    except (TypeError, ValueError):
        b = None
    if b is None or not np.all(np.isfinite(b)) or b.min() < 0 or b.max() > 1:
        raise DataError(f"background {background!r}: expected one number or three (R, G, B), "
                        "each in [0, 1]")
    return b.astype(np.float32)


def composite(rgba: np.ndarray, background, factor: int = 1) -> np.ndarray:
    """Box-filter by `factor`, then composite over b:  C = mean(p) + (1 - mean(a)) b.

    Averaging premultiplied colour p = rgb * a and alpha a over factor x factor blocks is the
    box filter of the full-size composite (compositing over a constant b is linear in p, a).
    Args:
        rgba: (H, W, 4) float32 straight colour and alpha (load_rgba).
        background: (3,) or a number in [0, 1].   factor: a positive integer dividing H and W.
    Returns:
        (H / factor, W / factor, 3) float32.
    """
    # Channels first: NumPy is slow on a trailing axis of length 3 or 4, fast along rows.
    x = np.moveaxis(rgba, -1, 0)                                         # (4, H, W) view
    pa = np.empty(x.shape, dtype=np.float32)                             # (4, H, W): p, a
    np.multiply(x[:3], x[3], out=pa[:3])                                 # p = rgb * a
    pa[3] = x[3]
    if factor > 1:       # block sums as factor^2 strided slices: faster than reshape + mean
        total = pa[:, ::factor, ::factor].copy()                         # (4, H/f, W/f)
        for i in range(factor):
            for j in range(factor):
                if i or j:
                    total += pa[:, i::factor, j::factor]
        pa = total * np.float32(1.0 / factor ** 2)
    b = np.broadcast_to(np.asarray(background, dtype=np.float32), (3,))
    out = pa[:3] + (1 - pa[3]) * b[:, None, None]                        # (3, h, w)
    return np.ascontiguousarray(np.moveaxis(out, 0, -1))                 # (h, w, 3)
