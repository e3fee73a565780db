"""Hover of JSBSim's AH-1S Cobra as a Gymnasium environment (``polsearch/HelicopterHover-v0``)."""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np

from polsearch.common.checks import check_choice, check_number, check_positive_float, check_positive_int
from polsearch.policies.hover import LinearHoverController
from polsearch.simulators._hover_episode import REASONS, REWARD_TERMS, Episode, Limits, episode_figures
from polsearch.simulators._jsbsim import FT, new_fdm
from polsearch.simulators._trim import HoverTrim, hold_in_hover, initialize, set_wind, trim_hover

KNOT = 0.514444      # metres per second per knot

# MIL-F-8785C low-altitude turbulence: the wind speed at 20 ft sets the intensity
# (light 15 kt, moderate 30 kt, severe 45 kt); JSBSim's severity index only matters
# above 2000 ft (3: 1e-2 exceedance probability, 4: 1e-3, 6: 1e-5).
TURBULENCE = {
    "none": (0.0, 0),
    "light": (15.0 * KNOT, 3),
    "moderate": (30.0 * KNOT, 4),
    "severe": (45.0 * KNOT, 6),
}
_MILSPEC = 3

# Nominal standard deviations of the sensor noise (scaled by ``sensor_noise``) for
# position (m), velocity (m/s), body rates (rad/s) and attitude (rad).
NOISE_STD = np.repeat([0.1, 0.05, 0.01, 0.005], 3)
# Standard deviations of the initial-state perturbation (scaled by ``initial_noise``):
# target offset (m), body velocity (m/s), body rates (rad/s).
INITIAL_STD = (0.1, 0.1, 0.01)

# The heading (deg) of each ``heading`` choice as a function of the direction the wind blows from (deg).
# ``across_gusts`` squares the nose to the axis of JSBSim's rolling gust: its MIL-F-8785C model
# (FGWinds) rotates the gust components by minus the mean wind's azimuth psi_w (the direction the
# air moves to), so in the body the roll gust is xi_p cos(psi + psi_w) + xi_q sin(psi + psi_w);
# psi = 90 deg - psi_w = 270 deg - from puts xi_p (0.34 rad/s RMS in moderate turbulence) on the
# pitch axis. That axis is the mean wind's only for winds from N, E, S or W.
HEADINGS = {
    "north": lambda wind_from: 0.0,
    "into_wind": lambda wind_from: wind_from,
    "wind_left": lambda wind_from: wind_from + 90.0,     # the steady wind from 270 deg relative
    "wind_right": lambda wind_from: wind_from - 90.0,    # from 90 deg relative
    "across_gusts": lambda wind_from: 270.0 - wind_from,
}

OBS_DIM = 15
# Bounds on the work one episode can be asked for.
MAX_DURATION_S = 3600.0
MAX_DT = 0.05                 # s; longer steps make the simulation unstable
MAX_EPISODE_STEPS = 432_000   # one hour at 120 Hz
MAX_ACTUATOR_DELAY = 1024     # steps (the C loop's queue)
_INFO_KEYS = tuple("cost_" + name for name in REWARD_TERMS)


def wind_ned(speed_mps: float, from_deg: float) -> tuple[float, float, float]:
    """Steady wind vector (NED, ft/s) of ``speed_mps`` blowing FROM ``from_deg`` (0 = north)."""
    a = math.radians(from_deg)
    s = speed_mps / FT
    return (-s * math.cos(a), -s * math.sin(a), 0.0)


class HoverEnv(gymnasium.Env):
    """Hold JSBSim's AH-1S Cobra helicopter in hover at a fixed point, in wind and turbulence.

    ## Description
    The JSBSim ``ah1s`` rotorcraft (FGRotor main and tail rotor, RPM governor on,
    AFCS off: the policy is the only controller) starts in a trimmed hover at
    ``height_m`` above flat ground at sea level, heading north. The trim (sticks
    and attitude at which forces and moments balance in the scenario's steady
    wind) is computed by the package's own hold-down Newton trim and cached per
    wind condition in the process. Actions are stick offsets from that trim; the
    task is to stay at the target point, at the trim attitude, with gentle
    control. Every episode uses a fresh JSBSim instance, so a scenario seed and
    a policy give a bit-identical return in any process. :meth:`rollout` runs a
    whole episode of any controller in a tight Python loop (same dynamics, reward
    and termination as :meth:`step`); :meth:`fly` runs the linear hover
    controller's episode in C with the same result, at nearly JSBSim's own
    step rate (the ``helicopter-hover`` objective's path).

    ## Action Space
    ``Box(-1, 1, (4,), float64)``: offsets from the trim sticks. The command
    ``trim + offset`` is clipped to the stick range; a step where any channel is
    clipped counts as saturated.

    | Num | Action                                   | Stick range | Unit       |
    |-----|------------------------------------------|-------------|------------|
    | 0   | collective (``fcs/collective-cmd-norm``) | 0 .. 1      | normalized |
    | 1   | longitudinal cyclic (``elevator``)       | -1 .. 1     | normalized |
    | 2   | lateral cyclic (``aileron``)             | -1 .. 1     | normalized |
    | 3   | pedals (``rudder``)                      | -1 .. 1     | normalized |

    ## Observation Space
    ``Box(-inf, inf, (15,), float64)``, all in the body frame (x forward, y right,
    z down). Position error is position minus target; the rotation vector ``n``
    rotates the body onto the trim attitude (small angles: ``n_x ~ phi_trim - phi``).
    With ``sensor_noise > 0`` entries 0-11 carry Gaussian noise of standard
    deviation ``sensor_noise`` x (0.1 m, 0.05 m/s, 0.01 rad/s, 0.005 rad).

    | Num   | Observation                                        | Unit  |
    |-------|----------------------------------------------------|-------|
    | 0-2   | position error x, y, z                             | m     |
    | 3-5   | velocity u, v, w (ground-relative)                 | m/s   |
    | 6-8   | body rates p, q, r                                 | rad/s |
    | 9-11  | rotation vector n_x, n_y, n_z to the trim attitude | rad   |
    | 12-14 | time integral of the (observed) NED position error,| m s   |
    |       | rotated into the body frame                        |       |

    ## Rewards
    ``reward = -dt * min(cost, cost_cap)`` with the cost rate (per second)
    ``cost = w_position |e|^2 + w_velocity |v|^2 + w_attitude |n|^2
    + w_control |a|^2 + w_control_rate |(a - a_prev) / dt|^2``
    on the true (noise-free) state, ``e`` in m, ``v`` in m/s, ``n`` in rad and ``a``
    the applied stick offsets (after clipping, delay included); ``a_prev`` starts
    at 0. Defaults: ``w_position = 1``, ``w_velocity = 0.1``, ``w_attitude = 1``,
    ``w_control = 10``, ``w_control_rate = 0.01``, ``cost_cap = 1000``. Both
    control terms are needed: a state-only cost breeds bang-bang gains that crash
    under noise. On termination the episode is charged ``cost_cap * dt`` for every
    remaining step plus ``cost_cap * duration_s`` once, so a terminated episode
    scores below every episode that survives. Each step's ``info`` holds the
    reward terms (``cost_<term>``, already multiplied by ``dt`` and weight).

    ## Starting State
    Trimmed hover with the rotor governed at 324 rpm, heading north, or with
    another ``heading`` a heading set by the scenario's wind direction (see
    ``HEADINGS``; the trim and the target heading follow it); the scenario seed draws a
    target offset (std 0.1 m per axis), body velocity (std 0.1 m/s) and body
    rates (std 0.01 rad/s), each scaled by ``initial_noise``; the wind direction
    (if ``wind_dir_deg`` is None), the turbulence seed and the sensor noise.

    ## Episode End
    Truncation after ``duration_s``. Termination (a crash) when the position
    error exceeds ``max_position_error_m``, ``|phi|`` or ``|theta|`` exceeds
    ``max_attitude_rad``, the height drops below ``min_height_m``, the rotor rpm
    leaves ``rpm_range`` or any state value is not finite. The last step's
    ``info`` holds ``rms_position_m``, ``rms_yaw_deg``, ``saturated_fraction``,
    ``crashed``, ``termination`` (reason or ``""``) and the episode totals of
    the reward terms (``total_cost_<term>``).

    ## Arguments
    | Parameter              | Default  | Description                                           |
    |------------------------|----------|-------------------------------------------------------|
    | ``duration_s``         | 30.0     | episode length (s)                                    |
    | ``dt``                 | 1/120    | simulation and control step (s)                       |
    | ``height_m``           | 22.86    | hover height above ground (75 ft)                     |
    | ``wind_mps``           | 5.144    | steady wind speed (10 kt)                             |
    | ``wind_dir_deg``       | None     | direction the wind blows from; None: random per seed  |
    | ``heading``            | "north"  | north, into_wind, wind_left, wind_right, across_gusts |
    |                        |          | (``HEADINGS``): the heading, set by the wind direction|
    | ``turbulence``         | "light"  | none, light, moderate, severe: MIL-F-8785C with a     |
    |                        |          | 20-ft wind of 15, 30, 45 kt (JSBSim ``turb-type`` 3)  |
    | ``sensor_noise``       | 0.0      | multiple of the nominal sensor noise                  |
    | ``actuator_delay``     | 0        | steps between an action and its effect                |
    | ``initial_noise``      | 1.0      | multiple of the initial-state perturbation            |
    | ``w_position`` ...     | see above| cost weights                                          |
    | ``cost_cap``           | 1000.0   | cap of the cost rate; termination penalty rate        |
    | ``max_position_error_m``| 30.0    | safety box radius (m)                                 |
    | ``max_attitude_rad``   | 1.0      | roll and pitch limit (rad)                            |
    | ``min_height_m``       | 3.048    | lowest height (10 ft)                                 |
    | ``rpm_range``          | (250, 420)| allowed main-rotor rpm                               |

    ## Version History
    * v0: first version.
    """

    metadata = {"render_modes": []}

    def __init__(self, *, duration_s: float = 30.0, dt: float = 1.0 / 120.0,
                 height_m: float = 75.0 * FT, wind_mps: float = 10.0 * KNOT,
                 wind_dir_deg: float | None = None, turbulence: str = "light",
                 sensor_noise: float = 0.0, actuator_delay: int = 0,
                 initial_noise: float = 1.0, heading: str = "north",
                 w_position: float = 1.0, w_velocity: float = 0.1, w_attitude: float = 1.0,
                 w_control: float = 10.0, w_control_rate: float = 0.01,
                 cost_cap: float = 1000.0, max_position_error_m: float = 30.0,
                 max_attitude_rad: float = 1.0, min_height_m: float = 10.0 * FT,
                 rpm_range: tuple[float, float] = (250.0, 420.0)):
        check_positive_float("duration_s", duration_s, maximum=MAX_DURATION_S)
        check_positive_float("dt", dt, maximum=MAX_DT)
        if round(duration_s / dt) > MAX_EPISODE_STEPS:
            raise ValueError(f"duration_s / dt must be at most {MAX_EPISODE_STEPS} steps, got "
                             f"{duration_s!r} / {dt!r}")
        check_positive_float("min_height_m", min_height_m)
        check_positive_float("height_m", height_m)
        if height_m <= min_height_m:
            raise ValueError(f"height_m must be above min_height_m={min_height_m}, got {height_m!r}")
        check_positive_float("wind_mps", wind_mps, allow_zero=True)
        check_number("wind_dir_deg", 0.0 if wind_dir_deg is None else wind_dir_deg)
        check_choice("heading", heading, tuple(HEADINGS))
        check_choice("turbulence", turbulence, tuple(TURBULENCE))
        check_positive_float("sensor_noise", sensor_noise, allow_zero=True)
        check_positive_int("actuator_delay", actuator_delay, minimum=0, maximum=MAX_ACTUATOR_DELAY)
        check_positive_float("initial_noise", initial_noise, allow_zero=True)
        for name, value in (("w_position", w_position), ("w_velocity", w_velocity),
                            ("w_attitude", w_attitude), ("w_control", w_control),
                            ("w_control_rate", w_control_rate)):
            check_positive_float(name, value, allow_zero=True)
        check_positive_float("cost_cap", cost_cap)
        check_positive_float("max_position_error_m", max_position_error_m)
        check_positive_float("max_attitude_rad", max_attitude_rad)
        if len(rpm_range) != 2 or not 0 <= rpm_range[0] < 324.0 < rpm_range[1]:
            raise ValueError(f"rpm_range must be (low, high) around 324 rpm, got {rpm_range!r}")

        self.duration_s, self.dt = float(duration_s), float(dt)
        self.max_steps = max(1, round(duration_s / dt))
        self.height_m, self.wind_mps, self.wind_dir_deg = float(height_m), float(wind_mps), wind_dir_deg
        self.heading = heading
        self.turbulence = turbulence
        self.sensor_noise, self.actuator_delay = float(sensor_noise), int(actuator_delay)
        self.initial_noise = float(initial_noise)
        self.weights = (w_position, w_velocity, w_attitude, w_control, w_control_rate)
        self.cost_cap = float(cost_cap)
        self.max_position_error_m, self.max_attitude_rad = max_position_error_m, max_attitude_rad
        self.min_height_m, self.rpm_range = min_height_m, tuple(rpm_range)

        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (4,), np.float64)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float64)
        self.fdm = None
        self.trim: HoverTrim | None = None

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start a fresh JSBSim instance in trimmed hover for the scenario ``seed``."""
        super().reset(seed=seed)
        rng = self.np_random
        wind_dir = rng.uniform(0.0, 360.0) if self.wind_dir_deg is None else self.wind_dir_deg
        offset = rng.normal(0.0, INITIAL_STD[0] * self.initial_noise, 3)
        uvw = rng.normal(0.0, INITIAL_STD[1] * self.initial_noise, 3) / FT
        pqr = rng.normal(0.0, INITIAL_STD[2] * self.initial_noise, 3)
        turbulence_seed = int(rng.integers(0, 2**31 - 1))
        noise = (rng.standard_normal((self.max_steps + 1, 12)) * NOISE_STD * self.sensor_noise
                 if self.sensor_noise > 0 else None)

        wind = wind_ned(self.wind_mps, wind_dir)
        height_ft = self.height_m / FT
        psi = math.radians(HEADINGS[self.heading](wind_dir) % 360.0)
        self.trim = trim = trim_hover(height_ft, wind, psi, self.dt)
        self.fdm = fdm = new_fdm(self.dt)
        hold_in_hover(fdm, trim, height_ft=height_ft, wind_ned_fps=wind, dt=self.dt)
        initialize(fdm, height_ft=height_ft, phi=trim.phi, theta=trim.theta, psi=trim.psi,
                   uvw_fps=uvw, pqr_rad_s=pqr)
        set_wind(fdm, wind)
        fdm["fcs/throttle-pid/initial-integrator-value"] = trim.throttle
        fdm["forces/hold-down"] = 0.0
        w20, severity = TURBULENCE[self.turbulence]
        if w20 > 0:
            fdm["atmosphere/turb-type"] = _MILSPEC
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20 / FT
            fdm["atmosphere/turbulence/milspec/severity"] = severity
        fdm["simulation/randomseed"] = turbulence_seed

        target = (float(offset[0]), float(offset[1]), -self.height_m + float(offset[2]))
        limits = Limits(self.max_position_error_m, self.max_attitude_rad, self.min_height_m,
                        *self.rpm_range)
        self._episode = Episode(fdm, trim=trim, target_ned_m=target, dt=self.dt, weights=self.weights,
                                cost_cap=self.cost_cap, limits=limits,
                                actuator_delay=self.actuator_delay, noise=noise)
        obs = np.array(self._episode.observe())
        self._observation = np.empty(obs.shape)  # the stepper writes each step's observation here
        self._stepper = self._episode.stepper(self.max_steps, self._observation, _INFO_KEYS)
        return obs, {"trim_controls": trim.controls, "wind_dir_deg": float(wind_dir)}

    # ------------------------------------------------------------------- step
    def step(self, action):
        """Apply stick offsets for one ``dt``; returns Gymnasium's 5-tuple.

        The step runs in C (``simulators/_hover_loop.c``'s ``Stepper``), with the dynamics
        interface, observation, cost and termination of the Python reference
        :meth:`rollout` uses (tested equal, step for step).
        """
        if self.fdm is None:
            raise RuntimeError("call reset() before step()")
        a0, a1, a2, a3 = action.tolist() if isinstance(action, np.ndarray) else action
        cost, reason_index, steps, info = self._stepper.tick(a0, a1, a2, a3)
        obs = self._observation.copy()
        terminated = reason_index != 0
        truncated = not terminated and steps >= self.max_steps
        reward = -cost
        if terminated:
            reward -= self._crash_penalty(steps)
            obs[~np.isfinite(obs)] = 0.0
        if terminated or truncated:
            info.update(episode_figures(*self._stepper.state(), REASONS[reason_index]))
            self.fdm = None
        return obs, reward, terminated, truncated, info

    def rollout(self, act, seed: int | None = None) -> tuple[float, int, dict[str, Any]]:
        """One whole episode from ``reset(seed=seed)`` in a tight loop: ``(return, steps, metrics)``.

        ``act`` maps the observation as a list of 15 floats to 4 stick offsets
        (any sequence); the dynamics, reward and termination are exactly those
        of :meth:`step`, without building arrays and info dicts each step.
        """
        self.reset(seed=seed)
        tick = self._episode.tick
        values = self._episode.observe()
        total, reason, steps = 0.0, "", 0
        for steps in range(1, self.max_steps + 1):
            a0, a1, a2, a3 = act(values)
            values, cost, reason = tick(a0, a1, a2, a3)
            total -= cost
            if reason:
                total -= self._crash_penalty(steps)
                break
        self.fdm = None
        return total, steps, self._episode.metrics(reason)

    def fly(self, controller: LinearHoverController, seed: int | None = None) -> tuple[float, int, dict[str, Any]]:
        """:meth:`rollout` of the linear hover controller, with the whole episode in C: same result, faster.

        The loop of ``simulators/_hover_loop.c`` calls the same JSBSim bindings
        and does the same arithmetic as :meth:`rollout` with
        ``controller.act_values`` (tested equal), without Python between two
        simulator steps.
        """
        self.reset(seed=seed)
        total, steps, reason = self._episode.fly_linear(controller, self.max_steps)
        if reason:
            total -= self._crash_penalty(steps)
        self.fdm = None
        return total, steps, self._episode.metrics(reason)

    def _crash_penalty(self, steps: int) -> float:
        """The termination charge: the capped cost for each remaining step, plus one episode's worth."""
        return self.cost_cap * (self.dt * (self.max_steps - steps) + self.duration_s)

    def close(self):
        """Release the JSBSim instance."""
        self.fdm = None

