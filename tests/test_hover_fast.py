"""The hover episode's C loop (``HoverEnv.fly``) against the Python loop it mirrors (``HoverEnv.rollout``).

Short episodes keep this in seconds; the scenarios cover every option the C
loop takes (turbulence levels, sensor noise, actuator delay, integral gains,
saturated sticks) and crashes, where the loop must stop on the same step for
the same reason.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from polsearch.policies.hover import LinearHoverController
from polsearch.simulators._hover_loop import fly as fly_in_c
from polsearch.simulators.helicopter import HoverEnv
from polsearch.simulators.hover_objective import HelicopterHover

SCENARIOS = [
    ({"duration_s": 3.0}, False, 1.0),
    ({"duration_s": 3.0, "turbulence": "severe", "wind_mps": 8.0}, False, 1.0),
    ({"duration_s": 3.0, "turbulence": "none", "wind_dir_deg": 45.0}, True, 1.0),
    ({"duration_s": 3.0, "sensor_noise": 2.0, "actuator_delay": 3}, True, 1.0),
    ({"duration_s": 3.0, "initial_noise": 20.0}, False, 4.0),       # saturated sticks
    ({"duration_s": 5.0, "turbulence": "moderate"}, False, -1.0),    # unstable gains: a crash
]


def _relative(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


@pytest.mark.parametrize("params,integral,scale", SCENARIOS)
def test_fly_equals_the_python_rollout(params, integral, scale):
    env = HoverEnv(**params)
    controller = LinearHoverController(LinearHoverController.default_gains(integral) * scale, integral=integral)
    for seed in (0, 1):
        expected_total, expected_steps, expected = env.rollout(controller.act_values, seed)
        total, steps, metrics = env.fly(controller, seed)
        assert steps == expected_steps
        assert metrics["termination"] == expected["termination"]
        assert _relative(total, expected_total) <= 1e-9, (total, expected_total)
        assert metrics.keys() == expected.keys()
        for name, value in expected.items():
            if isinstance(value, float):
                assert _relative(metrics[name], value) <= 1e-9 or metrics[name] == value == 0.0, name
            else:
                assert metrics[name] == value, name


def test_the_scenarios_include_saturation_and_a_crash():
    """The cases above exercise the clipping and termination branches, not only calm flight."""
    saturated = HoverEnv(**SCENARIOS[4][0]).fly(LinearHoverController(LinearHoverController.default_gains() * 4.0), 0)
    assert saturated[2]["saturated_fraction"] > 0
    crashed = HoverEnv(**SCENARIOS[5][0]).fly(LinearHoverController(-LinearHoverController.default_gains()), 0)
    assert crashed[2]["crashed"] and crashed[2]["termination"]
    assert crashed[1] < round(5.0 * 120)


def test_the_hover_objective_flies_the_c_loop_with_the_rollouts_result():
    objective = HelicopterHover(duration_s=2.0)
    gains = objective.x0 * 1.1
    result = objective.evaluate(gains, 3)
    total, steps, metrics = objective.env().rollout(LinearHoverController(gains).act_values, 3)
    assert result.steps == steps
    assert _relative(result.value, total) <= 1e-9
    assert result.metrics["rms_position_m"] == pytest.approx(metrics["rms_position_m"], rel=1e-9)


def test_fly_rejects_malformed_arguments_with_a_clear_error():
    env = HoverEnv(duration_s=1.0)
    env.reset(seed=0)
    fdm = env.fdm
    getters = tuple(lambda: 0.0 for _ in range(13))
    setters = tuple(lambda x: None for _ in range(4))
    with pytest.raises(ValueError, match="config must hold 42 numbers"):
        fly_in_c(fdm.run, getters, setters, (0.0,) * 5, None, (0.0,) * 12, False, 10)
    with pytest.raises(ValueError, match="getters must be a tuple of 13"):
        fly_in_c(fdm.run, getters[:3], setters, (0.0,) * 42, None, (0.0,) * 12, False, 10)
    with pytest.raises(ValueError, match="gains must hold 12 numbers"):
        fly_in_c(fdm.run, getters, setters, (0.0,) * 42, None, (0.0,) * 15, False, 10)
    with pytest.raises(ValueError, match="noise must be float64 of shape"):
        fly_in_c(fdm.run, getters, setters, (0.0,) * 42, np.zeros((3, 12)), (0.0,) * 12, False, 10)


def test_an_exception_inside_the_loop_propagates():
    """A failing binding call stops the C loop with the Python exception, not a crash or a wrong result."""
    env = HoverEnv(duration_s=1.0)
    env.reset(seed=0)

    def broken() -> float:
        raise RuntimeError("sensor failed")

    getters = (broken,) * 13
    setters = tuple(lambda x: None for _ in range(4))
    with pytest.raises(RuntimeError, match="sensor failed"):
        fly_in_c(env.fdm.run, getters, setters, (0.0,) * 41 + (0.0,), None, (0.0,) * 12, False, 10)
    assert math.isfinite(env.fly(LinearHoverController(LinearHoverController.default_gains()), 0)[0])


def _python_step(env: HoverEnv, action) -> tuple:
    """``HoverEnv.step`` computed with the Python reference ``Episode.tick`` instead of the C stepper."""
    episode = env._episode
    values, cost, reason = episode.tick(*[float(a) for a in action])
    steps = episode.steps()
    terminated, truncated = bool(reason), not reason and steps >= env.max_steps
    reward = -cost - (env._crash_penalty(steps) if terminated else 0.0)
    info = {"cost_" + name: t for name, t in zip(("position", "velocity", "attitude", "control", "control_rate"),
                                                 episode.last_terms())}
    if terminated or truncated:
        info.update(episode.metrics(reason))
    return [x if math.isfinite(x) else 0.0 for x in values], reward, terminated, truncated, info


@pytest.mark.parametrize("params,integral,scale", SCENARIOS)
def test_step_in_c_equals_the_python_tick_step_for_step(params, integral, scale):
    """HoverEnv.step (the C Stepper) against the Python reference, with noisy, saturating and NaN actions."""
    controller = LinearHoverController(LinearHoverController.default_gains(integral) * scale, integral=integral)
    rng = np.random.default_rng(4)
    fast, reference = HoverEnv(**params), HoverEnv(**params)
    obs, _ = fast.reset(seed=2)
    expected_obs, _ = reference.reset(seed=2)
    np.testing.assert_array_equal(obs, expected_obs)
    for step in range(fast.max_steps):
        action = np.asarray(controller.act_values(obs.tolist())) + 0.05 * rng.standard_normal(4)
        if step == 7:
            action[1] = math.nan  # holds the trim stick, counted as saturated
        obs, reward, terminated, truncated, info = fast.step(action)
        want = _python_step(reference, action)
        np.testing.assert_allclose(obs, want[0], rtol=1e-9, atol=1e-12)
        assert _relative(reward, want[1]) <= 1e-9 and (terminated, truncated) == want[2:4]
        assert info.keys() == want[4].keys()
        for name, value in want[4].items():
            if isinstance(value, float):
                assert _relative(info[name], value) <= 1e-9 or info[name] == value == 0.0, name
            else:
                assert info[name] == value, name
        if terminated or truncated:
            break
    assert terminated or step == fast.max_steps - 1


def test_a_stepper_refuses_a_step_past_its_episode():
    env = HoverEnv(duration_s=0.05)
    env.reset(seed=0)
    for _ in range(env.max_steps):
        env._stepper.tick(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(RuntimeError, match="max_steps"):
        env._stepper.tick(0.0, 0.0, 0.0, 0.0)
