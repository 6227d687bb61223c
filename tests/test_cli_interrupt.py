"""Ctrl-C ends every command with status 130 within a second, one line on stderr, nothing written: 20 runs of
`track`, `compare` and `bench` (OSQP, IPOPT and the PI, each of which once kept the signal or crashed on it)
get SIGINT at a random point, drawn uniformly over their first 1.5 s from the moment the program has taken
the signal (it blocks SIGINT first thing: /proc/PID/status shows it), which spans importing numpy and CasADi,
building the solvers and solving."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/PID/status")

OUTPUTS = ["--json", "out.json", "--log", "run.csv", "--plot", "run.png"]
COMMANDS = [
    ["track", "--duration", "120", *OUTPUTS],  # rti with OSQP, which installs its own SIGINT handler
    ["track", "--solver", "ipopt", "--duration", "120", *OUTPUTS],  # CasADi checks for SIGINT inside the solve
    ["track", "--controller", "pi", "--duration", "600", *OUTPUTS],
    ["compare", "--duration", "120", *OUTPUTS],
    ["bench", "--steps", "5000", "--solvers", "ipopt,rti", "--json", "out.json"],
]
RUNS = 20
LATEST = 1.5  # s after the signal is taken
MAX_EXIT = 1.0  # s from SIGINT to the end of the process


def _blocks_sigint(pid: int) -> bool:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = next((int(line.split()[1], 16) for line in text.splitlines() if line.startswith("SigBlk:")), 0)
    return bool(mask & (1 << (signal.SIGINT - 1)))


def _interrupt(args: list[str], delay: float, cwd: Path) -> tuple[int | None, float, str, list[str]]:
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    p = subprocess.Popen([sys.executable, "-m", "mecanum_mpc.cli", "--quiet", *args], cwd=cwd, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not _blocks_sigint(p.pid) and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.002)
        time.sleep(delay)
        sent = time.monotonic()
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        took = time.monotonic() - sent
        err = p.stderr.read() if p.stderr else ""
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return p.returncode, took, err, sorted(os.listdir(cwd))


def test_ctrl_c_ends_every_command_with_130_within_a_second(tmp_path):
    rng = random.Random(26)
    plan = [(COMMANDS[i % len(COMMANDS)], rng.uniform(0.0, LATEST)) for i in range(RUNS)]
    folders = [tmp_path / f"run{i}" for i in range(RUNS)]
    for folder in folders:
        folder.mkdir()
    with ThreadPoolExecutor(2) as pool:
        outcomes = list(pool.map(lambda job: _interrupt(job[0][0], job[0][1], job[1]), zip(plan, folders)))
    for (args, delay), (status, took, err, left) in zip(plan, outcomes):
        case = f"{' '.join(args[:3])} at +{delay:.2f} s: status {status}, {took:.2f} s, {err!r}"
        assert status == 130, case
        assert took < MAX_EXIT, case
        assert err.strip().splitlines() == ["mecanum-mpc: interrupted"], case
        assert left == [], case  # no output, no temporary
