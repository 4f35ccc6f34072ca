"""Synthetic camera images of a particle field.

Image model
-----------
For every camera of the rig, in rig order:

1. **Signal.** Each particle projects to ``(u_p, v_p) = camera.project(x_p)``
   (pixel coordinates: u along columns, v along rows, pixel ``(row, col)``
   covering ``[col - 1/2, col + 1/2] x [row - 1/2, row + 1/2]``). Its intensity
   ``I`` is its total integrated signal in counts (DN), the same in every
   camera (no dependence on distance, magnification or scattering angle). Its
   image is a Gaussian spot of standard deviation ``sigma = d_tau / 4``, where
   ``d_tau = diameter_px`` is the particle image diameter, the e^-2 full width
   of the spot, integrated over each pixel::

       S(row, col) = I * w(col; u_p) * w(row; v_p),
       w(c; u) = Phi((c + 1/2 - u) / sigma) - Phi((c - 1/2 - u) / sigma),

   with ``Phi`` the standard normal CDF (:func:`scipy.special.ndtr`). The spot
   is evaluated on a window of ``+-(ceil(3 sigma) + 1)`` pixels about the pixel
   nearest to ``(u_p, v_p)``, and ``w`` is renormalised to sum to 1 over the
   window on each axis, so every spot carries exactly ``I`` counts (the
   truncated tails hold less than ``2 (1 - Phi(3 + 1/sigma))`` of the signal
   per axis, at most 0.27 %); this is :func:`tomorecon.camera.psf.render_spots`,
   the uniform :class:`~tomorecon.camera.psf.GaussianPSF`. Spots that straddle
   the frame are cut by it;
   particles behind the camera (NaN projection) leave no signal. The spot's
   centroid is the projected position up to two small biases: the window's
   asymmetric cut (at most about 2e-4 px for ``d_tau <= 6`` px, 6e-3 px at
   20 px) and, for small spots, the pixel integration itself, which pulls
   centroids towards pixel centres by up to ``exp(-2 pi^2 sigma^2) / pi``
   (5e-6 px at ``d_tau = 3``, 2e-3 px at 2, 0.09 px at 1: peak locking). The signal is
   accumulated with one :func:`numpy.bincount` per chunk of particles, with no
   Python loop over particles.
2. **Background.** ``background`` counts are added to every pixel.
3. **Shot noise** (``shot_noise=True``): the pixel value becomes
   ``Poisson((S + background) * gain) / gain``, with ``gain`` in electrons per
   count, so its variance is ``(S + background) / gain`` counts^2.
4. **Read noise**: Gaussian of standard deviation ``read_noise`` counts, added
   to every pixel.
5. **Quantisation**: rounding to the nearest integer (half to even), then
   clipping to ``[0, full_scale]``, with ``full_scale = 2^bit_depth - 1`` unless
   given; pixels at ``full_scale`` are saturated. Images are ``uint8`` for 8
   bits, ``uint16`` for 12 and 16 bits.

Random draws come only from ``rng``, camera by camera (Poisson for the whole
image, then Gaussian), so a fixed seed gives identical images.

The seeding density of an image is ``ppp = n_visible / n_pixels``, counting
the particles whose centre projects inside the frame and lies in front of the
camera, and its source density ``N_s = ppp * pi * d_tau^2 / 4`` (the source
density of Adrian (1991): particle images per image area ``pi d_tau^2 / 4``).
Gaussian particle images of a few pixels are the usual synthetic model of
tomographic PIV assessments, cf. Elsinga et al. (2006).

References
----------
.. [1] R. J. Adrian, "Particle-imaging techniques for experimental fluid
   mechanics", Annu. Rev. Fluid Mech. 23, 261-304 (1991),
   doi:10.1146/annurev.fl.23.010191.001401
.. [2] G. E. Elsinga, F. Scarano, B. Wieneke, B. W. van Oudheusden,
   "Tomographic particle image velocimetry", Exp. Fluids 41, 933-947 (2006),
   doi:10.1007/s00348-006-0212-z
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from tomorecon.camera.model import CameraModel
from tomorecon.camera.pinhole import PinholeCamera
from tomorecon.camera.polynomial import PolynomialCamera
from tomorecon.camera.psf import CHUNK_ENTRIES, render_spots
from tomorecon.camera.rig import CameraRig
from tomorecon.core import progress
from tomorecon.core.checks import RNGLike, as_generator, check_float, check_int
from tomorecon.core.display import CompactRepr
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory, format_count
from tomorecon.synthesis.particles import Particles

BIT_DEPTHS: tuple[int, ...] = (8, 12, 16)

# Entries of the (particles x window) weight arrays per chunk of render_spots: bounds
# the temporary memory (about 100 MB over all temporaries) whatever the spot size.
_CHUNK_ENTRIES = CHUNK_ENTRIES


@dataclass(frozen=True, eq=False, repr=False)
class RenderedImage(CompactRepr):
    """One synthetic camera image and its ground truth.

    Attributes
    ----------
    image : ndarray, shape camera.shape = (height, width), uint8 or uint16
        Recorded image, counts: signal + background, noise, quantised and clipped.
    signal : ndarray, shape (height, width), float64
        Noise-free particle signal without background, counts.
    camera_name : str
    n_visible : int
        Particles whose centre projects inside the frame
        (``-1/2 <= u < width - 1/2``, ``-1/2 <= v < height - 1/2``) and lies in
        front of the camera.
    visible : ndarray, shape (N,), bool
        Which particles count in ``n_visible``.
    ppp : float
        ``n_visible / n_pixels``, particles per pixel.
    source_density : float
        ``N_s = ppp * pi * diameter_px^2 / 4``.
    diameter_px : float
        Particle image diameter ``d_tau = 4 sigma`` (e^-2 full width), pixels.
    bit_depth : int
        8, 12 or 16.
    full_scale : int
        Clip maximum, counts.
    saturated_fraction : float
        Fraction of pixels at ``full_scale``.
    """

    image: np.ndarray
    signal: np.ndarray
    camera_name: str
    n_visible: int
    visible: np.ndarray
    ppp: float
    source_density: float
    diameter_px: float
    bit_depth: int
    full_scale: int
    saturated_fraction: float

    _repr_fields = ("camera_name", "image", "n_visible", "ppp", "source_density", "diameter_px",
                    "bit_depth", "saturated_fraction")


def _cameras(rig: object) -> tuple[CameraModel, ...]:
    if isinstance(rig, PinholeCamera | PolynomialCamera):
        return (rig,)
    if isinstance(rig, CameraRig):
        return rig.cameras
    if isinstance(rig, Iterable):
        cams = tuple(rig)
        if cams and all(isinstance(c, PinholeCamera | PolynomialCamera) for c in cams):
            return cams
    raise TypeError(f"rig must be a CameraRig, a camera model (PinholeCamera or "
                    f"PolynomialCamera) or a non-empty sequence of them, got {type(rig).__name__}")


def sensor_range(bit_depth: object, full_scale: object = None) -> tuple[int, int, type]:
    """``(bit_depth, clip_max, dtype)`` of a sensor: the checked bit depth, the largest
    count (``full_scale``, at most ``2^bit_depth - 1``, which is its default) and
    the image dtype (uint8 for 8 bits, uint16 above)."""
    bit_depth = check_int("bit_depth", bit_depth)
    if bit_depth not in BIT_DEPTHS:
        raise TomoreconError(f"bit_depth must be one of {', '.join(map(str, BIT_DEPTHS))}, "
                             f"got {bit_depth}")
    top = 2**bit_depth - 1
    if full_scale is None:
        clip_max = top
    else:
        fs = check_float("full_scale", full_scale, minimum=1.0)
        if fs > top:
            raise TomoreconError(f"full_scale must be at most 2^bit_depth - 1 = {top} counts for "
                                 f"bit_depth {bit_depth}, got {fs:g}")
        clip_max = math.floor(fs)
    return bit_depth, clip_max, np.uint8 if bit_depth == 8 else np.uint16


def sensor_counts(signal: np.ndarray, *, background: float, shot_noise: bool, gain: float,
                  read_noise: float, clip_max: int, dtype: type,
                  rng: np.random.Generator) -> np.ndarray:
    """What the sensor records of a noise-free signal (steps 2 to 5 of the image model).

    Background added, shot noise (Poisson of ``(S + background) * gain``, over
    ``gain``), Gaussian read noise, rounding half to even and clipping to
    ``[0, clip_max]``; draws from ``rng`` in that order.
    """
    value = signal + background
    if shot_noise:
        value = rng.poisson(value * gain) / gain
    if read_noise > 0:
        value = value + rng.normal(0.0, read_noise, size=value.shape)
    return np.clip(np.rint(value), 0, clip_max).astype(dtype)


def render_memory(rig: CameraRig | CameraModel | Iterable[CameraModel], n_particles: int,
                  diameter_px: float = 3.0, bit_depth: int = 16) -> float:
    """Estimated peak memory, bytes, of :func:`render_images`.

    Kept: every camera's float64 signal and its 8- or 16-bit image. While one
    camera renders: its padded accumulation frame and one ``bincount`` of it,
    then the noise and quantisation temporaries (about 48 bytes a pixel in all),
    80 bytes per particle (projections, window origins, raster order) and the
    bounded chunk of window weights (measured 24-27 bytes an entry, counted as 32).
    """
    cams = _cameras(rig)
    half = math.ceil(3.0 * diameter_px / 4.0) + 1
    pad = 4 * half
    per_kept = 8.0 + (1.0 if bit_depth == 8 else 2.0)
    kept = sum(per_kept * cam.n_pixels for cam in cams)
    work = max(16.0 * (cam.width + pad) * (cam.height + pad) + 48.0 * cam.n_pixels
               for cam in cams)
    window = (2 * half + 1) ** 2
    return (kept + work + 80.0 * n_particles
            + 32.0 * min(_CHUNK_ENTRIES, max(n_particles, 1) * window))


def render_images(rig: CameraRig | CameraModel | Iterable[CameraModel],
                  particles: Particles, *, diameter_px: float = 3.0, background: float = 0.0,
                  read_noise: float = 0.0, shot_noise: bool = False, gain: float = 1.0,
                  bit_depth: int = 16, full_scale: float | None = None,
                  rng: RNGLike = None, max_memory: int | None = None,
                  progress_name: str = "rendering images") -> list[RenderedImage]:
    """Render the image every camera of a rig records of a particle field.

    The image model (pixel-integrated Gaussian spots, background, shot and
    read noise, quantisation and saturation) is described in
    :mod:`tomorecon.synthesis.render`.

    Parameters
    ----------
    rig : CameraRig, a camera model or a sequence of camera models
    particles : Particles
        Positions (N, 3) mm and intensities (N,), each intensity the total
        signal of the particle in every camera, counts.
    diameter_px : float, default 3.0
        Particle image diameter ``d_tau`` in pixels, the e^-2 full width of the
        spot (``d_tau = 4 sigma``); > 0.
    background : float, default 0.0
        Background level added to every pixel, counts, >= 0.
    read_noise : float, default 0.0
        Standard deviation of the Gaussian read noise, counts, >= 0.
    shot_noise : bool, default False
        Poisson photon noise on signal + background.
    gain : float, default 1.0
        Electrons per count, > 0 (used for the shot noise).
    bit_depth : {8, 12, 16}
        Sensor bit depth; images are uint8 for 8 bits, uint16 otherwise.
    full_scale : float, optional
        Clip maximum in counts (saturation level), from 1 to
        ``2^bit_depth - 1`` (rounded down); default ``2^bit_depth - 1``.
    rng : numpy.random.Generator, int or None
        Source of the noise; unused when both noises are off.
    max_memory : int, optional
        Bytes the rendering may take, estimated first (:func:`render_memory`);
        default the machine's memory.
    progress_name : str, default "rendering images"
        Name of the :mod:`tomorecon.core.progress` task that counts the cameras
        rendered.

    Returns
    -------
    list of RenderedImage
        One per camera, in rig order.

    Raises
    ------
    TomoreconError
        For a non-positive or non-finite diameter, a negative or non-finite
        background, read noise or gain <= 0, a bit depth other than 8, 12 or 16,
        a full scale outside ``[1, 2^bit_depth - 1]``, or images that need more
        than ``max_memory``.
    TypeError
        If ``particles`` is not :class:`Particles` or ``rig`` holds no cameras.

    References
    ----------
    .. [1] R. J. Adrian, "Particle-imaging techniques for experimental fluid
       mechanics", Annu. Rev. Fluid Mech. 23, 261-304 (1991),
       doi:10.1146/annurev.fl.23.010191.001401
    .. [2] G. E. Elsinga, F. Scarano, B. Wieneke, B. W. van Oudheusden,
       "Tomographic particle image velocimetry", Exp. Fluids 41, 933-947 (2006),
       doi:10.1007/s00348-006-0212-z
    """
    cams = _cameras(rig)
    if not isinstance(particles, Particles):
        raise TypeError(f"particles must be a Particles object (see seed_particles), "
                        f"got {type(particles).__name__}")
    diameter_px = check_float("diameter_px", diameter_px, minimum=0.0, strict=True)
    background = check_float("background", background, minimum=0.0)
    read_noise = check_float("read_noise", read_noise, minimum=0.0)
    gain = check_float("gain", gain, minimum=0.0, strict=True)
    if not isinstance(shot_noise, bool | np.bool_):
        raise TomoreconError(f"shot_noise must be True or False, got {shot_noise!r}")
    bit_depth, clip_max, dtype = sensor_range(bit_depth, full_scale)
    sizes = sorted({f"{cam.width} x {cam.height}" for cam in cams})
    check_memory(render_memory(cams, particles.n, diameter_px, bit_depth),
                 f"rendering {len(cams)} camera image(s) of {', '.join(sizes)} px", max_memory,
                 detail=f"{format_count(sum(cam.n_pixels for cam in cams))} pixels, "
                        f"{format_count(particles.n)} particles")
    gen = as_generator(rng)
    sigma = diameter_px / 4.0
    pos, inten = particles.positions, particles.intensities

    out = []
    with progress.task(progress_name, total=len(cams), unit="camera") as task:
        for cam in cams:
            height, width = cam.shape
            if particles.n:
                uv = cam.project(pos)
            else:
                uv = np.zeros((0, 2))
            with np.errstate(invalid="ignore"):
                visible = (np.isfinite(uv).all(axis=1)
                           & (uv[:, 0] >= -0.5) & (uv[:, 0] < width - 0.5)
                           & (uv[:, 1] >= -0.5) & (uv[:, 1] < height - 0.5))
            signal = render_spots(uv, inten, (height, width), sigma,
                                  chunk_entries=_CHUNK_ENTRIES)
            image = sensor_counts(signal, background=background, shot_noise=shot_noise,
                                  gain=gain, read_noise=read_noise, clip_max=clip_max,
                                  dtype=dtype, rng=gen)
            n_visible = int(np.count_nonzero(visible))
            ppp = n_visible / cam.n_pixels
            visible.flags.writeable = False
            out.append(RenderedImage(
                image=image, signal=signal, camera_name=cam.name, n_visible=n_visible,
                visible=visible, ppp=ppp, source_density=ppp * math.pi * diameter_px**2 / 4.0,
                diameter_px=diameter_px, bit_depth=bit_depth, full_scale=clip_max,
                saturated_fraction=float(np.count_nonzero(image == clip_max) / image.size)))
            task.advance()
    return out
