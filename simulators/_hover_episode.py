"""The per-step work of one hover episode, as a tight closure over plain floats.

Kept apart from the Gymnasium wrapper so that both ``HoverEnv.step`` and the
``HoverEnv.rollout`` loop share one implementation of the dynamics
interface, observation, cost and termination. :meth:`Episode.fly_linear`
runs a whole episode of the linear hover controller in the C loop of
``simulators/_hover_loop.c``, which mirrors this code line for line (this
module is the reference it is tested against).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from polsearch.simulators._hover_loop import Stepper
from polsearch.simulators._hover_loop import fly as fly_in_c
from polsearch.simulators._jsbsim import FT, STICK_HIGH, STICK_LOW, STICKS, node

STATE = ("position/from-start-neu-n-ft", "position/from-start-neu-e-ft", "position/h-agl-ft",
         "velocities/u-fps", "velocities/v-fps", "velocities/w-fps",
         "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
         "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
         "propulsion/engine/rotor-rpm")
REWARD_TERMS = ("position", "velocity", "attitude", "control", "control_rate")
# Termination reasons; the C loop reports the index.
REASONS = ("", "non-finite state", "left the safety box", "attitude beyond limits", "too low",
           "rotor rpm out of range")


def ned_to_body(phi: float, theta: float, psi: float) -> tuple[tuple[float, float, float], ...]:
    """Rows of the NED-to-body rotation matrix for Euler angles (rad, z-y-x order)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    return ((ct * cp, ct * sp, -st),
            (sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct),
            (cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct))


@dataclass(frozen=True)
class Limits:
    """Termination limits: safety box (m), roll/pitch (rad), lowest height (m), rotor rpm."""

    position_m: float
    attitude_rad: float
    min_height_m: float
    rpm_low: float
    rpm_high: float


def episode_figures(steps: int, saturated: int, sum_e2: float, sum_yaw2: float, totals, reason: str = ""):
    """An episode's figures: RMS position error (m), RMS yaw error (deg), saturated fraction, crash, cost totals."""
    n = max(steps, 1)
    figures = {
        "rms_position_m": math.sqrt(sum_e2 / n),
        "rms_yaw_deg": math.degrees(math.sqrt(sum_yaw2 / n)),
        "saturated_fraction": saturated / n,
        "crashed": bool(reason),
        "termination": reason,
    }
    figures.update({"total_cost_" + name: t for name, t in zip(REWARD_TERMS, totals)})
    return figures


class Episode:
    """One episode on a prepared JSBSim instance: ``tick(a0..a3) -> (obs values, cost, reason)``.

    ``cost`` is the step's capped cost (already times ``dt``), ``reason`` the
    termination reason or ``""``. ``observe()`` gives the current observation
    without stepping; ``metrics(reason)`` the episode figures so far.
    """

    def __init__(self, fdm, *, trim, target_ned_m, dt: float, weights, cost_cap: float,
                 limits: Limits, actuator_delay: int, noise: np.ndarray | None):
        noise_array, noise = noise, (None if noise is None else noise.tolist())
        reads = [node(fdm, name).get_double_value for name in STATE]
        writes = [node(fdm, name).set_double_value for name in STICKS]
        run = fdm.run
        (t00, t01, t02), (t10, t11, t12), (t20, t21, t22) = ned_to_body(trim.phi, trim.theta, trim.psi)
        psi_trim = trim.psi
        tn, te, td = target_ned_m
        wp, wv, wa, wu, wr = (w * dt for w in weights)
        wr /= dt * dt
        cap = cost_cap * dt
        max_e2 = limits.position_m ** 2
        att_lim, h_min = limits.attitude_rad, limits.min_height_m / FT
        rpm_low, rpm_high = limits.rpm_low, limits.rpm_high
        w0, w1, w2, w3 = writes
        k0, k1, k2, k3 = trim.controls
        l0, l1, l2, l3 = STICK_LOW
        h0, h1, h2, h3 = STICK_HIGH
        pending = [(0.0, 0.0, 0.0, 0.0)] * actuator_delay
        pi, two_pi, sqrt, acos, sin, cos, isfinite = (math.pi, 2.0 * math.pi, math.sqrt, math.acos,
                                                       math.sin, math.cos, math.isfinite)
        steps = saturated = 0
        sum_e2 = sum_yaw2 = 0.0
        i0 = i1 = i2 = 0.0                   # integral of the observed NED position error (m s)
        p0 = p1 = p2 = p3 = 0.0              # previous applied offsets
        totals = [0.0] * len(REWARD_TERMS)
        terms = (0.0,) * len(REWARD_TERMS)

        def measure(step: int):
            """(values, observed NED error x3, true e2, n2, v2, rpm, h_ft, phi, theta, yaw error)."""
            north, east, h = reads[0](), reads[1](), reads[2]()
            u, v, w = reads[3]() * FT, reads[4]() * FT, reads[5]() * FT
            p, q, r = reads[6](), reads[7](), reads[8]()
            phi, theta, psi = reads[9](), reads[10](), reads[11]()
            sf, cf, st, ct, sp, cp = sin(phi), cos(phi), sin(theta), cos(theta), sin(psi), cos(psi)
            r00, r01, r02 = ct * cp, ct * sp, -st
            r10, r11, r12 = sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct
            r20, r21, r22 = cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct
            # M = C_body C_trim^T rotates trim-frame coordinates into the body frame;
            # its rotation vector takes the body onto the trim attitude.
            trace = (r00 * t00 + r01 * t01 + r02 * t02 + r10 * t10 + r11 * t11 + r12 * t12
                     + r20 * t20 + r21 * t21 + r22 * t22)
            cos_angle = 0.5 * (trace - 1.0)
            if cos_angle > 0.9999999:
                k = 0.5
            else:
                angle = acos(cos_angle if cos_angle > -1.0 else -1.0)
                k = 0.5 * angle / max(sin(angle), 1e-9)
            nx = k * ((r20 * t10 + r21 * t11 + r22 * t12) - (r10 * t20 + r11 * t21 + r12 * t22))
            ny = k * ((r00 * t20 + r01 * t21 + r02 * t22) - (r20 * t00 + r21 * t01 + r22 * t02))
            nz = k * ((r10 * t00 + r11 * t01 + r12 * t02) - (r00 * t10 + r01 * t11 + r02 * t12))
            en, ee, ed = north * FT - tn, east * FT - te, -h * FT - td
            e2 = en * en + ee * ee + ed * ed
            ex = r00 * en + r01 * ee + r02 * ed
            ey = r10 * en + r11 * ee + r12 * ed
            ez = r20 * en + r21 * ee + r22 * ed
            values = [ex, ey, ez, u, v, w, p, q, r, nx, ny, nz,
                      r00 * i0 + r01 * i1 + r02 * i2, r10 * i0 + r11 * i1 + r12 * i2,
                      r20 * i0 + r21 * i1 + r22 * i2]
            if noise is not None:
                values[:12] = [x + d for x, d in zip(values, noise[step])]
                ex, ey, ez = values[0], values[1], values[2]
                en = r00 * ex + r10 * ey + r20 * ez
                ee = r01 * ex + r11 * ey + r21 * ez
                ed = r02 * ex + r12 * ey + r22 * ez
            yaw = (psi - psi_trim + pi) % two_pi - pi
            return (values, en, ee, ed, e2, nx * nx + ny * ny + nz * nz, u * u + v * v + w * w,
                    reads[12](), h, phi, theta, yaw)

        def observe():
            """The observation values at the current state (no step)."""
            return measure(steps)[0]

        def tick(a0: float, a1: float, a2: float, a3: float):
            """Apply stick offsets for one step: (observation values, capped cost, reason).

            Out-of-range commands are clipped to the stick range and NaN ones
            hold the trim stick; either counts the step as saturated.
            """
            nonlocal steps, saturated, sum_e2, sum_yaw2, i0, i1, i2, p0, p1, p2, p3, terms
            if pending:
                pending.append((a0, a1, a2, a3))
                a0, a1, a2, a3 = pending.pop(0)
            c0, c1, c2, c3 = k0 + a0, k1 + a1, k2 + a2, k3 + a3
            if not (l0 <= c0 <= h0 and l1 <= c1 <= h1 and l2 <= c2 <= h2 and l3 <= c3 <= h3):
                saturated += 1
                c0 = c0 if l0 <= c0 <= h0 else (l0 if c0 < l0 else (h0 if c0 > h0 else k0))
                c1 = c1 if l1 <= c1 <= h1 else (l1 if c1 < l1 else (h1 if c1 > h1 else k1))
                c2 = c2 if l2 <= c2 <= h2 else (l2 if c2 < l2 else (h2 if c2 > h2 else k2))
                c3 = c3 if l3 <= c3 <= h3 else (l3 if c3 < l3 else (h3 if c3 > h3 else k3))
            w0(c0)
            w1(c1)
            w2(c2)
            w3(c3)
            run()
            steps += 1
            values, en, ee, ed, e2, n2, v2, rpm, h, phi, theta, yaw = measure(steps)
            i0 += en * dt
            i1 += ee * dt
            i2 += ed * dt
            u0, u1, u2, u3 = c0 - k0, c1 - k1, c2 - k2, c3 - k3
            terms = (wp * e2, wv * v2, wa * n2, wu * (u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3),
                     wr * ((u0 - p0) ** 2 + (u1 - p1) ** 2 + (u2 - p2) ** 2 + (u3 - p3) ** 2))
            p0, p1, p2, p3 = u0, u1, u2, u3
            cost = terms[0] + terms[1] + terms[2] + terms[3] + terms[4]
            if not (isfinite(cost) and isfinite(rpm) and isfinite(h)):
                return values, cap, REASONS[1]
            sum_e2 += e2
            sum_yaw2 += yaw * yaw
            totals[0] += terms[0]
            totals[1] += terms[1]
            totals[2] += terms[2]
            totals[3] += terms[3]
            totals[4] += terms[4]
            if e2 > max_e2:
                return values, cap, REASONS[2]
            if phi > att_lim or phi < -att_lim or theta > att_lim or theta < -att_lim:
                return values, cap, REASONS[3]
            if h < h_min:
                return values, cap, REASONS[4]
            if rpm < rpm_low or rpm > rpm_high:
                return values, cap, REASONS[5]
            return values, (cost if cost < cap else cap), ""

        def last_terms():
            """The last step's reward terms (each times its weight and dt)."""
            return terms

        def step_count():
            """Steps taken so far."""
            return steps

        def metrics(reason: str = ""):
            """RMS position error (m), RMS yaw error (deg), saturated fraction, crash, totals."""
            return episode_figures(steps, saturated, sum_e2, sum_yaw2, totals, reason)

        config = (t00, t01, t02, t10, t11, t12, t20, t21, t22, psi_trim, k0, k1, k2, k3, *STICK_LOW,
                  *STICK_HIGH, tn, te, td, wp, wv, wa, wu, wr, cap, dt, FT, max_e2, att_lim, h_min,
                  rpm_low, rpm_high)

        def fly_linear(controller, max_steps: int):
            """The whole episode of ``controller`` (a LinearHoverController) in the C loop: (total, steps, reason).

            ``total`` is the sum of minus each step's cost as :meth:`HoverEnv.rollout`
            adds it, without the crash penalty; :meth:`metrics` then reports the episode.
            """
            nonlocal steps, saturated, sum_e2, sum_yaw2, totals
            if steps:
                raise RuntimeError("fly_linear runs a whole episode from its start")
            total, steps, reason, saturated, sum_e2, sum_yaw2, sums = fly_in_c(
                run, tuple(reads), tuple(writes),
                (*config, controller.position_limit_m, controller.integral_limit_ms, controller.action_limit,
                 actuator_delay),
                noise_array, controller.theta.tolist(), controller.integral, max_steps)
            totals = list(sums)
            return total, steps, REASONS[reason]

        def stepper(max_steps: int, obs_out: np.ndarray, info_keys: tuple[str, ...]) -> Stepper:
            """The episode one step at a time in C (``simulators/_hover_loop.c``): ``tick`` as :attr:`tick`,
            writing the observation into ``obs_out`` (15 float64) and returning the cost terms as a dict."""
            if steps:
                raise RuntimeError("a stepper runs the episode from its start")
            return Stepper(run, tuple(reads), tuple(writes), (*config, 0.0, 0.0, 0.0, actuator_delay),
                           noise_array, max_steps, obs_out, info_keys)

        self.tick, self.observe, self.metrics, self.stepper = tick, observe, metrics, stepper
        self.last_terms, self.steps, self.fly_linear = last_terms, step_count, fly_linear
