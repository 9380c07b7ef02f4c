"""Lens models: where a point in a camera's frame lands in its raw (distorted) image.

A CameraModel's `distortion_model` names one of `LENS_MODELS`; its D holds that model's
coefficients. Every projection of mcapfuse goes through `lens_for` and `Lens.distort`:

- `plumb_bob` (k1, k2, p1, p2, k3) and `rational_polynomial` (k1, k2, p1, p2, k3, k4,
  k5, k6): OpenCV's pinhole model, x'' = x' (1 + k1 r^2 + k2 r^4 + k3 r^6) /
  (1 + k4 r^2 + k5 r^4 + k6 r^6) + 2 p1 x' y' + p2 (r^2 + 2 x'^2), y'' alike, with
  x' = X / Z, y' = Y / Z, r^2 = x'^2 + y'^2;
- `equidistant` (ROS's name) and `kannala_brandt` (Foxglove's), both (k1, k2, k3, k4):
  OpenCV's fisheye model, theta = atan(r), theta_d = theta (1 + k1 theta^2 +
  k2 theta^4 + k3 theta^6 + k4 theta^8), x'' = theta_d x' / r;
- `fisheye62` (k0, k1, k2, k3, p0, p1 and an optional crit_theta): Project Aria's
  Fisheye62 as Foxglove lists it: the same theta_d (k0..k3 in the place of k1..k4),
  u_r = theta_d x' / r, v_r = theta_d y' / r, then x'' = u_r + p0 (2 u_r^2 + theta_d^2)
  + 2 p1 u_r v_r, y'' = v_r + p1 (2 v_r^2 + theta_d^2) + 2 p0 u_r v_r;

then u = fx x'' + s y'' + cx, v = fy y'' + cy with K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]].
A D that is empty or all zero means no distortion, whatever the model (as ROS's
image_geometry reads it): the image is rectified and P projects it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import numpy as np
from numpy.polynomial import Polynomial

from .errors import CalibrationError
from .types import CameraModel, FloatArray

__all__ = [
    "LENS_MODELS",
    "VIEWER_MODELS",
    "Lens",
    "check_camera",
    "lens_for",
    "pixel_rays",
    "projection_matrix",
]


class _Model(Protocol):
    """One distortion model: its coefficient counts and its formulas (see module doc)."""

    sizes: tuple[int, ...]  # the lengths D may have (besides empty)
    fisheye: bool  # the radial function is of the angle theta, not of r = tan(theta)

    def radial(self, D: FloatArray) -> tuple[Polynomial, Polynomial]:
        """Return the numerator and denominator of the radial function along a ray:
        r_d(r) (plumb_bob, rational) or theta_d(theta) (fisheye), tangential terms left out."""
        ...

    def distort(self, a: FloatArray, b: FloatArray, D: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return the distorted normalised coordinates (x'', y'') of (x', y') = (a, b)."""
        ...

    def undistort(
        self, xd: FloatArray, yd: FloatArray, D: FloatArray, r_max: float
    ) -> tuple[FloatArray, FloatArray]:
        """Return (x', y') whose distortion is (xd, yd), their radius capped at r_max."""
        ...


def _brown_coefficients(D: FloatArray) -> tuple[float, ...]:
    """Return k1..k6, p1, p2 of a plumb_bob (5) or rational_polynomial (8) D."""
    k = [float(x) for x in D] + [0.0] * (8 - len(D))
    return k[0], k[1], k[4], k[5], k[6], k[7], k[2], k[3]


class _Brown:
    """OpenCV's pinhole distortion: plumb_bob, or rational_polynomial with k4..k6."""

    fisheye = False

    def __init__(self, size: int) -> None:
        self.sizes: tuple[int, ...] = (size,)

    def radial(self, D: FloatArray) -> tuple[Polynomial, Polynomial]:
        k1, k2, k3, k4, k5, k6, _, _ = _brown_coefficients(D)
        return (
            Polynomial([0, 1, 0, k1, 0, k2, 0, k3]),
            Polynomial([1, 0, k4, 0, k5, 0, k6]),
        )

    def _factor(self, r2: FloatArray, D: FloatArray) -> FloatArray:
        k1, k2, k3, k4, k5, k6, _, _ = _brown_coefficients(D)
        out: FloatArray = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (
            1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        )
        return out

    def _tangential(
        self, a: FloatArray, b: FloatArray, r2: FloatArray, D: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        *_, p1, p2 = _brown_coefficients(D)
        ab = a * b
        return 2 * p1 * ab + p2 * (r2 + 2 * a * a), p1 * (r2 + 2 * b * b) + 2 * p2 * ab

    def distort(self, a: FloatArray, b: FloatArray, D: FloatArray) -> tuple[FloatArray, FloatArray]:
        r2 = a * a + b * b
        factor = self._factor(r2, D)
        ta, tb = self._tangential(a, b, r2, D)
        return a * factor + ta, b * factor + tb

    def undistort(
        self, xd: FloatArray, yd: FloatArray, D: FloatArray, r_max: float
    ) -> tuple[FloatArray, FloatArray]:
        # OpenCV's fixed point (undistortPoints): x' = (x'' - tangential(x')) / radial(x').
        a, b = xd.copy(), yd.copy()
        for _ in range(50):
            a, b = _capped(a, b, r_max)
            r2 = a * a + b * b
            ta, tb = self._tangential(a, b, r2, D)
            factor = self._factor(r2, D)
            a, b = (xd - ta) / factor, (yd - tb) / factor
        return _capped(a, b, r_max)


class _KannalaBrandt:
    """OpenCV's fisheye model (ROS equidistant, Foxglove kannala_brandt)."""

    fisheye = True
    sizes: tuple[int, ...] = (4,)

    def radial(self, D: FloatArray) -> tuple[Polynomial, Polynomial]:
        k1, k2, k3, k4 = (float(x) for x in D[:4])
        return Polynomial([0, 1, 0, k1, 0, k2, 0, k3, 0, k4]), Polynomial([1])

    def _scale(self, a: FloatArray, b: FloatArray, D: FloatArray) -> FloatArray:
        """Return theta_d / r (1 on the axis, as OpenCV's projectPoints takes it)."""
        k1, k2, k3, k4 = (float(x) for x in D[:4])
        r = np.hypot(a, b)
        theta = np.arctan(r)
        t2 = theta * theta
        theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        with np.errstate(invalid="ignore", divide="ignore"):
            scale: FloatArray = np.where(r > 1e-8, theta_d / r, 1.0)
        return scale

    def distort(self, a: FloatArray, b: FloatArray, D: FloatArray) -> tuple[FloatArray, FloatArray]:
        scale = self._scale(a, b, D)
        return a * scale, b * scale

    def _angle(self, theta_d: FloatArray, D: FloatArray, theta_max: float) -> FloatArray:
        """Return theta in [0, theta_max] with theta_d(theta) = theta_d (bisection: the
        function increases over that interval, see `lens_for`)."""
        num, _ = self.radial(D)
        lo, hi = np.zeros_like(theta_d), np.full_like(theta_d, theta_max)
        for _ in range(60):
            mid = (lo + hi) / 2
            below = num(mid) < theta_d
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        return (lo + hi) / 2

    def _from_radial(
        self, u_r: FloatArray, v_r: FloatArray, D: FloatArray, r_max: float
    ) -> tuple[FloatArray, FloatArray]:
        theta_d = np.hypot(u_r, v_r)
        theta = self._angle(theta_d, D, math.atan(r_max))
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(theta_d > 1e-12, np.tan(theta) / theta_d, 1.0)
        return u_r * scale, v_r * scale

    def undistort(
        self, xd: FloatArray, yd: FloatArray, D: FloatArray, r_max: float
    ) -> tuple[FloatArray, FloatArray]:
        return self._from_radial(xd, yd, D, r_max)


class _Fisheye62(_KannalaBrandt):
    """Project Aria's Fisheye62 as Foxglove lists it: Kannala-Brandt, then tangential."""

    sizes: tuple[int, ...] = (6, 7)

    def _tangential(
        self, u: FloatArray, v: FloatArray, D: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        p0, p1 = float(D[4]), float(D[5])
        rd2 = u * u + v * v
        return p0 * (2 * u * u + rd2) + 2 * p1 * u * v, p1 * (2 * v * v + rd2) + 2 * p0 * u * v

    def distort(self, a: FloatArray, b: FloatArray, D: FloatArray) -> tuple[FloatArray, FloatArray]:
        u, v = super().distort(a, b, D)
        tu, tv = self._tangential(u, v, D)
        return u + tu, v + tv

    def undistort(
        self, xd: FloatArray, yd: FloatArray, D: FloatArray, r_max: float
    ) -> tuple[FloatArray, FloatArray]:
        u, v = xd.copy(), yd.copy()
        for _ in range(50):  # fixed point: u_r = x'' - tangential(u_r, v_r)
            tu, tv = self._tangential(u, v, D)
            u, v = xd - tu, yd - tv
        return self._from_radial(u, v, D, r_max)


def _capped(a: FloatArray, b: FloatArray, r_max: float) -> tuple[FloatArray, FloatArray]:
    """Return (a, b) scaled down to radius r_max where they lie beyond it."""
    if not math.isfinite(r_max):
        return a, b
    r = np.hypot(a, b)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(r > r_max, r_max / r, 1.0)
    return a * scale, b * scale


LENS_MODELS: dict[str, _Model] = {
    "plumb_bob": _Brown(5),
    "rational_polynomial": _Brown(8),
    "equidistant": _KannalaBrandt(),
    "kannala_brandt": _KannalaBrandt(),
    "fisheye62": _Fisheye62(),
}
"""The distortion models mcapfuse projects with, by the name a calibration gives."""

VIEWER_MODELS = frozenset({"", "plumb_bob", "rational_polynomial"})
"""The models Lichtblick (66adecb, as Foxglove Studio) builds a camera model from, to
project a point cloud into an image and to draw a camera's frustum in 3D. Any other name,
whatever D holds, is its "Unrecognized distortion_model" error: the Image panel then
draws no image and the 3D panel no frustum (an extension may register more models)."""


@dataclass(frozen=True, eq=False)
class Lens:
    """A distortion model with its coefficients and its valid field.

    `r_max` bounds the undistorted radius r = sqrt(x'^2 + y'^2) = tan(theta) of the
    points it projects (inf: no bound beyond Z > 0); see `lens_for` for how.
    """

    name: str
    D: FloatArray
    r_max: float
    model: _Model

    def distort(self, a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return (x'', y'') of normalised coordinates (x', y') = (X / Z, Y / Z), any shape."""
        return self.model.distort(a, b, self.D)

    def undistort(self, xd: FloatArray, yd: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return (x', y') whose distortion is (x'', y''); a point beyond the valid field's
        image comes back on its edge (radius r_max, or 89.9 degrees for an unbounded fisheye)."""
        r_max = self.r_max
        if self.model.fisheye and not math.isfinite(r_max):
            r_max = math.tan(math.radians(89.9))  # a ray at 90 degrees has no Z = 1 point
        return self.model.undistort(xd, yd, self.D, r_max)


def pixel_rays(
    lens: Lens, K: FloatArray, u: FloatArray, v: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Return (x', y') (the ray (x', y', 1) in the camera frame) through raw-image pixels
    (u, v) of a camera with intrinsics K and `lens`; see `Lens.undistort` for pixels
    beyond the valid field's image."""
    yd = (v - K[1, 2]) / K[1, 1]
    xd = (u - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    return lens.undistort(xd, yd)


def _smallest_positive_root(p: Polynomial) -> float:
    """Return the smallest real root > 0 of p (inf when none)."""
    if p.degree() < 1:
        return math.inf
    roots = p.roots()
    real = roots.real[(np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots.real)))]
    positive = real[real > 0]
    return float(positive.min()) if positive.size else math.inf


@lru_cache(maxsize=64)
def _valid_radius(name: str, D: tuple[float, ...]) -> float:
    """Return the bound r_max of `Lens` for these coefficients (see `lens_for`)."""
    model = LENS_MODELS[name]
    num, den = model.radial(np.asarray(D, dtype=np.float64))
    # r_d = num / den increases while its derivative's numerator num' den - num den' > 0.
    limit = min(
        _smallest_positive_root(num.deriv() * den - num * den.deriv()),
        _smallest_positive_root(den),  # a pole of the rational model
    )
    if model.fisheye:
        if name == "fisheye62" and len(D) == 7 and D[6] > 0:
            limit = min(limit, D[6])  # crit_theta: the calibration's own bound
        return math.tan(limit) if limit < math.pi / 2 else math.inf
    return limit


def _where(camera: CameraModel, topic: str | None) -> str:
    return f"topic {topic!r}" if topic else f"camera frame {camera.frame_id!r}"


def lens_for(camera: CameraModel, topic: str | None = None) -> Lens | None:
    """Return the Lens of `camera`, or None when its D is empty or all zero (rectified).

    The valid field is decided once per model and coefficients (cached): along a ray, the
    radial function r_d(r) (plumb_bob, rational_polynomial; r = sqrt(x'^2 + y'^2)) or
    theta_d(theta) (the fisheye models; theta the angle off the optical axis), without the
    tangential terms, is a ratio of polynomials num / den. Its limit is the smallest
    positive real root of num' den - num den' (where r_d stops increasing: beyond it the
    image folds back) or of den (a pole), root-found on the polynomials (numpy's
    companion-matrix roots, a root counting as real when its imaginary part is below
    1e-9 of its size). The fisheye models also stop at theta = 90 degrees, and fisheye62
    at its crit_theta when D gives one (> 0). A point is valid only when its
    r (or theta) is strictly below that limit, besides Z > 0 and landing in the image.

    Raises CalibrationError (naming `topic`, or else the camera's frame) when the model is
    unknown, D's length is not the model's, or D is non-zero without a model name.
    """
    name, D = camera.distortion_model, np.asarray(camera.D, dtype=np.float64).ravel()
    where = _where(camera, topic)
    known = ", ".join(sorted(LENS_MODELS))
    if name and name not in LENS_MODELS:
        raise CalibrationError(
            f"{where}: unknown distortion_model {name!r} (known: {known}, or empty for none)"
        )
    if not np.all(np.isfinite(D)):
        raise CalibrationError(f"{where}: distortion coefficients D are not finite: {D.tolist()}")
    distorted = bool(np.any(D != 0))
    if not name:
        if distorted:
            raise CalibrationError(
                f"{where}: D has {D.size} non-zero coefficients but no distortion_model "
                f"(expected one of: {known})"
            )
        return None
    model = LENS_MODELS[name]
    if D.size and D.size not in model.sizes:
        sizes = " or ".join(str(s) for s in model.sizes)
        raise CalibrationError(
            f"{where}: {name} distortion takes {sizes} coefficients, found {D.size}"
        )
    if not distorted:
        return None
    return Lens(name, D, _valid_radius(name, tuple(float(x) for x in D)), model)


def projection_matrix(camera: CameraModel) -> FloatArray:
    """Return the 3x4 matrix pixels are formed with: [K | 0] when distorted (the lens acts
    before K), else P (or [K | 0] when P is all zero)."""
    if camera.distorted or not np.any(camera.P):
        return np.hstack([camera.K, np.zeros((3, 1))])
    return camera.P


def check_camera(camera: CameraModel, topic: str | None = None) -> Lens | None:
    """Return `lens_for(camera, topic)` after checking its focal lengths.

    Raises CalibrationError when the focal lengths of the matrix that projects (K when
    distorted, else P) are zero, negative or not finite, or any entry of it is not finite,
    and whatever `lens_for` raises.
    """
    lens = lens_for(camera, topic)
    M = projection_matrix(camera)
    if not (np.all(np.isfinite(M)) and M[0, 0] > 0 and M[1, 1] > 0):
        which = "K" if lens is not None or not np.any(camera.P) else "P"
        values = (camera.K if which == "K" else camera.P).ravel().tolist()
        raise CalibrationError(
            f"{_where(camera, topic)}: camera is uncalibrated: {which} needs finite focal "
            f"lengths > 0, found {which} = {values}"
        )
    return lens
