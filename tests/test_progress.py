"""Progress on long work: the simulator's callback (reports that count up to the end, a run unchanged by it), the
tqdm bar (on a terminal only, after its delay, never with --quiet), the sweep's hook, the simulator's step clock."""

import dataclasses
import io
import time

import numpy as np
import pytest

from mecanum_mpc import ControlOutput, MecanumModel, metrics, simulate, sweep, trajectory
from mecanum_mpc._util import ProgressBar
from mecanum_mpc.cli.main import build_parser
from mecanum_mpc.control.pi import CascadedPI

MODEL = MecanumModel()


@pytest.mark.parametrize("duration", [1.0, 1.013])  # 200 steps (a multiple of the report interval) and 202
def test_simulate_reports_progress_up_to_the_last_step(duration):
    ref = trajectory.circle()
    seen = []
    res = simulate(CascadedPI(MODEL, dt=0.005), ref, [0.1, -0.9, 0.3], duration=duration, dt=0.005,
                   progress=lambda done, total: seen.append((done, total)))
    m = res.t_u.size
    assert seen[-1] == (m, m)
    assert all(total == m for _, total in seen)
    done = [d for d, _ in seen]
    assert done == sorted(set(done)) and len(done) <= 101  # strictly increasing, at most ~100 reports
    quiet = simulate(CascadedPI(MODEL, dt=0.005), ref, [0.1, -0.9, 0.3], duration=duration, dt=0.005)
    assert np.array_equal(quiet.x, res.x) and np.array_equal(quiet.u, res.u)


def test_the_simulator_times_every_step_on_its_own_clock():
    # a controller that sleeps 2 ms a step and reports a solve time of zero: the simulator's clock, around the
    # whole call, sees at least the sleep (a lower bound the OS guarantees), whatever the controller says
    class Sleepy(CascadedPI):
        def step(self, t, x, reference):
            out = super().step(t, x, reference)
            time.sleep(0.002)
            return ControlOutput(out.u, dataclasses.replace(out.info, solve_time_s=0.0))

    res = simulate(Sleepy(MODEL, dt=0.01), trajectory.circle(), [0.1, -0.9, 0.3], duration=0.2)
    assert np.all(np.asarray(res.info.solve_time_s) == 0.0)
    assert res.step_time_s.shape == (20,) and np.all(res.step_time_s >= 0.002)
    assert metrics.summarize(res)["step_time_ms"]["median"] >= 2.0


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_the_bar_draws_on_a_terminal_and_not_elsewhere(monkeypatch):
    terminal = _Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    with ProgressBar("run", delay=0.0) as bar:
        for k in range(1, 11):
            bar(k, 10)
    assert "10/10" in terminal.getvalue() and "run" in terminal.getvalue()

    pipe = io.StringIO()  # not a terminal: tqdm turns itself off
    monkeypatch.setattr("sys.stderr", pipe)
    with ProgressBar("run", delay=0.0) as bar:
        bar(10, 10)
    assert pipe.getvalue() == ""

    terminal = _Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    with ProgressBar("run", delay=0.0, disable=True) as bar:  # --quiet
        bar(10, 10)
    assert terminal.getvalue() == ""

    terminal = _Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    with ProgressBar("run", delay=60.0) as bar:  # work shorter than the delay shows nothing
        bar(10, 10)
    assert terminal.getvalue() == ""


def test_quiet_is_accepted_before_and_after_the_command():
    parser = build_parser()
    assert parser.parse_args(["--quiet", "track"]).quiet is True
    assert parser.parse_args(["track", "--quiet"]).quiet is True
    assert parser.parse_args(["track"]).quiet is False
    assert parser.parse_args(["bench", "-q"]).quiet is True


def test_the_sweep_takes_a_callback_or_draws_a_bar(monkeypatch):
    import concurrent.futures

    cases = [sweep.Case(controller="pi", duration=0.2, trajectory=t) for t in ("circle", "line")]
    seen = []
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        rows = sweep.run(cases, executor=pool, progress=lambda d, t: seen.append((d, t)))
    assert seen == [(1, 2), (2, 2)]
    terminal = _Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    monkeypatch.setattr(ProgressBar.__init__, "__defaults__", ("", "step", 0.0, False))  # no delay
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        again = sweep.run(cases, executor=pool, progress=True)
    assert "2/2" in terminal.getvalue()
    assert [r["rmse_position"] for r in again] == [r["rmse_position"] for r in rows]


def test_long_runs_report_at_least_every_progress_every_steps(monkeypatch):
    from mecanum_mpc import sim

    monkeypatch.setattr(sim, "PROGRESS_EVERY", 3)  # a long run's m // 100 steps is capped by it
    seen = []
    simulate(CascadedPI(MODEL, dt=0.005), trajectory.circle(), [0.1, -0.9, 0.3], duration=1.0, dt=0.005,
             progress=lambda done, total: seen.append(done))
    assert seen == [*range(2, 201, 2)]  # 200 steps: every 2 (m // 100 < 3)
    seen.clear()
    simulate(CascadedPI(MODEL, dt=0.005), trajectory.circle(), [0.1, -0.9, 0.3], duration=2.0, dt=0.005,
             progress=lambda done, total: seen.append(done))
    assert seen == [*range(3, 400, 3), 400]  # 400 steps: every 3, not every 4, then the end


def test_without_a_bar_the_command_line_logs_progress_every_tenth(caplog, monkeypatch):
    import argparse
    import logging

    from mecanum_mpc.cli._common import Progress

    monkeypatch.setattr("sys.stderr", io.StringIO())  # not a terminal: no bar
    with caplog.at_level(logging.INFO, logger="mecanum_mpc.cli"):
        with Progress(argparse.Namespace(quiet=False), "pi run") as progress:
            for done in range(1, 1001):
                progress(done, 1000)
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [f"pi run: {k * 100} of 1000 steps ({k * 10}%)" for k in range(1, 11)]
