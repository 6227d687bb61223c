"""How well the lecture's model predicts the MuJoCo robot with rollers, before and after identification.

Two open-loop runs of 20 s on MuJoCo (the lecture's robot, RobotParams()), each of random piecewise-constant wheel
torques (``identify.excitation``, other seeds), logged at 50 Hz. ``identify`` fits mass, inertia and both
frictions on the first run, for the seed and the rigid-body model; every model, nominal and identified, then
predicts the second run under its logged torques:

* one step (0.02 s) from every logged state: the RMS error of the predicted position (mm) and velocity;
* 1 s open loop from every whole second: the RMS error of the position after 1 s (mm) and of the heading (rad).

Also: the nominal seed model's 1 s error on other runs, by torque level and by the rollers a wheel, to show where
the model and MuJoCo part. Writes benchmarks/results/mujoco_fidelity.md and the identified parameters
(benchmarks/results/mujoco_identified_{seed,rigid_body}.toml, read by benchmarks/mujoco_closed_loop.py).

    python benchmarks/mujoco_fidelity.py
"""

from __future__ import annotations

import datetime
import time
from pathlib import Path

import numpy as np

from mecanum_mpc import MecanumModel, RobotParams, __version__, identify, logs, simulate, trajectory
from mecanum_mpc._util import cpu_model, package_versions
from mecanum_mpc.mujoco import MujocoOptions, MujocoPlant

RESULTS = Path(__file__).resolve().parent / "results"
DT = 0.02
DURATION = 20.0
TRAIN_SEED, TEST_SEED = 1, 2


def mujoco_run(params: RobotParams, seed: int, level: float = 1.0, options: MujocoOptions | None = None) -> logs.RunLog:
    """20 s of random torques on the MuJoCo robot, logged every DT."""
    t, u = identify.excitation(DURATION, DT, params.torque_max, level=level, seed=seed)
    plant = MujocoPlant(params, options)
    res = simulate(identify.OpenLoop(MecanumModel(params), t, u), trajectory.line(), np.zeros(6), duration=DURATION,
                   dt=DT, plant=plant, keep_predictions=False)
    return logs.from_result(res)


def steady_speeds() -> list[str]:
    """Constant torques for 10 s on a robot with b = 5 N s/m, beta = 1 N m s (time constants 2 s and 0.4 s): the
    speeds MuJoCo reaches against the lecture's model, v = F / b and w = T / beta."""
    from mecanum_mpc import kinematics

    params = RobotParams(viscous_friction=5.0, rotational_friction=1.0)
    plant = MujocoPlant(params)
    lines = ["| command | torques N m | MuJoCo | model (document's mapping) | model (power-consistent) | MuJoCo / power-consistent model |",
             "|---|---|---|---|---|---|"]
    for label, u, column in (("forward", (0.05, 0.05, 0.05, 0.05), 0), ("sideways", (-0.05, 0.05, 0.05, -0.05), 1),
                             ("yaw", (-0.02, 0.02, -0.02, 0.02), 2)):
        plant.reset(np.zeros(6), 0.01)
        for _ in range(1000):
            x = plant.step(np.asarray(u), np.zeros(3))
        friction = params.rotational_friction if column == 2 else params.viscous_friction
        doc = (kinematics.torque_to_wrench_matrix(params) @ np.asarray(u))[column] / friction
        pc = (kinematics.torque_to_wrench_matrix(params.replace(torque_mapping="power_consistent"))
              @ np.asarray(u))[column] / friction
        got = x[3 + column]
        unit = "rad/s" if column == 2 else "m/s"
        lines.append(f"| {label} | {u} | {got:.4g} {unit} | {doc:.4g} | {pc:.4g} | {got / pc:.3f} |")
    # slip: full torque from rest for 0.5 s, the wheels' rim speed against the robot's speed
    plant.reset(np.zeros(6), 0.01)
    for _ in range(50):
        x = plant.step(np.full(4, params.torque_max), np.zeros(3))
    rim = float(np.mean(plant.wheel_speeds())) * params.wheel_radius
    lines += ["", f"Full torque ({params.torque_max:g} N m a wheel) from rest, after 0.5 s: speed {x[3]:.4g} m/s, the "
              f"wheels' rim speed {rim:.4g} m/s (slip {rim / x[3] - 1:.2%}; floor friction "
              f"{plant.options.floor_friction:g})."]
    return lines


def prediction_errors(model: MecanumModel, log: logs.RunLog) -> dict[str, float]:
    """One-step and 1 s open-loop prediction errors of ``model`` on ``log``."""
    step = model.discretize(DT, steps=4)
    x, u = log.x, log.u
    n = u.shape[0]
    one = np.array([np.asarray(step(x[k], u[k])).ravel() for k in range(n - 1)])
    pos1 = np.linalg.norm(one[:, :2] - x[1:n, :2], axis=1)
    vel1 = np.linalg.norm(one[:, 3:5] - x[1:n, 3:5], axis=1)
    per_second = int(round(1.0 / DT))
    pos, head = [], []
    for k0 in range(0, n - per_second, per_second):
        xk = x[k0].copy()
        for k in range(k0, k0 + per_second):
            xk = np.asarray(step(xk, u[k])).ravel()
        ref = x[k0 + per_second]
        pos.append(np.linalg.norm(xk[:2] - ref[:2]))
        head.append(np.angle(np.exp(1j * (xk[2] - ref[2]))))
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))  # noqa: E731
    return {"one_step_pos_mm": 1e3 * rms(pos1), "one_step_vel": rms(vel1), "one_s_pos_mm": 1e3 * rms(pos),
            "one_s_heading": rms(head)}


def main() -> None:
    started = time.perf_counter()
    nominal = RobotParams()
    train = mujoco_run(nominal, TRAIN_SEED)
    test = mujoco_run(nominal, TEST_SEED)
    rows, fitted = [], {}
    for variant in ("seed", "rigid_body"):
        fit = identify.identify(train, variant=variant)
        fitted[variant] = fit.params
        for label, params in (("lecture's", nominal), ("identified", fit.params)):
            errs = prediction_errors(MecanumModel(params, variant), test)
            rows.append((variant, label, params, errs))
    lines = [
        "# The lecture's model against the MuJoCo robot with rollers",
        "",
        f"mecanum_mpc {__version__}, MuJoCo {package_versions(('mujoco',))['mujoco']}, {cpu_model()}, "
        f"{datetime.date.today().isoformat()}. Written by `benchmarks/mujoco_fidelity.py`.",
        "",
        f"The MuJoCo robot: `MujocoPlant(RobotParams())` ({MujocoOptions().rollers} rollers a wheel, timestep "
        f"{MujocoOptions().timestep:g} s). Identified on run A (seed {TRAIN_SEED}), predicted on run B "
        f"(seed {TEST_SEED}): each 20 s of random piecewise-constant torques up to the limit, logged at "
        f"{1 / DT:g} Hz.",
        "",
        "| model | parameters | mass kg | inertia kg m^2 | b N s/m | beta N m s | one step: position mm | one step: "
        "velocity m/s | 1 s: position mm | 1 s: heading rad |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for variant, label, p, e in rows:
        lines.append(f"| {variant} | {label} | {p.mass:.3g} | {p.inertia:.3g} | {p.viscous_friction:.3g} | "
                     f"{p.rotational_friction:.3g} | {e['one_step_pos_mm']:.3g} | {e['one_step_vel']:.3g} | "
                     f"{e['one_s_pos_mm']:.3g} | {e['one_s_heading']:.3g} |")
    lines += ["", "The 1 s position error, nominal over identified (at least 2 is the goal):", ""]
    for variant in ("seed", "rigid_body"):
        nom = next(e for v, lab, _, e in rows if v == variant and lab == "lecture's")
        idf = next(e for v, lab, _, e in rows if v == variant and lab == "identified")
        lines.append(f"- {variant}: {nom['one_s_pos_mm'] / idf['one_s_pos_mm']:.2f} (heading "
                     f"{nom['one_s_heading'] / idf['one_s_heading']:.2f})")
    lines += ["", "## Steady speeds under constant torques (b = 5 N s/m, beta = 1 N m s, after 10 s)", ""]
    lines += steady_speeds()
    # where the model and MuJoCo part: the nominal seed model on other runs
    lines += ["", "## Where they part: the lecture's seed model, 1 s open loop, on other runs", "",
              "| run | 1 s: position mm | 1 s: heading rad | one step: velocity m/s |", "|---|---|---|---|"]
    model = MecanumModel(nominal, "seed")
    for label, level, options in (("torques up to 30 % of the limit", 0.3, None),
                                  ("torques up to the limit (run B)", 1.0, None),
                                  ("6 rollers a wheel", 1.0, MujocoOptions(rollers=6)),
                                  ("12 rollers a wheel", 1.0, MujocoOptions(rollers=12))):
        log = test if options is None and level == 1.0 else mujoco_run(nominal, TEST_SEED, level, options)
        e = prediction_errors(model, log)
        lines.append(f"| {label} | {e['one_s_pos_mm']:.3g} | {e['one_s_heading']:.3g} | {e['one_step_vel']:.3g} |")
    lines += ["", f"Run time of the whole benchmark: {time.perf_counter() - started:.0f} s (a shared machine).", ""]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "mujoco_fidelity.md").write_text("\n".join(lines), encoding="utf-8")
    for variant, params in fitted.items():
        params.to_toml(RESULTS / f"mujoco_identified_{variant}.toml")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
