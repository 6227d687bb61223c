"""The real-time structure: the non-uniform time grid (every backend and the generated C) and the step budget.

Oracles: the Python "rti" backend with DAQP running the same algorithm as the C step (an exact active-set QP
each), IPOPT on the same non-uniform problem (another solver: the RTI iterated to convergence reaches its
optimum), the one-stage shift of the uniform grid, and the torque limits themselves. Tolerances are stated where
they are used. No test asserts a time: the budget is driven to exhaustion by its iteration count.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, codegen, metrics, simulate, trajectory
from mecanum_mpc.control.base import BUDGET_STATUS, StepBudget
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP, preview_grid
from mecanum_mpc.control.nmpc.controller import shift_map

needs_cc = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="needs a C compiler")

DT = 0.02
GRID = preview_grid(DT, 0.4)  # 10 intervals of 0.02 s, then 5 of 0.04 s: N = 15, a 0.4 s preview
PARITY_LOOP = 1e-9  # N m: C step and Python rti/daqp, the same exact QPs (measured 2e-12 on the 100 Hz grid)
REF = trajectory.lemniscate()


def start(offset: float) -> np.ndarray:
    """The reference's first pose moved by ``offset`` m diagonally (and 0.2 rad), at rest."""
    d = offset / np.sqrt(2.0)
    return np.concatenate([REF.sample(0.0).pose + [d, -d, 0.2], np.zeros(3)])


@pytest.fixture(scope="module")
def ocp() -> TrackingOCP:
    return TrackingOCP(MecanumModel(), horizon=len(GRID), dt=DT, intervals=GRID)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory, ocp: TrackingOCP) -> Path:
    out = tmp_path_factory.mktemp("realtime") / "grid"
    codegen.generate(ocp, out)
    codegen.build(out)
    return out


# -- the grid ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dt, preview", [(0.01, 1.0), (0.005, 1.0), (0.02, 0.4), (0.05, 1.0)])
def test_preview_grid_spans_the_preview_in_whole_periods(dt: float, preview: float) -> None:
    grid = np.array(preview_grid(dt, preview))
    steps = grid / dt
    assert np.allclose(steps, np.round(steps), rtol=0, atol=1e-9)  # whole periods
    assert grid[0] == dt and np.all(np.diff(grid) >= -1e-15)  # the control period first, never shorter later
    assert abs(grid.sum() - preview) <= dt / 2 + 1e-12
    if dt <= 0.01:
        assert len(grid) <= 40  # a few dozen stages where a uniform grid needs 100-200


def test_stage_times_and_validation() -> None:
    model = MecanumModel()
    ocp = TrackingOCP(model, horizon=3, dt=0.1, intervals=[0.1, 0.2, 0.4])
    assert np.allclose(ocp.stage_times, [0.0, 0.1, 0.3, 0.7], atol=1e-15) and ocp.preview == pytest.approx(0.7)
    assert TrackingOCP(model, horizon=2, dt=0.1, intervals=[0.1, 0.1]).uniform  # all dt: the uniform grid
    with pytest.raises(ValueError, match=r"intervals\[0\]=0.2 s must be dt=0.1 s"):
        TrackingOCP(model, horizon=2, dt=0.1, intervals=[0.2, 0.1])
    with pytest.raises(ValueError, match="0.15 s is not a whole multiple of dt=0.1 s"):
        TrackingOCP(model, horizon=2, dt=0.1, intervals=[0.1, 0.15])
    with pytest.raises(ValueError, match="expected horizon=3"):
        TrackingOCP(model, horizon=3, dt=0.1, intervals=[0.1, 0.2])


def test_shift_map_is_the_one_stage_shift_on_a_uniform_grid() -> None:
    tau = 0.05 * np.arange(21)
    j, w, ju = shift_map(tau, 0.05)
    assert np.array_equal(j, np.r_[np.arange(1, 21), 20]) and np.array_equal(w, np.r_[np.zeros(20), 1.0])
    assert np.array_equal(ju, np.r_[np.arange(1, 20), 19])
    # a grid 0, 1, 3 periods: one period on, stage 1 sits half-way into the second interval
    j, w, ju = shift_map(np.array([0.0, 0.1, 0.3]), 0.1)
    assert j.tolist() == [1, 1, 2] and w.tolist() == [0.0, 0.5, 1.0] and ju.tolist() == [1, 1]


def test_rti_on_the_grid_converges_to_ipopts_optimum(ocp: TrackingOCP) -> None:
    """Another solver of the same non-uniform problem: the RTI iterated to convergence reaches IPOPT's optimum
    (the first input to 1e-5 N m; both tolerances are far below it)."""
    x0 = start(0.3)
    ipopt = NMPC(ocp, solver="ipopt")
    rti = NMPC(ocp, solver="rti", qp_solver="daqp", rti_iterations=30)
    u = []
    for ctrl in (ipopt, rti):
        ctrl.reset(x0)
        out = ctrl.step(0.0, x0, REF)
        assert out.info.success, out.info.status
        u.append(out.u)
    assert np.max(np.abs(u[0] - u[1])) < 1e-5


def test_the_grid_correction_plans_as_the_uniform_grid_does(ocp: TrackingOCP) -> None:
    """The oracle is the uniform grid of the same period and preview (20 intervals of 0.02 s). On the reference
    (where a settled loop runs) the first input of the 15-interval grid with the correction is within 1e-6 N m of
    the uniform grid's (measured 2.5e-7 to 5.1e-7), and at least 5x closer than without it (measured 10x to 30x:
    the held input's drift over the long intervals, which the closed loop pays in settled error: 5.8e-7 m against
    3.8e-8 m corrected and 4.1e-8 m uniform, 8 s runs in C)."""
    uniform = TrackingOCP(ocp.model, horizon=20, dt=DT)
    plain = TrackingOCP(ocp.model, horizon=len(GRID), dt=DT, intervals=GRID, grid_correction=False)
    assert ocp.corrected_stages == tuple(range(10, 15)) and plain.corrected_stages == uniform.corrected_stages == ()
    ctrls = {name: NMPC(problem, solver="rti", qp_solver="daqp", rti_iterations=20)  # converged
             for name, problem in (("corrected", ocp), ("uniform", uniform), ("plain", plain))}
    for t in (2.0, 5.0, 7.3):
        x = REF.window(t, DT, 1).state[0]
        u = {}
        for name, ctrl in ctrls.items():
            ctrl.reset(x)
            out = ctrl.step(t, x, REF)
            assert out.info.success, out.info.status
            u[name] = out.u
        corrected, plain_gap = np.max(np.abs(u["corrected"] - u["uniform"])), np.max(np.abs(u["plain"] - u["uniform"]))
        assert corrected < 1e-6 and plain_gap >= 5.0 * corrected, (t, corrected, plain_gap)


# -- the generated C on the grid ---------------------------------------------------------------------------------
@needs_cc
def test_generated_grid_solver_equals_python_rti(built: Path, ocp: TrackingOCP) -> None:
    cg = codegen.load(built)
    assert np.allclose(cg.stage_times, ocp.stage_times, rtol=0, atol=1e-15)
    assert cg.ocp.intervals == ocp.intervals
    x0 = start(0.5)
    r_c = simulate(cg, REF, x0, duration=3.0, dt=DT)
    r_py = simulate(NMPC(ocp, solver="rti", qp_solver="daqp"), REF, x0, duration=3.0, dt=DT)
    assert r_c.failures == r_py.failures == 0
    assert np.max(np.abs(r_c.u - r_py.u)) < PARITY_LOOP


@needs_cc
def test_the_held_row_iteration_solves_the_transient_as_daqp_does(built: Path, ocp: TrackingOCP) -> None:
    """From a 2 m offset the torques and the wheel speeds saturate. The route's held-row iteration (one Riccati
    recursion an iterate, no dense factorization) solves most of the transient's constrained steps (no DAQP
    round: qp_rounds 0 with iterations), and every input equals the Python rti/daqp backend's, which solves each
    step's dense least-distance problem with DAQP."""
    cg = codegen.load(built)
    records: list[dict[str, Any]] = []

    class Recorded:
        dt, model, name = cg.dt, cg.model, cg.name

        def reset(self, x0: np.ndarray) -> None:
            cg.reset(x0)

        def step(self, t: float, x: np.ndarray, reference: Any) -> Any:
            out = cg.step(t, x, reference)
            records.append(cg.info_record())
            return out

    x0 = start(2.0)
    r_c = simulate(Recorded(), REF, x0, duration=3.0, dt=DT)
    r_py = simulate(NMPC(ocp, solver="rti", qp_solver="daqp"), REF, x0, duration=3.0, dt=DT)
    assert r_c.failures == r_py.failures == 0
    assert np.max(np.abs(r_c.u - r_py.u)) < PARITY_LOOP
    held = sum(r["qp_rounds"] == 0 and r["iterations"] > 0 for r in records)
    dense = sum(r["qp_rounds"] > 0 for r in records)
    assert held >= 3 * dense and held >= 20, (held, dense)


@needs_cc
def test_example_main_runs_the_grid(built: Path) -> None:
    """The folder's own closed loop (its RK4 plant, 400 steps from [0.3, -0.3, 0.2]) samples the reference at the
    grid's stage times: its position RMSE is the Python closed loop's over the same steps (1e-6 m)."""
    out = subprocess.run([str(built / "example_main"), "-q"], capture_output=True, text=True, check=True)
    result = dict(line.split()[1:3] for line in out.stdout.splitlines() if line.startswith("RESULT"))
    steps = int(result["steps"])
    res = simulate(codegen.load(built), REF, [0.3, -0.3, 0.2], duration=steps * DT, dt=DT)
    assert float(result["rmse_position"]) == pytest.approx(metrics.summarize(res)["rmse_position"], abs=1e-6)


# -- the budget ----------------------------------------------------------------------------------------------------
def _check_budget_run(res: object, tmax: float) -> list[str]:
    statuses = res.info.status  # type: ignore[attr-defined]
    u = res.u  # type: ignore[attr-defined]
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) <= tmax * (1 + 1e-12)
    exhausted = [j for j, s in enumerate(statuses) if s == BUDGET_STATUS]
    assert exhausted, "the budget never ran out"
    assert not any(res.info.success[j] for j in exhausted)  # type: ignore[attr-defined]
    assert all(res.info.budget_used[j] >= 1.0 for j in exhausted)  # type: ignore[attr-defined]
    return statuses


@needs_cc
def test_generated_budget_exhausted_is_never_success(built: Path) -> None:
    """Three QP iterations a step from a 1 m offset: steps run out of budget, report it, keep the torques within
    the limits, and the loop still converges (the work carries over through the warm-started working set)."""
    cg = codegen.load(built)
    cg.set_budget(StepBudget(iterations=3))
    res = simulate(cg, REF, start(1.0), duration=6.0, dt=DT)
    _check_budget_run(res, cg.params.torque_max)
    m = metrics.summarize(res)
    assert m["steps_over_budget"] == sum(s == BUDGET_STATUS for s in res.info.status)
    assert m["rmse_position_settled"] < 1e-3
    # the degraded input is held within the wheel-speed limit at the next sample (1 % over at most on the plant)
    assert m["wheel_speed_violation"] <= 0.01 * cg.params.wheel_speed_max
    # the same budget, not binding: the unbounded closed loop exactly
    cg.set_budget(StepBudget(iterations=100000))
    bounded = simulate(cg, REF, start(0.3), duration=2.0, dt=DT)
    cg.set_budget(None)
    free = simulate(cg, REF, start(0.3), duration=2.0, dt=DT)
    assert np.array_equal(bounded.u, free.u)


@needs_cc
def test_generated_deadline_not_reached_changes_nothing(built: Path) -> None:
    """With a deadline DAQP runs in chunks of iterations, the clock read between them: a deadline never reached
    gives the unbounded closed loop bit for bit (the solve resumes where each chunk stopped)."""
    cg = codegen.load(built)
    free = simulate(cg, REF, start(1.0), duration=3.0, dt=DT)
    cg.set_budget(StepBudget(deadline=1e3))
    chunked = simulate(cg, REF, start(1.0), duration=3.0, dt=DT)
    assert np.array_equal(free.u, chunked.u) and chunked.failures == 0


@needs_cc
def test_generated_deadline_zero_time_left(built: Path) -> None:
    """A deadline already passed when the QP starts (1 ns): every step that needs DAQP says so; none succeeds."""
    cg = codegen.load(built)
    cg.set_budget(StepBudget(deadline=1e-9))
    res = simulate(cg, REF, start(1.0), duration=1.0, dt=DT)
    statuses = _check_budget_run(res, cg.params.torque_max)
    assert all(s in (BUDGET_STATUS, "success") for s in statuses)
    with pytest.raises(ValueError, match="budget deadline"):
        cg.set_budget(StepBudget(deadline=-1.0))


def test_python_rti_budget_with_osqp(ocp: TrackingOCP) -> None:
    """The Python rti backend's budget: OSQP cut at 5 iterations a step, the best iterate applied, clamped."""
    mpc = NMPC(TrackingOCP(MecanumModel(), horizon=10, dt=0.05), solver="rti", budget={"iterations": 5})
    res = simulate(mpc, REF, start(1.0), duration=2.0)
    _check_budget_run(res, mpc.params.torque_max)
    with pytest.raises(ValueError, match="budget applies to solver='rti'"):
        NMPC(ocp, solver="ipopt", budget=StepBudget(iterations=5))


def test_cli_codegen_grid_flags(tmp_path: Path) -> None:
    """--preview and --horizon both set the grid: one line, exit 2, nothing written."""
    out = tmp_path / "solver"
    proc = subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", "codegen", "--out", str(out), "--dt", "0.01",
                           "--preview", "1.0", "--horizon", "20"], capture_output=True, text=True)
    assert proc.returncode == 2 and not out.exists()
    assert proc.stderr.count("\n") == 1 and "--horizon and --preview" in proc.stderr


@needs_cc
def test_warm_start_solves_the_start_before_the_loop(built: Path, ocp: TrackingOCP) -> None:
    """mmpc_warm_start solves the cold start before the loop: the first step then linearizes at that plan, which is
    the Python rti backend's second Gauss-Newton iteration of the same start (1e-9 N m), and needs fewer QP
    iterations than the cold first step."""
    x0 = start(1.0)
    cg = codegen.load(built)
    cg.reset(x0)
    cold = cg.step(0.0, x0, REF)
    assert cg.warm_start(x0, REF) == "success"
    warm = cg.step(0.0, x0, REF)
    assert warm.info.success and warm.info.iterations < cold.info.iterations
    py = NMPC(ocp, solver="rti", qp_solver="daqp", rti_iterations=2)
    py.reset(x0)
    assert np.max(np.abs(py.step(0.0, x0, REF).u - warm.u)) < PARITY_LOOP


@needs_cc
def test_one_qp_iteration_a_step_recovers_on_the_preview_grid(tmp_path_factory: pytest.TempPathFactory) -> None:
    """The 100 Hz controller with its 1 s preview (27 intervals) and a budget of one QP iteration a step: at most one
    held-row solve, whatever the machine. A step the budget cuts returns the held iteration's iterate, its torques
    clipped to the limits and its states rolled out through the step's dynamics (an iterate holds rows that may
    conflict, and its plan can be far out: the loop lost the reference when it was returned as it is), and the
    next step goes on from the rows it would hold next. From 1 m and 2 m offsets every step keeps to the budget
    and the torque limits, none of the cut ones is a success, and the controller is within 1 mm of the reference
    in time: 1.5 times what the 20 Hz N = 20 controller takes (1.4 s and 1.9 s), with no wheel-speed excess over
    1 %."""
    model = MecanumModel()
    out = tmp_path_factory.mktemp("preview") / "p100"
    codegen.generate(TrackingOCP(model, **codegen.preview_problem(0.01, 1.0)), out)
    codegen.build(out)
    cg = codegen.load(out)
    cg.set_budget(StepBudget(iterations=1))
    for offset, limit in ((1.0, 1.5 * 1.4), (2.0, 1.5 * 1.9)):
        res = simulate(cg, REF, start(offset), duration=4.0, dt=0.05)
        _check_budget_run(res, cg.params.torque_max)
        assert all(n <= 1 for n in res.info.iterations)
        assert set(res.info.status) <= {"success", BUDGET_STATUS}
        err = metrics.position_errors(res)
        within = res.t[np.flatnonzero(err >= 1e-3)[-1] + 1]  # within 1 mm from here on
        assert within <= limit + 1e-9, (offset, within)
        assert metrics.summarize(res)["wheel_speed_violation"] <= 0.01 * cg.params.wheel_speed_max
