"""The closed loop's fast path (the plant and the delay compensation evaluated in place, the per-step checks on
Python floats) against the loop written plainly: the same states and inputs, bit for bit."""

import itertools
import shutil

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, RobotParams, simulate, trajectory
from mecanum_mpc._util import all_finite, all_within
from mecanum_mpc.control.base import ControlOutput, DelayCompensation
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP
from mecanum_mpc.control.pi import CascadedPI
from mecanum_mpc.sim import force_pulse

SUBSTEPS = 10
PREDICTION_SUBSTEPS = 2


class _PlainCompensation:
    """The delay compensation written plainly: the prediction one RK4 call through Python per command in flight."""

    def __init__(self, controller, delay_steps: int, substeps: int) -> None:
        self.inner, self.dt, self.model = controller, controller.dt, controller.model
        self.k = delay_steps
        self._F = controller.model.discretize(controller.dt, steps=substeps)
        self._flight: list[np.ndarray] = []

    def reset(self, x0):
        self.inner.reset(x0)
        self._flight = [np.zeros(4) for _ in range(self.k)]

    def step(self, t, x, reference):
        ahead = np.asarray(x, dtype=float)
        for u in self._flight:
            ahead = np.asarray(self._F(ahead, u)).ravel()
        out = self.inner.step(t + self.k * self.dt, ahead, reference)
        self._flight = self._flight[1:] + [np.array(out.u, dtype=float)]
        return ControlOutput(out.u, out.info)


def _plain_loop(controller, reference, x0, duration, plant, noise, seed, delay_steps, disturbance):
    """The closed loop of :func:`simulate` written plainly (the plant's RK4 called through Python each period),
    recording every control step: the states (m + 1, 6) and the commanded torques (m, 4)."""
    F = plant.discretize(controller.dt, steps=SUBSTEPS, disturbance=True)
    rng = np.random.default_rng(seed)
    m = int(round(duration / controller.dt))
    controller.reset(x0)
    x = np.array(x0, dtype=float)
    xs, us, flight = [x], [], [np.zeros(4)] * delay_steps
    for j in range(m):
        t = float(j * controller.dt)
        seen = x + noise * rng.standard_normal(6) if noise.any() else x.copy()
        u = np.array(controller.step(t, seen, reference).u, dtype=float)
        us.append(u)
        flight.append(u)
        applied = flight.pop(0)
        x = np.asarray(F(x, applied, np.asarray(disturbance(t), dtype=float))).ravel()
        xs.append(x)
    return np.array(xs), np.array(us)


def _both(make, wrap, plant, *, duration=2.0, noise=0.0, delay_steps=0, pulse=None):
    reference = trajectory.lemniscate()
    x0 = reference.sample(0.0).state + np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
    noise = np.broadcast_to(np.asarray(noise, dtype=float), (6,))
    pulse = pulse or force_pulse(0.5, 0.5, (6.0, -4.0, 0.3))
    fast_ctrl = make()
    fast = simulate(wrap(fast_ctrl, True), reference, x0, duration=duration, dt=fast_ctrl.dt, plant=plant,
                    substeps=SUBSTEPS, noise_std=noise, seed=3, delay=delay_steps * fast_ctrl.dt, disturbance=pulse,
                    keep_predictions=False)
    plain_ctrl = make()
    xs, us = _plain_loop(wrap(plain_ctrl, False), reference, x0, duration, plant, noise, 3, delay_steps, pulse)
    return fast, xs, us


@pytest.mark.parametrize("case", ["noise_pulse", "delay_compensated_mismatch"])
def test_pi_loop_is_the_plain_loop_bit_for_bit(case):
    model = MecanumModel()
    if case == "noise_pulse":
        plant, noise, k = model, (0.005, 0.005, 0.005, 0.02, 0.02, 0.05), 0
    else:  # a heavier rigid-body plant, the commands 10 periods late and compensated
        p = RobotParams()
        plant, noise, k = MecanumModel(p.replace(mass=1.3 * p.mass), "rigid_body"), 0.0, 10

    def wrap(c, fast):
        if not k:
            return c
        if fast:
            return DelayCompensation(c, k * c.dt, substeps=PREDICTION_SUBSTEPS)
        return _PlainCompensation(c, k, PREDICTION_SUBSTEPS)

    fast, xs, us = _both(lambda: CascadedPI(model), wrap, plant, noise=noise, delay_steps=k)
    assert np.array_equal(fast.x, xs)
    assert np.array_equal(fast.u, us)


def test_mpc_loop_with_delay_compensation_is_the_plain_loop_bit_for_bit():
    model = MecanumModel()
    ocp = TrackingOCP(model, horizon=8, dt=0.05)

    def wrap(c, fast):
        if fast:
            return DelayCompensation(c, 2 * c.dt, substeps=PREDICTION_SUBSTEPS)
        return _PlainCompensation(c, 2, PREDICTION_SUBSTEPS)

    fast, xs, us = _both(lambda: NMPC(ocp, solver="rti"), wrap, model, delay_steps=2)
    assert np.array_equal(fast.x, xs)
    assert np.array_equal(fast.u, us)
    assert fast.failures == 0


def test_float_checks_are_numpys_reductions():
    values = [0.0, 0.3, -0.3, 0.5, -0.5, 0.7, -0.7, np.nan, np.inf, -np.inf]
    for entries in itertools.product(values, repeat=4):
        a = np.array(entries)
        with np.errstate(invalid="ignore"):
            assert all_within(a, 0.5) == bool(a.max() <= 0.5 and a.min() >= -0.5), entries
        assert all_finite(a) == bool(np.isfinite(a).all()), entries


@pytest.mark.parametrize("variant", ["seed", "rigid_body"])
def test_compiled_plant_is_the_plain_loop_bit_for_bit(variant):
    # the plant's RK4 compiled to C against casadi's virtual machine called through Python each period
    model = MecanumModel()
    p = RobotParams()
    plant = MecanumModel(p.replace(mass=1.3 * p.mass, inertia=0.8 * p.inertia), variant)
    reference = trajectory.lemniscate()
    x0 = reference.sample(0.0).state + np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
    noise = np.array([0.005, 0.005, 0.005, 0.02, 0.02, 0.05])
    pulse = force_pulse(0.5, 0.5, (6.0, -4.0, 0.3))
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("the compiled plant needs a C compiler (cc or gcc)")
    fast = simulate(CascadedPI(model), reference, x0, duration=2.0, dt=0.005, plant=plant, substeps=SUBSTEPS,
                    noise_std=noise, seed=3, disturbance=pulse, keep_predictions=False, compiled_plant=True)
    xs, us = _plain_loop(CascadedPI(model), reference, x0, 2.0, plant, noise, 3, 0, pulse)
    assert np.array_equal(fast.x, xs)
    assert np.array_equal(fast.u, us)
    with pytest.raises(ValueError, match="compiled_plant='yes' must be a bool"):
        simulate(CascadedPI(model), reference, x0, duration=0.1, compiled_plant="yes")
