"""The forward-scatter scene in 3-D: stations, the target's trajectory and planform, and on
every baseline the shadow field S(t), the scattered path's excess delay and its Doppler
(DESIGN.md section 2, PHYSICS.md sections 1.1-1.4).

Frame: local East-North-Up, metres, seconds from the scenario's t = 0. Satellites move on
straight lines ``T_n(t) = T_n0 + u_n t``; receivers are fixed; the target's reference point
moves as ``P(t) = p + v t + a t^2 / 2``.

Planform: convex polygons in the body frame, coordinates (along, across) in metres from the
reference point: "along" is the velocity's direction, "across" the horizontal direction to
its left (``up x along``), so the planform lies in the plane of the wings. Overlapping parts
are resolved exactly by inclusion-exclusion: the union's field is the sum of the parts'
fields less their pairwise intersections plus the triple ones, and so on (intersections of
convex polygons are convex and computed once, in the body frame; the projection onto a
baseline's plane is linear, so it commutes with intersection).

Per baseline (n, k) and instant t (PHYSICS.md section 1.4):

- ``b = (T - R) / |T - R|``, the pierce point ``Q = R + ((P - R).b) b``, ``d_r = (P - R).b``,
  ``d_t = |T - R| - d_r`` and ``d = d_t d_r / (d_t + d_r)``;
- every planform vertex ``V = P + along x_hat + across y_hat`` is projected onto the plane
  through P perpendicular to b, relative to Q: that is the silhouette, and
  ``S = -(j / (lambda d)) iint exp(-j pi rho^2 / (lambda d)) dA`` over it
  (``fsrsim.scatter``; the engineering sign convention, phase -2 pi (excess path) / lambda);
- the excess path ``|T - P| + |P - R| - |T - R|`` (exact; the scattered path's excess delay
  is it over c) and the scattered path's Doppler relative to the direct one,
  ``-(1/lambda) d/dt`` of it, exact with the satellite's motion.

A target behind the receiver or beyond the satellite (``d_r <= 0`` or ``d_t <= 0``) casts
no forward-scatter shadow on that baseline (S = 0).

The crossing time is the minimum of the excess path (``fsrsim.geometry``); a baseline counts
as crossed when that minimum lies inside the span and the miss distance is within the
forward-scatter region, ``rho_min <= d_r tan(10 deg)`` (PHYSICS.md section 1.4: FSR works
within about 10 degrees of the baseline). Otherwise its crossing time is NaN: the target
never came near it, which is a result, not an error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import geometry
from .kernels import HAVE_NUMBA

C_MPS = 299792458.0
FS_REGION_RAD = math.radians(10.0)


class SceneError(ValueError):
    """A scene that cannot be simulated (a station on another, a planform of no area)."""


# --------------------------------------------------------------------------- planform


def rect_vertices(length_m, width_m, offset_m=(0.0, 0.0)):
    """Counter-clockwise vertices (4, 2) of a rectangle, (along, across), m."""
    a0, c0 = offset_m
    hl, hw = 0.5 * length_m, 0.5 * width_m
    return np.array([[a0 - hl, c0 - hw], [a0 + hl, c0 - hw], [a0 + hl, c0 + hw],
                     [a0 - hl, c0 + hw]], float)


def signed_area(v):
    """Shoelace signed area of polygons (..., M, 2) (positive counter-clockwise)."""
    x, y = v[..., 0], v[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)


def _is_convex(v):
    """Counter-clockwise v convex: every vertex on the inner side of (or on) every edge (a
    self-intersecting star, whose turns all have one sign, fails this)."""
    e = np.roll(v, -1, axis=0) - v  # edge i: v_i -> v_{i+1}
    rel = v[None, :, :] - v[:, None, :]  # vertex j relative to edge i's start
    side = e[:, None, 0] * rel[:, :, 1] - e[:, None, 1] * rel[:, :, 0]
    return bool(np.all(side >= -1e-12 * np.max(np.abs(v)) ** 2))


def _clip(subject, clip):
    """Sutherland-Hodgman: the intersection of two counter-clockwise convex polygons."""
    out = [tuple(p) for p in subject]
    n = len(clip)
    for i in range(n):
        a, b = clip[i], clip[(i + 1) % n]
        inp, out = out, []
        if not inp:
            break

        def side(p):
            return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])

        for j in range(len(inp)):
            p, q = np.array(inp[j - 1]), np.array(inp[j])
            sp, sq = side(p), side(q)
            if sq >= 0:
                if sp < 0:
                    out.append(tuple(p + (q - p) * sp / (sp - sq)))
                out.append(tuple(q))
            elif sp >= 0:
                out.append(tuple(p + (q - p) * sp / (sp - sq)))
    if len(out) < 3:
        return None
    v = np.array(out, float)
    return v if signed_area(v) > 1e-9 else None


@dataclass(frozen=True)
class Planform:
    """A union of convex polygons as signed, possibly overlapping pieces.

    polygons: tuple of (M_i, 2) float arrays (along, across; m; counter-clockwise);
    signs: +1 / -1 per piece (the inclusion-exclusion of the parts' overlaps);
    parts: the parts as given (for the record)."""

    polygons: tuple
    signs: tuple
    parts: tuple = field(default=())

    @property
    def area_m2(self):
        return float(sum(s * signed_area(p) for p, s in zip(self.polygons, self.signs)))

    @property
    def extent_m(self):
        """Largest distance of a vertex from the reference point (m)."""
        return float(max(np.max(np.linalg.norm(p, axis=1)) for p in self.polygons))


def make_planform(parts):
    """A Planform from parts: each an (M, 2) array of vertices (along, across; m), convex,
    either orientation. Raises SceneError for a part of no area or a non-convex one."""
    polys = []
    for i, p in enumerate(parts):
        p = np.asarray(p, float)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3 or not np.all(np.isfinite(p)):
            raise SceneError(f"planform part {i}: expected at least 3 finite (along, across) "
                             f"vertices, found an array of shape {p.shape}")
        a = signed_area(p)
        scale = max(float(np.max(np.abs(p))), 1e-300)
        if abs(a) <= 1e-9 * scale * scale:
            raise SceneError(f"planform part {i}: zero area (a planform part needs a length "
                             "and a width)")
        if a < 0:
            p = p[::-1].copy()
        if not _is_convex(p):
            raise SceneError(f"planform part {i}: not convex; split it into convex parts")
        polys.append(p)
    if not polys:
        raise SceneError("planform: no parts")
    pieces, signs = [], []
    # inclusion-exclusion over subsets whose intersection is not empty (grown level by level)
    level = [((i,), polys[i]) for i in range(len(polys))]
    sign = 1
    while level:
        for _, poly in level:
            pieces.append(poly)
            signs.append(sign)
        nxt = []
        for idx, poly in level:
            for j in range(idx[-1] + 1, len(polys)):
                q = _clip(poly, polys[j])
                if q is not None:
                    nxt.append((idx + (j,), q))
        level, sign = nxt, -sign
    return Planform(tuple(pieces), tuple(signs), tuple(polys))


def a320_planform():
    """A320-like planform (PHYSICS.md section 1.6): fuselage 37.6 x 4 m and a wing of 34 m
    span and 5 m chord through the reference point (the overlap counted once)."""
    return make_planform([rect_vertices(37.6, 4.0), rect_vertices(5.0, 34.0)])


def plate_planform(length_m=40.0, width_m=5.0):
    """A flat plate, the paper's 40 x 5 m scale by default."""
    return make_planform([rect_vertices(length_m, width_m)])


PLANFORMS = {"a320": a320_planform, "plate-40x5": plate_planform}


# --------------------------------------------------------------------------- the field


def _gl(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return np.ascontiguousarray(x), np.ascontiguousarray(w)


GL_NODES = 12  # Gauss-Legendre nodes per cut (closed-form rectangles matched to 1e-9)
MAX_SUB = 4096  # cuts per edge piece; beyond, the endpoint asymptotics of the oscillation
_GLX, _GLW = _gl(GL_NODES)


def _edge_integral_numpy(ax, ay, bx, by, k):
    """iint over the triangle (0, a, b) of exp(-j k r^2) dA, signed (positive when a -> b
    turns counter-clockwise about the pierce point), as the polar integral
    int dpsi (1 - exp(-j k p^2 sec^2 psi)) / (2 j k), psi measured from the foot of the
    perpendicular (length p) to the edge's line. Each monotone piece of psi is cut where the
    phase k p^2 sec^2 psi has grown by half a cycle or fourfold, whichever comes first, and
    each cut integrated by 12-point Gauss-Legendre (rectangles match the closed form to
    about 1e-9)."""
    ex, ey = bx - ax, by - ay
    e2 = ex * ex + ey * ey
    cross = ax * by - ay * bx
    if e2 == 0.0 or cross == 0.0:
        return 0.0j
    s = -(ax * ex + ay * ey) / e2
    fx, fy = ax + s * ex, ay + s * ey  # the foot
    kp2 = k * (fx * fx + fy * fy)
    psi_a = math.atan2(fx * ay - fy * ax, fx * ax + fy * ay)
    psi_b = math.atan2(fx * by - fy * bx, fx * bx + fy * by)
    pieces = ((psi_a, 0.0), (0.0, psi_b)) if psi_a * psi_b < 0 else ((psi_a, psi_b),)
    total = 0.0j
    for lo, hi in pieces:
        sg = 1.0 if hi >= lo else -1.0
        u0, u1 = min(abs(lo), abs(hi)), max(abs(lo), abs(hi))
        ph = kp2 / math.cos(u0) ** 2
        ph1 = kp2 / math.cos(u1) ** 2
        prev, acc, n = u0, 0.0j, 0
        while prev < u1:
            # the rest oscillates fast (g = -j + j exp(-j phi)): its endpoint expansion
            if n == MAX_SUB or _asymptotic_ok(prev, kp2 / math.cos(prev) ** 2):
                acc += _tail(prev, u1, kp2)
                break
            ph = min(ph + math.pi, 4.0 * ph, ph1)
            cur = u1 if ph >= ph1 else math.acos(min(1.0, math.sqrt(kp2 / ph)))
            h, c = 0.5 * (cur - prev), 0.5 * (cur + prev)
            for xg, wg in zip(_GLX, _GLW):
                phi = kp2 / math.cos(c + h * xg) ** 2
                # (1 - exp(-j phi)) / (2 j k) = (sin phi - 2 j sin^2(phi/2)) / (2 k)
                sh = math.sin(0.5 * phi)
                acc += wg * h * complex(math.sin(phi), -2.0 * sh * sh)
            prev, n = cur, n + 1
        total += sg * acc
    return total / (2.0 * k)


ASYMPTOTIC_EPS = 1e-3  # phi'' / phi'^2 below which the rest of an edge goes asymptotic


def _tail(a, b, kp2):
    """int_a^b (-j + j exp(-j phi(u))) du for phi = kp2 sec^2 u, monotone and fast on
    [a, b]: the oscillatory part by its endpoint expansion
    int exp(-j phi) du = [exp(-j phi) (j / phi' - phi'' / phi'^3)]_a^b + O(eps^2 / phi'),
    eps = phi'' / phi'^2."""
    def term(u):
        c, t = math.cos(u), math.tan(u)
        phi = kp2 / (c * c)
        d1 = 2.0 * phi * t
        d2 = phi * (6.0 * t * t + 2.0)
        return complex(math.cos(phi), -math.sin(phi)) * complex(-d2 / d1**3, 1.0 / d1)

    return -1j * (b - a) + 1j * (term(b) - term(a))


def _asymptotic_ok(u, phi):
    t = math.tan(u)
    return t > 0.0 and (6.0 * t * t + 2.0) / (4.0 * phi * t * t) < ASYMPTOTIC_EPS


def polygon_fields_numpy(verts, starts, signs, k, scale):
    """The twin of ``polygon_fields``: plain Python/numpy, one sample at a time."""
    n_t = verts.shape[0]
    out = np.zeros(n_t, np.complex128)
    for t in range(n_t):
        acc = 0.0j
        for q in range(len(signs)):
            v = verts[t, starts[q]:starts[q + 1]]
            area = signed_area(v)
            if area == 0.0:
                continue
            o = 1.0 if area > 0 else -1.0
            part = 0.0j
            for i in range(v.shape[0]):
                a, b = v[i], v[(i + 1) % v.shape[0]]
                part += _edge_integral_numpy(a[0], a[1], b[0], b[1], k[t])
            acc += signs[q] * o * part
        out[t] = scale[t] * acc
    return out


if HAVE_NUMBA:
    import numba

    @numba.njit(cache=True, inline="always")
    def _edge_integral(ax, ay, bx, by, k, glx, glw):
        """The compiled twin of ``_edge_integral_numpy`` (same cuts, same nodes)."""
        ex, ey = bx - ax, by - ay
        e2 = ex * ex + ey * ey
        cross = ax * by - ay * bx
        re = 0.0
        im = 0.0
        if e2 == 0.0 or cross == 0.0:
            return re, im
        s = -(ax * ex + ay * ey) / e2
        fx, fy = ax + s * ex, ay + s * ey
        kp2 = k * (fx * fx + fy * fy)
        psi_a = math.atan2(fx * ay - fy * ax, fx * ax + fy * ay)
        psi_b = math.atan2(fx * by - fy * bx, fx * bx + fy * by)
        n_pieces = 2 if psi_a * psi_b < 0 else 1
        for piece in range(n_pieces):
            if n_pieces == 2:
                lo, hi = (psi_a, 0.0) if piece == 0 else (0.0, psi_b)
            else:
                lo, hi = psi_a, psi_b
            sg = 1.0 if hi >= lo else -1.0
            u0 = min(abs(lo), abs(hi))
            u1 = max(abs(lo), abs(hi))
            c0 = math.cos(u0)
            c1 = math.cos(u1)
            ph = kp2 / (c0 * c0)
            ph1 = kp2 / (c1 * c1)
            prev = u0
            acc_re = 0.0
            acc_im = 0.0
            n = 0
            while prev < u1:
                cp = math.cos(prev)
                tp = math.tan(prev)
                pa = kp2 / (cp * cp)
                if n == 4096 or (tp > 0.0 and (6.0 * tp * tp + 2.0) / (4.0 * pa * tp * tp)
                                 < 1e-3):  # MAX_SUB, ASYMPTOTIC_EPS: the rest by ``_tail``
                    tb = math.tan(u1)
                    pb = ph1
                    for side in range(2):
                        t_, p_ = (tb, pb) if side == 0 else (tp, pa)
                        d1 = 2.0 * p_ * t_
                        d2 = p_ * (6.0 * t_ * t_ + 2.0)
                        ar = -d2 / (d1 * d1 * d1)
                        ai = 1.0 / d1
                        er, ei = math.cos(p_), -math.sin(p_)
                        # j * (exp(-j phi) (ar + j ai)), + at b, - at a
                        tr = -(er * ai + ei * ar)
                        ti = er * ar - ei * ai
                        sgn = 1.0 if side == 0 else -1.0
                        acc_re += sgn * tr
                        acc_im += sgn * ti
                    acc_im -= u1 - prev
                    break
                ph = min(ph + math.pi, 4.0 * ph, ph1)
                if ph >= ph1:
                    cur = u1
                else:
                    cur = math.acos(min(1.0, math.sqrt(kp2 / ph)))
                h = 0.5 * (cur - prev)
                c = 0.5 * (cur + prev)
                for g in range(glx.size):
                    cu = math.cos(c + h * glx[g])
                    phi = kp2 / (cu * cu)
                    sh = math.sin(0.5 * phi)
                    acc_re += glw[g] * h * math.sin(phi)
                    acc_im -= glw[g] * h * 2.0 * sh * sh
                prev = cur
                n += 1
            re += sg * acc_re
            im += sg * acc_im
        return re / (2.0 * k), im / (2.0 * k)

    @numba.njit(cache=True, parallel=True)
    def _polygon_fields_kernel(verts, starts, signs, k, scale_re, scale_im, glx, glw, out):
        n_t = verts.shape[0]
        for t in numba.prange(n_t):
            acc_re = 0.0
            acc_im = 0.0
            for q in range(signs.size):
                i0, i1 = starts[q], starts[q + 1]
                area = 0.0
                for i in range(i0, i1):
                    j = i + 1 if i + 1 < i1 else i0
                    area += verts[t, i, 0] * verts[t, j, 1] - verts[t, j, 0] * verts[t, i, 1]
                if area == 0.0:
                    continue
                o = signs[q] * (1.0 if area > 0 else -1.0)
                for i in range(i0, i1):
                    j = i + 1 if i + 1 < i1 else i0
                    r, m = _edge_integral(verts[t, i, 0], verts[t, i, 1], verts[t, j, 0],
                                          verts[t, j, 1], k[t], glx, glw)
                    acc_re += o * r
                    acc_im += o * m
            out[t] = complex(scale_re[t] * acc_re - scale_im[t] * acc_im,
                             scale_re[t] * acc_im + scale_im[t] * acc_re)


def polygon_fields(verts, starts, signs, k, scale):
    """Sum over signed polygons of ``scale * iint exp(-j k r^2) dA`` at every sample.

    verts: (n_t, n_v, 2) float64, m, every polygon's vertices relative to the pierce point,
    polygon q being rows starts[q]:starts[q+1]; signs: (n_poly,) +-1; k: (n_t,) rad/m^2
    (pi / (lambda d)); scale: (n_t,) complex (-j / (lambda d)). Either orientation (a
    mirrored projection is handled by each polygon's signed area). Returns (n_t,) complex128.
    Compiled (numba, parallel over samples); ``polygon_fields_numpy`` is the twin."""
    verts = np.ascontiguousarray(verts, np.float64)
    starts = np.ascontiguousarray(starts, np.int64)
    signs = np.ascontiguousarray(signs, np.float64)
    k = np.ascontiguousarray(np.broadcast_to(k, verts.shape[:1]), np.float64)
    scale = np.broadcast_to(np.asarray(scale, np.complex128), verts.shape[:1])
    if not HAVE_NUMBA:
        return polygon_fields_numpy(verts, starts, signs, k, scale)
    out = np.empty(verts.shape[0], np.complex128)
    _polygon_fields_kernel(verts, starts, signs, k, np.ascontiguousarray(scale.real),
                           np.ascontiguousarray(scale.imag), _GLX, _GLW, out)
    return out


# --------------------------------------------------------------------------- the scene


def body_axes(vel_mps):
    """Body axes (..., 3) each: along the velocity, across (horizontal, to the left), and
    their cross product (up for level flight). A vertical velocity takes North as 'along's
    horizontal reference."""
    v = np.asarray(vel_mps, float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise SceneError("target velocity is zero: the planform has no orientation")
    x = v / n
    up = np.array([0.0, 0.0, 1.0])
    y = np.cross(up, x)
    ny = np.linalg.norm(y, axis=-1, keepdims=True)
    north = np.broadcast_to(np.array([0.0, 1.0, 0.0]), x.shape)
    y = np.where(ny > 1e-9, y / np.maximum(ny, 1e-300), np.cross(x, np.cross(north, x)))
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    z = np.cross(x, y)
    return x, y, z


@dataclass(frozen=True)
class Scene:
    """Stations, target and planform (SI, local ENU).

    tx_pos_m (n_tx, 3) at t = 0, tx_vel_mps (n_tx, 3), rx_pos_m (n_rx, 3),
    target_pos_m / target_vel_mps / target_acc_mps2 (3,) at t = 0, planform, wavelength_m."""

    tx_pos_m: np.ndarray
    tx_vel_mps: np.ndarray
    rx_pos_m: np.ndarray
    target_pos_m: np.ndarray
    target_vel_mps: np.ndarray
    target_acc_mps2: np.ndarray
    planform: Planform
    wavelength_m: float

    def __post_init__(self):
        lam = float(self.wavelength_m)
        if not (np.isfinite(lam) and lam > 0):  # (a negative one had given |S| of 717)
            raise SceneError(f"wavelength_m {self.wavelength_m!r}: expected a positive length")
        for name, shape in (("tx_pos_m", None), ("tx_vel_mps", None), ("rx_pos_m", None),
                            ("target_pos_m", (3,)), ("target_vel_mps", (3,)),
                            ("target_acc_mps2", (3,))):
            x = np.asarray(getattr(self, name), float)
            if (shape is not None and x.shape != shape) or (shape is None and (
                    x.ndim != 2 or x.shape[-1] != 3)):
                raise SceneError(f"{name} {x.shape}: expected "
                                 f"{shape if shape else '(n, 3)'}")
            if not np.all(np.isfinite(x)):  # (a NaN target had given S = 0 everywhere)
                raise SceneError(f"{name}: not finite ({x.tolist()})")
        if np.asarray(self.tx_vel_mps).shape != np.asarray(self.tx_pos_m).shape:
            raise SceneError(f"tx_vel_mps {np.shape(self.tx_vel_mps)}: expected tx_pos_m's "
                             f"shape {np.shape(self.tx_pos_m)}")
        for n, T in enumerate(np.asarray(self.tx_pos_m)):
            for k, R in enumerate(np.asarray(self.rx_pos_m)):
                if np.linalg.norm(T - R) < 1.0:
                    raise SceneError(f"receiver {k} is on top of transmitter {n} (less than "
                                     "1 m apart): the baseline has no length")

    def trajectory(self, t_s):
        """Target reference point position and velocity (n_t, 3) at t_s (n_t,)."""
        t = np.asarray(t_s, float)[:, None]
        p = self.target_pos_m + self.target_vel_mps * t + 0.5 * self.target_acc_mps2 * t * t
        return p, self.target_vel_mps + self.target_acc_mps2 * t

    def pair_geometry(self):
        return geometry.PairGeometry(np.asarray(self.tx_pos_m, float),
                                     np.asarray(self.tx_vel_mps, float),
                                     np.asarray(self.rx_pos_m, float))


def baseline_terms(scene: Scene, n, k, t_s):
    """Geometry of baseline (n, k) at t_s (n_t,): dict of d_t_m, d_r_m, d_m (n_t,), the
    transverse offset rho_m (n_t, 3) of P from the pierce point, the unit baseline b (n_t, 3),
    the excess path (m) and the scattered path's Doppler relative to the direct (Hz)."""
    t = np.asarray(t_s, float)
    P, V = scene.trajectory(t)
    T = scene.tx_pos_m[n] + scene.tx_vel_mps[n] * t[:, None]
    U = np.broadcast_to(scene.tx_vel_mps[n], T.shape)
    R = scene.rx_pos_m[k]
    TR = T - R
    L = np.linalg.norm(TR, axis=1)
    b = TR / L[:, None]
    d_r = np.einsum("ij,ij->i", P - R, b)
    d_t = L - d_r
    rho = P - R - d_r[:, None] * b
    TP = P - T
    RT = np.linalg.norm(TP, axis=1)
    RR = np.linalg.norm(P - R, axis=1)
    excess = RT + RR - L
    # d/dt of the excess path: (P - T).(V - U)/|P - T| + (P - R).V/|P - R| - (T - R).U/|T - R|
    rate = (np.einsum("ij,ij->i", TP, V - U) / RT + np.einsum("ij,ij->i", P - R, V) / RR
            - np.einsum("ij,ij->i", TR, U) / L)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where((d_r > 0) & (d_t > 0), d_t * d_r / (d_t + d_r), np.nan)
    return dict(d_t_m=d_t, d_r_m=d_r, d_m=d, rho_m=rho, b=b, excess_path_m=excess,
                doppler_hz=-rate / scene.wavelength_m, P=P, V=V)


def _relative_velocity(scene, n, k, g):
    """Target velocity relative to the pierce point, V - U d_r / L (n_t, 3)."""
    L = g["d_r_m"] + g["d_t_m"]
    return g["V"] - scene.tx_vel_mps[n][None, :] * (g["d_r_m"] / L)[:, None]


def _plane_basis(b):
    """Orthonormal e1, e2 (n_t, 3) perpendicular to b (n_t, 3)."""
    ref = np.where(np.abs(b[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]),
                   np.array([1.0, 0.0, 0.0]))
    e1 = np.cross(ref, b)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(b, e1)


def silhouette(scene: Scene, g):
    """Projected planform vertices (n_t, n_v, 2) relative to the pierce point, with the
    polygon starts, for the terms ``g`` of ``baseline_terms``."""
    x, y, _ = body_axes(g["V"])
    e1, e2 = _plane_basis(g["b"])
    polys = scene.planform.polygons
    starts = np.cumsum([0] + [p.shape[0] for p in polys])
    bv = np.concatenate(polys)  # (n_v, 2) along, across
    # 3-D offsets of every vertex from the pierce point: rho + along x + across y
    off = (g["rho_m"][:, None, :] + bv[None, :, 0:1] * x[:, None, :]
           + bv[None, :, 1:2] * y[:, None, :])
    verts = np.stack([np.einsum("tvj,tj->tv", off, e1), np.einsum("tvj,tj->tv", off, e2)],
                     axis=-1)
    return verts, starts


def _exact_field(scene, g):
    verts, starts = silhouette(scene, g)
    d = g["d_m"]
    ok = np.isfinite(d)
    S = np.zeros(d.shape, np.complex128)
    if np.any(ok):
        lam = scene.wavelength_m
        S[ok] = polygon_fields(verts[ok], starts, np.array(scene.planform.signs, float),
                               np.pi / (lam * d[ok]), -1j / (lam * d[ok]))
    return S


INTERP_PHASE_STEP = 0.05  # cycles of the fastest dechirped edge term per coarse step


def shadow_field(scene: Scene, n, k, t_s, exact=False):
    """S(t) of baseline (n, k) at t_s (n_t,), complex128, 0 where the target is not between
    the stations; and the baseline terms (``baseline_terms``) at t_s.

    Evaluated exactly at every instant when ``exact`` (or for short or irregular inputs).
    Otherwise exactly on a coarse grid and interpolated: S is dechirped by the reference
    point's own Fresnel phase, ``D = S exp(+j pi |rho|^2 / (lambda d))``, which leaves the
    silhouette's pattern, whose fastest term is an edge at the extent E from the reference
    point, ``exp(-j 2 pi v E t / (lambda d))``; the grid is fine enough for
    ``INTERP_PHASE_STEP`` cycles of that term per step, D is interpolated by cubic splines
    and re-chirped at t_s (error about (2 pi 0.05)^4 / 384 = 3e-5 of |S|; a test holds it
    to the exact evaluation)."""
    t = np.asarray(t_s, float)
    g = baseline_terms(scene, n, k, t)
    d = g["d_m"]
    if exact or t.size < 64 or not np.all(np.isfinite(d)) or np.any(np.diff(t) <= 0):
        return _exact_field(scene, g), g
    lam = scene.wavelength_m
    # the silhouette moves against the pierce point at the target's velocity less the pierce
    # point's own (the baseline turns about the receiver: U d_r / L)
    vmax = float(np.max(np.linalg.norm(_relative_velocity(scene, n, k, g), axis=1)))
    step = INTERP_PHASE_STEP * lam * float(np.min(d)) / max(vmax * scene.planform.extent_m,
                                                            1e-300)
    n_c = int(np.ceil((t[-1] - t[0]) / step)) + 1
    if n_c * 2 >= t.size:
        return _exact_field(scene, g), g
    tc = np.linspace(t[0], t[-1], max(n_c, 8))
    gc = baseline_terms(scene, n, k, tc)
    if not np.all(np.isfinite(gc["d_m"])):
        return _exact_field(scene, g), g
    Sc = _exact_field(scene, gc)

    def chirp(gg):
        return np.exp(1j * np.pi * np.sum(gg["rho_m"] ** 2, axis=1) / (lam * gg["d_m"]))

    from scipy.interpolate import CubicSpline

    D = CubicSpline(tc, Sc * chirp(gc))(t)
    return D / chirp(g), g


@dataclass(frozen=True)
class Crossings:
    """Truth of every baseline: crossing time (NaN where not crossed), the time of the
    excess path's minimum inside the span whether crossed or not (NaN when the minimum is at
    an end of the span), and at it the miss distance (m), the Fresnel distance (m) and the
    chirp rate v_perp^2 / (lambda d) (Hz/s) with v the target's velocity relative to the
    pierce point."""

    crossing_time_s: np.ndarray
    closest_time_s: np.ndarray
    miss_distance_m: np.ndarray
    fresnel_distance_m: np.ndarray
    chirp_rate_hzps: np.ndarray
    crossed: np.ndarray


def crossings(scene: Scene, t_start_s, t_end_s):
    """Crossing truth for every (n, k) over the span (see the module docstring)."""
    geom = scene.pair_geometry()
    p, v, a = (np.asarray(x, float) for x in (scene.target_pos_m, scene.target_vel_mps,
                                              scene.target_acc_mps2))
    tc = geometry.crossing_times_s(geom, p, v, a, 0.0, t_start_s, t_end_s)
    n_tx, n_rx = tc.shape
    shape = tc.shape
    miss = np.full(shape, np.nan)
    dd = np.full(shape, np.nan)
    mu = np.full(shape, np.nan)
    crossed = np.zeros(shape, bool)
    for n in range(n_tx):
        for k in range(n_rx):
            if not np.isfinite(tc[n, k]):
                continue
            g = baseline_terms(scene, n, k, np.array([tc[n, k]]))
            rho = float(np.linalg.norm(g["rho_m"][0]))
            miss[n, k] = rho
            dd[n, k] = g["d_m"][0]
            bvec = g["b"][0]
            vel = _relative_velocity(scene, n, k, g)[0]
            vperp2 = float(vel @ vel - (vel @ bvec) ** 2)
            mu[n, k] = vperp2 / (scene.wavelength_m * g["d_m"][0])
            crossed[n, k] = (g["d_r_m"][0] > 0 and g["d_t_m"][0] > 0
                             and rho <= g["d_r_m"][0] * math.tan(FS_REGION_RAD))
    tcross = np.where(crossed, tc, np.nan)
    return Crossings(tcross, tc, miss, dd, mu, crossed)
