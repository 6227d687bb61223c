"""Closed-loop tuning of the PI baseline: it improves a detuned start (the cost it reports is what a fresh run
of the returned gains gives) and refuses to tune on the evaluation trajectory."""

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, metrics, simulate, trajectory
from mecanum_mpc.control.pi import CascadedPI, default_gains
from mecanum_mpc.tuning import tune_pi

DT = 0.005


@pytest.fixture(scope="module")
def model():
    return MecanumModel()


def test_tune_pi_improves_a_detuned_start(model):
    g = default_gains(model, DT)
    detuned = g.replace(position_kp=1.5, heading_kp=1.5, wheel_kp=tuple(0.3 * np.array(g.wheel_kp)))
    training = trajectory.circle(radius=0.8, period=8.0)  # not the lemniscate the baseline is evaluated on
    result = tune_pi(model, training, start=detuned, duration=2.0, max_evaluations=16)
    assert result.evaluations <= 17 and result.training == "circle"
    assert result.cost < 0.8 * result.initial_cost
    # the cost is what a fresh run of the returned gains gives
    x0 = np.concatenate([training.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)])
    res = simulate(CascadedPI(model, gains=result.gains), training, x0, 2.0, keep_predictions=False)
    cost = metrics.position_rmse(res) + 0.2 * metrics.heading_rmse(res)
    assert cost == pytest.approx(result.cost, rel=1e-9)
    assert all(1 / 20 <= f <= 20 for f in result.factors.values())


def test_tune_pi_refuses_the_evaluation_trajectory(model):
    with pytest.raises(ValueError, match="evaluation trajectory"):
        tune_pi(model, trajectory.lemniscate(), max_evaluations=1)
    circle = trajectory.circle()
    with pytest.raises(ValueError, match="evaluation trajectory"):
        tune_pi(model, circle, evaluation=[trajectory.circle()], max_evaluations=1)
    with pytest.raises(ValueError, match="tune entry"):
        tune_pi(model, circle, tune=("tracking_gain",), max_evaluations=1)
