"""Linear hover controller of Ng et al. (2004) for the helicopter hover observation.

Reference: A. Y. Ng, H. J. Kim, M. I. Jordan, S. Sastry, "Autonomous helicopter
flight via reinforcement learning", NIPS 2004 (and Ng et al., "Autonomous
inverted helicopter flight via reinforcement learning", ISER 2004): each
control channel is a linear function of a few body-frame errors, with the
position errors saturated, around the trim controls.
"""

from __future__ import annotations

import math

import numpy as np

# Observation layout of simulators.helicopter.HoverEnv (body frame, SI units).
EX, EY, EZ, U, V, W, P, Q, R, NX, NY, NZ, IX, IY, IZ = range(15)

GAIN_NAMES = (
    "collective.ez", "collective.w",
    "elevator.ex", "elevator.u", "elevator.q", "elevator.ny",
    "aileron.ey", "aileron.v", "aileron.p", "aileron.nx",
    "rudder.r", "rudder.nz",
)
INTEGRAL_GAIN_NAMES = ("collective.iz", "elevator.ix", "aileron.iy")

# Hand-tuned gains. Start: the measured stick sensitivities of the ah1s in hover
# (per unit stick: heave 12.7 m/s^2, pitch 2.0, roll 1.9, yaw 1.4 rad/s^2) and
# pole placement channel by channel. Then tuned by hand in light turbulence
# (scenario seeds 0-3, 30 s): scaling the position gains by 5, the velocity
# gains by 4 and the attitude gains by 2 took the RMS position error from 2.4 m
# to 0.56 m, no crashes. The result: attitude loops at about 2.8 rad/s with
# damping 1, position loops at about 0.8 rad/s with damping 0.9 (through
# g x tilt), heave at 1 rad/s, yaw at 2 rad/s.
DEFAULT_GAINS = np.array([
    0.08, 0.11,                 # collective: z error (m), w (m/s)
    -0.25, -0.56, 2.8, -4.0,    # elevator: x error, u, q, n_y
    -0.25, -0.56, -2.8, 4.0,    # aileron: y error, v, p, n_x
    2.0, -2.9,                  # rudder: r, n_z
])
# Integral gains (per m s) of the extended variant; small, to remove steady offsets.
DEFAULT_INTEGRAL_GAINS = np.array([0.01, -0.005, -0.005])


class LinearHoverController:
    """``action = K(theta) features(obs)``: the 12-gain hover controller (15 with integrals).

    Actions are stick offsets from trim (the trim itself is fixed by the
    environment), so a zero gain vector holds the trim sticks.

    | Channel    | Gains (theta order)                              |
    |------------|--------------------------------------------------|
    | collective | ``sat(e_z)``, ``w``                              |
    | elevator   | ``sat(e_x)``, ``u``, ``q``, ``n_y``              |
    | aileron    | ``sat(e_y)``, ``v``, ``p``, ``n_x``              |
    | rudder     | ``r``, ``n_z``                                   |
    | integral   | ``sat(I_z)`` collective, ``sat(I_x)`` elevator,  |
    |            | ``sat(I_y)`` aileron (only with ``integral``)    |

    Parameters
    ----------
    theta: gain vector, 12 entries (15 with ``integral=True``), order above.
    integral: add the three integral-of-position-error gains.
    position_limit_m: saturation of the position errors (m).
    integral_limit_ms: saturation of the integrated position errors (m s).
    action_limit: the action is clipped to +-this stick offset.
    """

    def __init__(self, theta, *, integral: bool = False, position_limit_m: float = 3.0,
                 integral_limit_ms: float = 10.0, action_limit: float = 1.0):
        theta = np.asarray(theta, dtype=float)
        expected = self.dimension(integral)
        if theta.shape != (expected,):
            raise ValueError(f"theta must have {expected} gains (integral={integral}), "
                             f"got shape {theta.shape}")
        for name, value in (("position_limit_m", position_limit_m),
                            ("integral_limit_ms", integral_limit_ms), ("action_limit", action_limit)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        self.theta = theta
        self.integral = integral
        self.position_limit_m = float(position_limit_m)
        self.integral_limit_ms = float(integral_limit_ms)
        self.action_limit = float(action_limit)
        self._gains = theta.tolist()

    @staticmethod
    def dimension(integral: bool = False) -> int:
        """Number of gains: 12, or 15 with integral terms."""
        return len(GAIN_NAMES) + (len(INTEGRAL_GAIN_NAMES) if integral else 0)

    @staticmethod
    def default_gains(integral: bool = False) -> np.ndarray:
        """The documented hand-tuned gains (with small integral gains if ``integral``)."""
        if integral:
            return np.concatenate([DEFAULT_GAINS, DEFAULT_INTEGRAL_GAINS])
        return DEFAULT_GAINS.copy()

    def __call__(self, obs) -> np.ndarray:
        """Stick offsets (collective, elevator, aileron, rudder) for one observation array."""
        return np.array(self.act_values(obs.tolist() if isinstance(obs, np.ndarray) else list(obs)))

    def act_values(self, o: list) -> tuple[float, float, float, float]:
        """The same action from and to plain floats (the fast path of rollout loops)."""
        lim = self.position_limit_m
        ex, ey, ez = o[EX], o[EY], o[EZ]
        ex = ex if -lim <= ex <= lim else (lim if ex > lim else -lim)
        ey = ey if -lim <= ey <= lim else (lim if ey > lim else -lim)
        ez = ez if -lim <= ez <= lim else (lim if ez > lim else -lim)
        k = self._gains
        collective = k[0] * ez + k[1] * o[W]
        elevator = k[2] * ex + k[3] * o[U] + k[4] * o[Q] + k[5] * o[NY]
        aileron = k[6] * ey + k[7] * o[V] + k[8] * o[P] + k[9] * o[NX]
        rudder = k[10] * o[R] + k[11] * o[NZ]
        if self.integral:
            ilim = self.integral_limit_ms
            collective += k[12] * min(max(o[IZ], -ilim), ilim)
            elevator += k[13] * min(max(o[IX], -ilim), ilim)
            aileron += k[14] * min(max(o[IY], -ilim), ilim)
        a = self.action_limit
        if -a <= collective <= a and -a <= elevator <= a and -a <= aileron <= a and -a <= rudder <= a:
            return collective, elevator, aileron, rudder
        return (min(max(collective, -a), a), min(max(elevator, -a), a),
                min(max(aileron, -a), a), min(max(rudder, -a), a))
