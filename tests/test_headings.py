"""Headings that wrap, on every backend: a reference spinning through turns, measured headings that jump by whole
turns between steps. The oracle is the same closed loop with continuous headings: a heading is only defined up
to whole turns, so wrapping it must change nothing (not the inputs, not the solver's work)."""

import math

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, metrics, simulate, trajectory
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP, anchor_reference
from mecanum_mpc.trajectory import ReferenceSample

DT = 0.05
DURATION = 7.5  # one and a half turns: the wrapped heading jumps twice
# the real-time iteration iterated to convergence (tight OSQP), so that it solves the NLP like the others
BACKENDS = {
    "ipopt": {},
    "sqp": {},
    "fatrop": {},
    "rti": {"rti_iterations": 3, "osqp_settings": {"eps_abs": 1e-9, "eps_rel": 1e-9}},
}


class WrappedHeading:
    """A reference whose headings arrive wrapped into (-pi, pi] (as a tangent of atan2 would)."""

    def __init__(self, inner):
        self.inner = inner
        self.name = inner.name + "-wrapped"

    def sample(self, t):
        s = self.inner.sample(t)
        pose = s.pose.copy()
        pose[..., 2] = metrics.wrap_angle(pose[..., 2])
        return ReferenceSample(s.t, pose, s.velocity_global, s.velocity_body, s.acceleration_global)

    def window(self, t0, dt, n):
        return self.sample(t0 + dt * np.arange(n))


def wrapped(t, x):
    """The measured heading wrapped into (-pi, pi]: a jump of -2 pi at every turn."""
    x = x.copy()
    x[2] = metrics.wrap_angle(x[2])
    return x


def alternating(t, x):
    """The measured heading wrapped and moved by a whole turn on every other step: jumps of +-2 pi each step."""
    x = wrapped(t, x)
    x[2] += 2 * math.pi * (round(t / DT) % 2)
    return x


@pytest.fixture(scope="module")
def circle():
    # the tangent heading of a circle of period 5 s: theta = 2 pi t / 5, unwrapped
    return trajectory.circle(radius=1.0, period=5.0)


@pytest.fixture(scope="module")
def runs(circle):
    ocp = TrackingOCP(MecanumModel(), dt=DT)
    x0 = circle.sample(0.0).state
    out = {}
    for name, kwargs in BACKENDS.items():
        ctrl = NMPC(ocp, name, **kwargs)
        out[name, "continuous"] = simulate(ctrl, circle, x0, duration=DURATION)
        for label, measurement in (("wrapped", wrapped), ("alternating", alternating)):
            out[name, label] = simulate(ctrl, WrappedHeading(circle), x0, duration=DURATION, measurement=measurement)
    return out


def iterations(res):
    return np.array([info.iterations for info in res.info])


@pytest.mark.parametrize("measured", ["wrapped", "alternating"])
@pytest.mark.parametrize("solver", list(BACKENDS))
def test_wrapped_headings_change_nothing(runs, solver, measured):
    plain, turned = runs[solver, "continuous"], runs[solver, measured]
    assert plain.failures == 0 and turned.failures == 0
    # the same inputs (measured: below 1e-8 N m; before the NLP backends kept the guess 2 pi away, up to 2e-3)
    np.testing.assert_allclose(turned.u, plain.u, atol=1e-7)
    err = turned.x[:, 2] - plain.x[:, 2]
    np.testing.assert_allclose(err, 0.0, atol=1e-8)
    # no extra work where the heading jumps (before: 200 IPOPT iterations and a failure, 108 for fatrop); 5 is
    # OSQP's termination-check interval
    it_plain, it_turned = iterations(plain), iterations(turned)
    assert np.all(it_turned <= it_plain + 5)
    assert np.max(it_turned[1:]) <= max(3 * np.median(it_turned), 5)


@pytest.mark.parametrize("solver", [s for s in BACKENDS if s != "ipopt"])
def test_every_backend_gives_ipopts_closed_loop_through_the_turns(runs, circle, solver):
    # each solves the same NLP to its tolerance (measured: 4.5e-7 N m for sqp, 1e-8 fatrop, 9e-8 rti)
    reference = runs["ipopt", "alternating"]
    res = runs[solver, "alternating"]
    np.testing.assert_allclose(res.u, reference.u, atol=1e-6)
    truth = circle.sample(res.t).state
    assert truth[-1, 2] >= 1.5 * 2 * math.pi - 1e-9
    assert np.max(np.abs(res.x[:, 2] - truth[:, 2])) < 1e-3  # the plant's heading is continuous


def test_one_rti_step_per_sample_follows_the_turns_too(circle):
    # the default real-time iteration (one OSQP solve per sample): the same up to OSQP's tolerance
    ocp = TrackingOCP(MecanumModel(), dt=DT)
    x0 = circle.sample(0.0).state
    ctrl = NMPC(ocp, "rti")
    plain = simulate(ctrl, circle, x0, duration=DURATION)
    turned = simulate(ctrl, WrappedHeading(circle), x0, duration=DURATION, measurement=alternating)
    assert turned.failures == 0
    np.testing.assert_allclose(turned.u, plain.u, atol=1e-4)
    assert np.all(iterations(turned) <= 2 * iterations(plain) + 25)


def test_anchor_reference_unwraps_and_anchors():
    th = metrics.wrap_angle(np.linspace(3.0, 9.0, 13))
    window = np.zeros((13, 6))
    window[:, 2] = th
    out = anchor_reference(window, theta=3.0 + 4 * math.pi)
    np.testing.assert_allclose(out[:, 2], np.linspace(3.0, 9.0, 13) + 4 * math.pi, atol=1e-12)


@pytest.mark.parametrize("turned", [False, True], ids=["unwrapped", "wrapped-reference-and-measurement"])
def test_spinning_reference_is_tracked_without_a_turn_jump(circle, turned):
    # three full turns in 15 s on a circle with the tangent heading (theta = w t, unwrapped)
    reference = WrappedHeading(circle) if turned else circle
    x0 = circle.sample(0.0).state
    res = simulate(NMPC(TrackingOCP(MecanumModel()), "rti"), reference, x0, duration=15.0,
                   measurement=wrapped if turned else None)
    assert res.failures == 0
    truth = circle.sample(res.t).state
    assert truth[-1, 2] >= 3 * 2 * math.pi - 1e-9
    # the plant's heading is continuous: its raw difference to the unwrapped reference is the wrapped error
    err = res.x[:, 2] - truth[:, 2]
    assert np.max(np.abs(err)) < 0.05
    assert np.max(np.hypot(*(res.x[:, :2] - truth[:, :2]).T)) < 0.05
