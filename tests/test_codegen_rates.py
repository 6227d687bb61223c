"""The generated solver at high rates and long horizons: parity with the Python rti backend at N = 100 and 200, the
bound on the rows of the "daqp" route's least-distance problem (exact while the active rows fit, a safe fallback
when they do not) and the memory that bound saves.

Oracles: the Python rti backend with OSQP polished to 1e-10 (an exact solution of the same QP: DAQP through
casadi is dense and too slow at these sizes) or with DAQP (N = 20), and the unbounded build's own memory.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, codegen, simulate, trajectory
from mecanum_mpc.codegen.generate import ldp_rows
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="needs a C compiler")

X0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
POLISHED = {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True, "max_iter": 100000}


def _build(tmp_path_factory: pytest.TempPathFactory, ocp: TrackingOCP, **kw: Any) -> Any:
    out = tmp_path_factory.mktemp("rates") / "solver"
    codegen.generate(ocp, out, **kw)
    codegen.build(out)
    return codegen.load(out)


@pytest.fixture(scope="module")
def n100(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The default solver generated at N = 100, dt = 0.01 s, built once for the tests that use it as it is."""
    return _build(tmp_path_factory, TrackingOCP(MecanumModel(), horizon=100, dt=0.01))


@pytest.mark.parametrize(
    "horizon, dt, duration",
    [(100, 0.01, 0.5), pytest.param(200, 0.005, 0.2, marks=pytest.mark.slow)],
    ids=["N100-100Hz", "N200-200Hz"],
)
def test_long_horizons_at_high_rates_match_python(tmp_path_factory: pytest.TempPathFactory, n100: Any, horizon: int,
                                                  dt: float, duration: float) -> None:
    ocp = TrackingOCP(MecanumModel(), horizon=horizon, dt=dt)
    compiled = n100 if horizon == 100 else _build(tmp_path_factory, ocp)
    assert compiled.dt == dt and compiled.horizon == horizon
    ref = trajectory.lemniscate()
    # the start-up transient: a third to a half of the rows active, the hardest steps of the run
    rc = simulate(compiled, ref, X0, duration=duration, dt=dt)
    rp = simulate(NMPC(ocp, "rti", osqp_settings=POLISHED), ref, X0, duration=duration, dt=dt)
    assert rc.failures == 0 and rp.failures == 0
    # measured: 1.4e-9 N m at N = 100, 1.0e-9 at N = 200 (the polished OSQP's accuracy)
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-8)


def test_default_ldp_bound() -> None:
    assert ldp_rows(20) == (160, 80)  # every row: the reference problem's solver is unchanged
    assert ldp_rows(100) == (800, 200)
    assert ldp_rows(200) == (1600, 400)


def test_a_start_above_the_wheel_speed_limit_at_a_long_horizon(n100: Any) -> None:
    # 2.4 m/s: 48 rad/s on every wheel against a limit of 40; at N = 100 the LDP needs more than half of the rows
    # and slacks (with half of the candidate rows every step failed, qp_rows_exhausted); the default bound holds
    compiled = n100
    assert (compiled.horizon, compiled.dt) == (100, 0.01)
    x0 = np.array([1.0, 0.0, 0.0, 2.4, 0.0, 0.0])
    res = simulate(compiled, trajectory.lemniscate(), x0, duration=0.3, dt=0.01)
    assert np.max(np.abs(res.wheel_speeds[0])) > 45.0
    assert res.failures == 0
    assert np.max(np.abs(res.wheel_speeds[-1])) <= 40.0 + 1e-6  # braked to the limit


@pytest.fixture(scope="module")
def reference_ocp() -> TrackingOCP:
    return TrackingOCP(MecanumModel())


@pytest.mark.parametrize("rows, soft, x0", [(45, 80, X0), (160, 8, np.array([1.0, 0.0, 0.0, 2.4, 0.0, 0.0]))],
                         ids=["few-rows", "few-slacked-rows-fast-start"])
def test_a_tight_bound_drops_inactive_rows_and_stays_exact(tmp_path_factory: pytest.TempPathFactory,
                                                           reference_ocp: TrackingOCP, rows: int, soft: int,
                                                           x0: np.ndarray) -> None:
    # the start-up transient needs 79 candidate rows, 43 of them active (N = 20); a start at 2.4 m/s, 48 rad/s on
    # every wheel against a limit of 40, needs slacks
    compiled = _build(tmp_path_factory, reference_ocp,
                      qp_options={"daqp_max_rows": rows, "daqp_max_soft_rows": soft})
    ref = trajectory.lemniscate()
    rc = simulate(compiled, ref, x0, duration=4.0)
    rp = simulate(NMPC(reference_ocp, "rti", qp_solver="daqp"), ref, x0, duration=4.0)
    assert rc.failures == 0
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured 1e-13, 7e-11 with slacks


def test_a_bound_below_the_active_rows_fails_safely(tmp_path_factory: pytest.TempPathFactory,
                                                    reference_ocp: TrackingOCP) -> None:
    compiled = _build(tmp_path_factory, reference_ocp, qp_options={"daqp_max_rows": 30})
    res = simulate(compiled, trajectory.lemniscate(), X0, duration=1.0)
    statuses = {info.status for info in res.info}
    assert statuses == {"qp_rows_exhausted"}
    assert res.failures == len(res.info)
    assert all(info.fallback for info in res.info)
    assert np.all(np.isfinite(res.u)) and np.max(np.abs(res.u)) <= 0.5


def test_the_bound_saves_memory_at_long_horizons(tmp_path_factory: pytest.TempPathFactory, n100: Any) -> None:
    ocp = TrackingOCP(MecanumModel(), horizon=100, dt=0.01)
    bounded = n100.memory_bytes  # the default bound
    every_row = _build(tmp_path_factory, ocp, qp_options={"daqp_max_soft_rows": 400})
    half_rows = _build(tmp_path_factory, ocp, qp_options={"daqp_max_rows": 400, "daqp_max_soft_rows": 100})
    # measured: 15.5 MiB by default, 24.8 MiB with every wheel row slacked, 7.1 MiB with half the rows
    assert bounded * 1.4 <= every_row.memory_bytes
    assert half_rows.memory_bytes * 2 <= bounded


def test_bad_ldp_bounds_are_refused(tmp_path: Path, reference_ocp: TrackingOCP) -> None:
    with pytest.raises(ValueError, match="daqp_max_rows"):
        codegen.generate(reference_ocp, tmp_path / "s", qp_options={"daqp_max_rows": 0})
    assert not (tmp_path / "s").exists()


def test_a_case_must_state_the_generated_solvers_period_horizon_and_observer(
        tmp_path_factory: pytest.TempPathFactory, reference_ocp: TrackingOCP) -> None:
    from mecanum_mpc.sweep import Case, build_controller

    out = tmp_path_factory.mktemp("case") / "solver"
    codegen.generate(reference_ocp, out, disturbance_observer=0.5)
    codegen.build(out)
    solver = f"codegen:{out}"
    assert build_controller(Case(solver=solver, disturbance_observer=0.5)).dt == 0.05
    for wrong in ({"mpc_dt": 0.01}, {"horizon": 50}, {"disturbance_observer": None}):
        fields = {"disturbance_observer": 0.5, **wrong}
        with pytest.raises(ValueError, match=r"generated for horizon=20, dt=0.05 s, disturbance_observer=0.5"):
            build_controller(Case(solver=solver, **fields))


def test_the_fast_generated_mpc_settles_lower_than_the_pi(tmp_path_factory: pytest.TempPathFactory) -> None:
    # 100 Hz, N = 50, the input reference: what the 20 Hz zero-order hold leaves (2.6e-7 m) shrinks below the
    # 200 Hz PI's settled error (measured: 1.1e-8 m against 3.3e-8 m)
    from mecanum_mpc import CascadedPI, metrics

    model = MecanumModel()
    compiled = _build(tmp_path_factory, TrackingOCP(model, horizon=50, dt=0.01))
    ref = trajectory.lemniscate()
    fast = simulate(compiled, ref, X0, duration=20.0)
    pi = simulate(CascadedPI(model), ref, X0, duration=20.0)
    assert fast.failures == 0
    assert metrics.position_rmse(fast, 5.0) < metrics.position_rmse(pi, 5.0)
