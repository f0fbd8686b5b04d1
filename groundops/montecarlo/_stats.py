"""Landing-dispersion statistics: covariance ellipses at a probability, and the check that the
fraction of landings inside each is what the probability says.

For a 2-D Gaussian the p-contour is the Mahalanobis radius k = √(χ²₂(p)) = √(−2 ln(1 − p)):
1.515 for 68.27 %, 2.486 for 95.45 %, 3.439 for 99.73 % (2.448 is the 95.0 % value). The
covariance's eigen-axes are scaled by k, not by 1, 2 and 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LEVELS = (0.6827, 0.9545, 0.9973)
"""The paper's ellipse probabilities."""


def mahalanobis_k(p: float) -> float:
    """Radius of the 2-D Gaussian's ``p`` contour in standard deviations."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {p}")
    return math.sqrt(-2.0 * math.log(1.0 - p))


@dataclass(frozen=True)
class Ellipse:
    """A dispersion ellipse.

    Attributes:
        p: Probability.
        k: Mahalanobis radius.
        centre_en_m: (east, north) mean, m.
        semi_axes_m: (major, minor), m.
        angle_deg: Major axis from east towards north, deg.
    """

    p: float
    k: float
    centre_en_m: tuple[float, float]
    semi_axes_m: tuple[float, float]
    angle_deg: float

    def contains(self, east_m: np.ndarray, north_m: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """Which points lie inside (Mahalanobis distance ≤ k)."""
        d = np.vstack([np.asarray(east_m) - self.centre_en_m[0],
                       np.asarray(north_m) - self.centre_en_m[1]])
        m2 = np.einsum("ij,ik,kj->j", d, np.linalg.inv(cov), d)
        return m2 <= self.k ** 2

    def max_distance_from(self, east_m: float, north_m: float) -> float:
        """Farthest point of the ellipse from a point (e.g. the target), m."""
        t = np.linspace(0.0, 2.0 * math.pi, 721)
        a, b = self.semi_axes_m
        c, s = math.cos(math.radians(self.angle_deg)), math.sin(math.radians(self.angle_deg))
        x = self.centre_en_m[0] + a * np.cos(t) * c - b * np.sin(t) * s
        y = self.centre_en_m[1] + a * np.cos(t) * s + b * np.sin(t) * c
        return float(np.max(np.hypot(x - east_m, y - north_m)))


def ellipses(east_m: np.ndarray, north_m: np.ndarray,
             levels: tuple[float, ...] = LEVELS) -> tuple[list[Ellipse], np.ndarray]:
    """Sample-covariance ellipses of landing points (east, north), m.

    Raises:
        ValueError: Fewer than 3 points.
    """
    e, n = np.asarray(east_m, float), np.asarray(north_m, float)
    if e.size < 3:
        raise ValueError("dispersion ellipses need at least 3 landings")
    cov = np.cov(np.vstack([e, n]))
    w, v = np.linalg.eigh(cov)
    order = np.argsort(w)[::-1]
    w, v = w[order], v[:, order]
    ang = math.degrees(math.atan2(v[1, 0], v[0, 0]))
    ang = (ang + 90.0) % 180.0 - 90.0          # an axis, not a direction: (-90, 90]
    out = []
    for p in levels:
        k = mahalanobis_k(p)
        out.append(Ellipse(p, k, (float(e.mean()), float(n.mean())),
                           (k * math.sqrt(max(w[0], 0.0)), k * math.sqrt(max(w[1], 0.0))), ang))
    return out, cov


def binomial_check(inside: int, n: int, p: float, n_sigma: float = 3.0) -> tuple[bool, float]:
    """Is ``inside`` of ``n`` consistent with probability ``p``? Returns (ok, tolerance as a
    fraction): ``|inside/n − p| ≤ n_sigma √(p(1−p)/n) + 2/n`` (the last term covers the sample
    covariance's estimation)."""
    tol = n_sigma * math.sqrt(p * (1.0 - p) / n) + 2.0 / n
    return abs(inside / n - p) <= tol, tol
