"""Forward-scatter (shadow) field of a target silhouette: Fresnel-Kirchhoff diffraction with
Babinet's principle (DESIGN.md section 2, PHYSICS.md section 1.4).

    S = -(j / (lambda d)) iint_A exp(-j pi rho^2 / (lambda d)) dA,   d = d_t d_r / (d_t + d_r)

A is the silhouette in the plane perpendicular to the baseline, rho the distance in that
plane from the point where the baseline pierces it. S is the scattered field over the
direct one: the received field is 1 + S (an infinite screen gives S = -1, full shadow).

- Rectangles: closed form. With x = u sqrt(2 / (lambda d)) the integral separates into
  Fresnel integrals, F(x) = C(x) - j S(x) (scipy.special.fresnel):
      S = -(j / 2) [F(x2) - F(x1)] [F(y2) - F(y1)].
- Polygons: each edge with the pierce point spans a triangle; in polar coordinates
  iint exp(-j k r^2) dA = int dtheta (1 - exp(-j k r(theta)^2)) / (2 j k),  k = pi/(lambda d),
  integrated numerically along the edge (Gauss-Legendre), signed by the edge's direction.

Coordinates (u, v) are metres in the plane, relative to the pierce point; arrays broadcast.
"""

from __future__ import annotations

import numpy as np
from scipy.special import fresnel


def fresnel_distance_m(d_t_m, d_r_m):
    """d = d_t d_r / (d_t + d_r) (m)."""
    return d_t_m * d_r_m / (d_t_m + d_r_m)


def _F(x):
    s, c = fresnel(x)
    return c - 1j * s


def rect_field(u1, u2, v1, v2, wavelength_m, d_m):
    """S of the rectangle [u1, u2] x [v1, v2] (m, relative to the pierce point)."""
    a = np.sqrt(2.0 / (wavelength_m * d_m))
    return -0.5j * (_F(a * u2) - _F(a * u1)) * (_F(a * v2) - _F(a * v1))


_GL_X, _GL_W = np.polynomial.legendre.leggauss(64)


def polygon_field(vertices_m, wavelength_m, d_m, n_sub=16):
    """S of a simple polygon (vertices (M, 2), m, relative to the pierce point), numerically.

    Each edge is split into n_sub pieces with 64-point Gauss-Legendre in the angle seen from
    the pierce point; the pierce point may lie inside, outside or on the polygon's plane
    anywhere (an edge through it contributes nothing)."""
    P = np.asarray(vertices_m, float)
    k = np.pi / (wavelength_m * d_m)
    total = 0.0 + 0.0j
    for i in range(P.shape[0]):
        a, b = P[i], P[(i + 1) % P.shape[0]]
        # parameterise the edge a + s (b - a), s in [0, 1], by sub-intervals
        edges = np.linspace(0.0, 1.0, n_sub + 1)
        for s0, s1 in zip(edges[:-1], edges[1:]):
            s = 0.5 * (s1 - s0) * _GL_X + 0.5 * (s1 + s0)
            w = 0.5 * (s1 - s0) * _GL_W
            q = a + np.outer(s, b - a)  # points on the edge
            r2 = np.sum(q * q, axis=1)
            # d theta / d s = (q x (b - a)) / r^2
            cross = q[:, 0] * (b - a)[1] - q[:, 1] * (b - a)[0]
            with np.errstate(invalid="ignore", divide="ignore"):
                dth = np.where(r2 > 0, cross / r2, 0.0)
                # (1 - exp(-j k r^2)) / (2 j k), finite as r -> 0
                g = np.where(r2 > 0, (1 - np.exp(-1j * k * r2)) / (2j * k), 0.0)
            total += np.sum(w * dth * g)
    return -(1j / (wavelength_m * d_m)) * total


def rect_polygon(u1, u2, v1, v2):
    """Vertices of the rectangle [u1, u2] x [v1, v2], counter-clockwise."""
    return np.array([[u1, v1], [u2, v1], [u2, v2], [u1, v2]], float)
