"""An example polsearch objective plugin: PD gains that bring a mass-spring system to rest.

The plugin contract (see polsearch's ``docs/objectives.md``): a factory,
declared as an entry point in the group ``polsearch.objectives``, is called
with the job's ``objective.params`` and returns an object with

- ``dimension`` (int): number of parameters;
- optionally ``bounds`` (``(lower, upper)`` arrays), ``x0`` (array) and
  ``direction`` (``"maximize"``, the default, or ``"minimize"``);
- ``evaluate(theta, seed)`` returning a float, or a dict with ``value`` and
  further metrics (and ``steps``, the simulator steps it took).

The object is pickled to the service's worker processes, so it holds only its
parameters. ``seed`` is the PEGASUS scenario: every random draw of one
evaluation comes from it, so the same ``(theta, seed)`` gives the same value.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PDOscillator"]


class PDOscillator:
    """Tune the gains of ``u = -kp*x - kd*v`` for ``m*x'' = -k*x - c*x' + u`` from a random push.

    Each scenario starts at a displacement and velocity drawn from the seed and
    simulates ``duration_s`` seconds with semi-implicit Euler steps. The cost
    is the time-weighted absolute error plus a control-effort penalty,
    ``mean(t * |x|) + effort_weight * mean(u**2)``, to be minimized.

    Parameters
    ----------
    mass: mass in kg.
    stiffness: spring constant k in N/m.
    damping: passive damping c in N s/m.
    duration_s: simulated seconds per scenario.
    dt: integration step in seconds.
    effort_weight: weight of the mean squared control force in the cost.
    """

    dimension = 2
    direction = "minimize"

    def __init__(self, mass: float = 1.0, stiffness: float = 4.0, damping: float = 0.1, duration_s: float = 5.0,
                 dt: float = 0.01, effort_weight: float = 0.001) -> None:
        for name, value in (("mass", mass), ("stiffness", stiffness), ("duration_s", duration_s), ("dt", dt)):
            if not isinstance(value, (int, float)) or not value > 0:
                raise ValueError(f"{name} must be a number > 0, got {value!r}")
        if not isinstance(damping, (int, float)) or damping < 0:
            raise ValueError(f"damping must be a number >= 0, got {damping!r}")
        if not isinstance(effort_weight, (int, float)) or effort_weight < 0:
            raise ValueError(f"effort_weight must be a number >= 0, got {effort_weight!r}")
        self.mass, self.stiffness, self.damping = float(mass), float(stiffness), float(damping)
        self.duration_s, self.dt, self.effort_weight = float(duration_s), float(dt), float(effort_weight)
        self.bounds = (np.array([0.0, 0.0]), np.array([50.0, 20.0]))  # kp, kd
        self.x0 = np.array([1.0, 1.0])

    def evaluate(self, theta: np.ndarray, seed: int) -> dict:
        """Cost of gains ``theta = (kp, kd)`` on scenario ``seed`` (lower is better), with metrics."""
        kp, kd = float(theta[0]), float(theta[1])
        rng = np.random.default_rng(seed)
        x, v = rng.uniform(-1.0, 1.0), rng.uniform(-0.5, 0.5)
        steps = int(round(self.duration_s / self.dt))
        weighted_error = effort = peak_late = 0.0
        for i in range(steps):
            u = -kp * x - kd * v
            v += self.dt * (u - self.stiffness * x - self.damping * v) / self.mass
            x += self.dt * v
            t = (i + 1) * self.dt
            weighted_error += t * abs(x)
            effort += u * u
            if t > self.duration_s / 2:
                peak_late = max(peak_late, abs(x))
        cost = weighted_error / steps + self.effort_weight * effort / steps
        return {"value": cost, "steps": steps, "final_abs_x": abs(x), "late_peak_abs_x": peak_late}
