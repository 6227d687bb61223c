"""metrics.summarize against values computed by hand on a small synthetic result."""

import math

import numpy as np
import pytest

from mecanum_mpc import metrics
from mecanum_mpc.control.base import StepInfo
from mecanum_mpc.sim import SimResult, StepRecord


def _result():
    # 3 recorded samples at t = 0, 5, 10 s; control every 5 s (2 steps)
    t = np.array([0.0, 5.0, 10.0])
    x = np.zeros((3, 6))
    x[:, 0] = [3.0, 0.0, 1.0]
    x[:, 1] = [4.0, 0.0, 0.0]
    x[:, 2] = [3.0, 0.1, -3.0]
    ref = np.zeros((3, 6))
    ref[:, 2] = [-3.0, 0.0, 3.0]  # heading errors wrap: 6 -> 6 - 2 pi, 0.1, -6 -> 2 pi - 6
    record = StepRecord(2)
    record.record(0, StepInfo(True, "ok", 3, 0.002))
    record.record(1, StepInfo(False, "failed", 7, 0.004, fallback=True))
    return SimResult(
        t=t,
        x=x,
        reference=ref,
        wheel_speeds=np.array([[0.0, 10.0, -42.0, 0.0], [1, 2, 3, 4], [0, 0, 0, 0]], dtype=float),
        t_u=np.array([0.0, 5.0]),
        u=np.array([[0.5, -0.1, 0.0, 0.0], [0.2, 0.2, -0.3, 0.1]]),
        u_applied=np.array([[0.5, -0.1, 0.0, 0.0], [0.2, 0.2, -0.3, 0.1]]),
        wheel_speeds_u=np.array([[0.0, 10.0, -42.0, 0.0], [1, 2, 3, 4]], dtype=float),
        info=record,
        failures=1,
        fallbacks=1,
        clamps=0,
        dt=5.0,
        control_dt=5.0,
        torque_max=0.5,
        wheel_speed_max=40.0,
        controller="test",
        trajectory="synthetic",
        plant_variant="seed",
    )


def test_summarize_by_hand():
    s = metrics.summarize(_result())
    assert set(metrics.FIELDS) <= set(s)
    # position errors 5, 0, 1
    assert s["rmse_position"] == pytest.approx(math.sqrt((25 + 0 + 1) / 3))
    assert s["max_position_error"] == pytest.approx(5.0)
    assert s["rmse_position_settled"] == pytest.approx(math.sqrt((0 + 1) / 2))
    e = [6 - 2 * math.pi, 0.1, 2 * math.pi - 6]
    assert s["rmse_heading"] == pytest.approx(math.sqrt(sum(v * v for v in e) / 3))
    assert s["max_abs_torque"] == pytest.approx(0.5)
    assert s["max_abs_wheel_speed"] == pytest.approx(42.0)
    assert s["wheel_speed_violation"] == pytest.approx(2.0)
    assert s["saturation_fraction"] == pytest.approx(0.5)
    assert s["effort"] == pytest.approx(5.0 * (0.25 + 0.01 + 0.04 + 0.04 + 0.09 + 0.01))
    assert s["energy"] == pytest.approx(5.0 * (0.5 * 0 + 0.1 * 10 + 0.2 * 1 + 0.2 * 2 + 0.3 * 3 + 0.1 * 4))
    assert s["solve_time_ms"]["median"] == pytest.approx(3.0)
    assert s["solve_time_ms"]["max"] == pytest.approx(4.0)
    assert s["failures"] == 1 and s["fallbacks"] == 1 and s["steps"] == 2


def test_metric_without_samples_is_none():
    r = _result()
    r.t = np.array([0.0, 1.0, 2.0])  # nothing at t >= 5 s
    s = metrics.summarize(r)
    assert s["rmse_position_settled"] is None and s["rmse_heading_settled"] is None
    assert s["rmse_position"] is not None


def test_wrap_angle_range():
    a = np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi + 1e-9, 0.0, 7.0])
    w = metrics.wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert w[0] == pytest.approx(np.pi)
