"""Ground-robot paths for the synthetic sequences (``synth sequence --path row|loop``), and the IMU model.

A path is a plane curve given by its heading psi(s) over the arc length s, driven at a speed that is never zero
(the rig does not start still): s(t) = v t + A sin(w t). Heading and curvature kappa = dpsi/ds are closed forms,
so velocity s' T(s) and acceleration s'' T(s) + s'^2 kappa(s) N(s) (T = (cos psi, sin psi), N = T turned by
+90 deg) are exact; only the position, the integral of T, is a quadrature (64-point Gauss-Legendre per smooth
piece: exact to rounding for these integrands). Terrain adds centimetre bumps in height and sub-degree roll and
pitch (sines, exact derivatives too).

- ``row``: along the aisle at x = 0 (+y), weaving gently (heading +-1.5 deg).
- ``loop``: up the aisle at x = 0, a U-turn across in the headland to the next aisle (x = ``aisle_m``), back
  down it, a U-turn back to the start and on past it (``overlap_m``), so the end revisits the start. Each turn's
  curvature rises and falls as 1 - cos (zero at both ends, no jerk in the IMU); its lateral travel is the aisle
  spacing and, by symmetry, it ends level with where it began, so the loop closes exactly.

IMU model (``BMI270``): the OAK-D's Bosch BMI270 datasheet (BST-BMI270-DS000, table 1/2, typical values): gyro
output noise density 0.007 deg/s/sqrt(Hz), zero-rate offset +-0.5 deg/s; accelerometer output noise density
160 ug/sqrt(Hz), zero-g offset +-20 mg. The datasheet gives no bias random walk; 2e-5 rad/s^2/sqrt(Hz) and
3e-4 m/s^3/sqrt(Hz) are the order Kalibr/VINS users calibrate for BMI-class MEMS IMUs (stated as assumed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(64)


@dataclass(frozen=True)
class ImuNoise:
    """Per-sample IMU noise (the hover turn's own values; ``ImuDensities.per_sample`` for a datasheet's)."""

    gyro_noise: float = 0.004  # rad/s, std per 200 Hz sample
    gyro_bias_std: float = 0.003  # rad/s, std of the constant bias drawn per sequence
    gyro_walk: float = 2e-5  # rad/s per sqrt(sample), bias random walk
    accel_noise: float = 0.04  # m/s^2 per sample
    accel_bias_std: float = 0.05
    accel_walk: float = 2e-4


@dataclass(frozen=True)
class ImuDensities:
    """Continuous-time noise of a MEMS IMU; ``per_sample(rate)`` gives the discrete ``sequence.ImuNoise``."""

    gyro_density: float = math.radians(0.007)  # rad/s/sqrt(Hz), BMI270 typ.
    gyro_offset: float = math.radians(0.5)  # rad/s, std of the constant bias (zero-rate offset typ.)
    gyro_walk: float = 2e-5  # rad/s^2/sqrt(Hz), assumed (not in the datasheet)
    accel_density: float = 160e-6 * 9.80665  # m/s^2/sqrt(Hz), BMI270 typ.
    accel_offset: float = 0.020 * 9.80665  # m/s^2, zero-g offset typ.
    accel_walk: float = 3e-4  # m/s^3/sqrt(Hz), assumed
    source: str = (
        "Bosch BMI270 datasheet (BST-BMI270-DS000) typical noise densities and offsets; bias random walk assumed"
    )

    def per_sample(self, rate_hz: float) -> ImuNoise:
        root = math.sqrt(rate_hz)
        return ImuNoise(
            gyro_noise=self.gyro_density * root,
            gyro_bias_std=self.gyro_offset,
            gyro_walk=self.gyro_walk / root,
            accel_noise=self.accel_density * root,
            accel_bias_std=self.accel_offset,
            accel_walk=self.accel_walk / root,
        )


BMI270 = ImuDensities()


@dataclass(frozen=True)
class GroundPath:
    """A ground robot's body (FLU) along a plane path at a fixed height, with terrain bumps."""

    kind: str = "row"  # row | loop
    length_m: float = 20.0  # row: the drive; loop: each straight along an aisle
    aisle_m: float = 4.0  # loop: the lateral travel of each U-turn (the row spacing)
    overlap_m: float = 3.0  # loop: how far past the start it drives on
    speed_mps: float = 1.0
    surge: float = 0.15  # speed varies by this share (never zero: the rig is moving at t = 0)
    start_m: tuple = (0.0, 0.0, 1.0)  # first point of the path; z = body height
    bump_m: float = 0.01
    bump_deg: float = 0.4
    weave_deg: float = 1.5  # row: heading wave amplitude
    pieces: tuple = field(default=(), compare=False)  # filled in __post_init__: (s0, length, psi0, kind)

    def __post_init__(self):
        if self.kind == "row":
            pieces = ((0.0, self.total_m, math.pi / 2, "weave"),)
        else:
            turn = self.turn_m
            L = self.length_m
            pieces = (
                (0.0, L, math.pi / 2, "straight"),
                (L, turn, math.pi / 2, "turn"),
                (L + turn, L, -math.pi / 2, "straight"),
                (2 * L + turn, turn, -math.pi / 2, "turn"),
                (2 * L + 2 * turn, self.overlap_m, -3 * math.pi / 2, "straight"),
            )
        object.__setattr__(self, "pieces", pieces)

    # -------------------------------------------------------------- geometry over the arc length

    @property
    def turn_m(self) -> float:
        """Arc length of a U-turn whose lateral travel is ``aisle_m``: travel = c L with c = int_0^1 sin(phi(w)) dw,
        phi(w) = pi (w - sin(2 pi w) / (2 pi))."""
        w = (_NODES + 1) / 2
        c = float(np.sum(_WEIGHTS / 2 * np.sin(np.pi * (w - np.sin(2 * np.pi * w) / (2 * np.pi)))))
        return self.aisle_m / c

    @property
    def loop_m(self) -> float:
        """Arc length once round the loop (back at the start)."""
        return 2 * self.length_m + 2 * self.turn_m

    @property
    def total_m(self) -> float:
        return self.length_m if self.kind == "row" else self.loop_m + self.overlap_m

    @property
    def duration_s(self) -> float:
        """Time to drive ``total_m`` (the speed's surge averages out over whole periods, near enough)."""
        return self.total_m / self.speed_mps

    def _piece(self, s):
        s = np.asarray(s, float)
        starts = np.array([p[0] for p in self.pieces])
        return np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(self.pieces) - 1)

    def _heading_local(self, piece, u):
        """Heading and curvature at ``u`` metres into ``piece``."""
        s0, length, psi0, kind = piece
        if kind == "straight":
            return psi0 + 0 * u, 0 * u
        if kind == "weave":
            a, k = math.radians(self.weave_deg), 2 * math.pi / 12.0  # a 12 m wave
            return psi0 + a * np.sin(k * u), a * k * np.cos(k * u)
        w = u / length  # turn: right (clockwise) by pi
        phi = np.pi * (w - np.sin(2 * np.pi * w) / (2 * np.pi))
        return psi0 - phi, -(np.pi / length) * (1 - np.cos(2 * np.pi * w))

    def heading(self, s):
        s = np.asarray(s, float)
        out_psi, out_k = np.zeros_like(s), np.zeros_like(s)
        idx = self._piece(s)
        for i, piece in enumerate(self.pieces):
            m = idx == i
            if np.any(m):
                out_psi[m], out_k[m] = self._heading_local(piece, s[m] - piece[0])
        return out_psi, out_k

    def point(self, s) -> np.ndarray:
        """Plane position at arc length(s) ``s``: the start, the whole pieces before, and a Gauss-Legendre
        quadrature of (cos psi, sin psi) over the last one."""
        s = np.atleast_1d(np.asarray(s, float))
        ends = [np.array(self.start_m[:2], float)]
        for piece in self.pieces[:-1]:
            ends.append(ends[-1] + self._integral(piece, piece[1]))
        out = np.zeros((len(s), 2))
        idx = self._piece(s)
        for j, (sj, i) in enumerate(zip(s, idx)):
            piece = self.pieces[i]
            out[j] = ends[i] + self._integral(piece, sj - piece[0])
        return out

    def _integral(self, piece, u: float) -> np.ndarray:
        nodes = (_NODES + 1) / 2 * u
        psi, _ = self._heading_local(piece, nodes)
        return u / 2 * np.array([np.sum(_WEIGHTS * np.cos(psi)), np.sum(_WEIGHTS * np.sin(psi))])

    # -------------------------------------------------------------- over time

    def _omega(self) -> float:
        return 2 * math.pi / 7.0  # the speed surges with a 7 s period

    def s(self, t):
        t, w = np.asarray(t, float), self._omega()
        a = self.surge * self.speed_mps / w
        return self.speed_mps * t + a * np.sin(w * t)

    def _s_dot(self, t):
        t, w = np.asarray(t, float), self._omega()
        return self.speed_mps * (1 + self.surge * np.cos(w * t)), -self.speed_mps * self.surge * w * np.sin(w * t)

    def position(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        xy = self.point(self.s(t)).reshape(*t.shape, 2)
        z = self.start_m[2] + self.bump_m * np.sin(2.3 * t + 0.4)
        return np.concatenate([xy, np.asarray(z)[..., None]], axis=-1)

    def velocity(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        psi, _ = self.heading(self.s(t))
        v, _ = self._s_dot(t)
        vz = self.bump_m * 2.3 * np.cos(2.3 * t + 0.4)
        return np.stack([v * np.cos(psi), v * np.sin(psi), vz], axis=-1)

    def acceleration(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        psi, kappa = self.heading(self.s(t))
        v, dv = self._s_dot(t)
        az = -self.bump_m * 2.3**2 * np.sin(2.3 * t + 0.4)
        tx, ty = np.cos(psi), np.sin(psi)
        return np.stack([dv * tx - v * v * kappa * ty, dv * ty + v * v * kappa * tx, az], axis=-1)

    def angles(self, t):
        t = np.asarray(t, float)
        psi, _ = self.heading(self.s(t))
        a = math.radians(self.bump_deg)
        return psi, a * np.sin(1.9 * t + 0.3), a * np.sin(1.3 * t + 1.1)  # yaw, pitch, roll

    def rotation(self, t) -> np.ndarray:
        """World-from-body rotation(s), R = Rz(yaw) Ry(pitch) Rx(roll)."""
        yaw, pitch, roll = np.broadcast_arrays(*self.angles(t))
        return Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=-1)).as_matrix()

    def angular_velocity_body(self, t) -> np.ndarray:
        """omega in the body frame from the Euler rates (exact): for R = Rz(y) Ry(p) Rx(r),
        omega_body = (r' - y' sin p, p' cos r + y' cos p sin r, -p' sin r + y' cos p cos r)."""
        t = np.asarray(t, float)
        psi, kappa = self.heading(self.s(t))
        v, _ = self._s_dot(t)
        a = math.radians(self.bump_deg)
        pitch, roll = a * np.sin(1.9 * t + 0.3), a * np.sin(1.3 * t + 1.1)
        dy, dp, dr = v * kappa, a * 1.9 * np.cos(1.9 * t + 0.3), a * 1.3 * np.cos(1.3 * t + 1.1)
        return np.stack(
            [
                dr - dy * np.sin(pitch),
                dp * np.cos(roll) + dy * np.cos(pitch) * np.sin(roll),
                -dp * np.sin(roll) + dy * np.cos(pitch) * np.cos(roll),
            ],
            axis=-1,
        )

    def describe(self) -> dict:
        keep = ("kind", "length_m", "aisle_m", "overlap_m", "speed_mps", "surge", "start_m", "bump_m", "bump_deg")
        info = {k: getattr(self, k) for k in keep}
        info["start_m"] = list(self.start_m)
        info.update(total_m=round(self.total_m, 4), duration_s=round(self.duration_s, 4))
        if self.kind == "loop":
            info.update(turn_m=round(self.turn_m, 4), loop_m=round(self.loop_m, 4))
        else:
            info["weave_deg"] = self.weave_deg
        return info


def ground_layout_range(path: GroundPath) -> tuple[float, float]:
    """The orchard rows' y extent for a path: a loop needs headlands clear of trees for its U-turns (2.5 m
    beyond the straights' ends, the crowns' reach), a row drives inside the default block."""
    if path.kind != "loop":
        return (-30.0, 60.0)
    y0 = path.start_m[1]
    return (y0 + 1.5, y0 + path.length_m - 1.5)
