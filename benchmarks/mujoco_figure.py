"""Figures of the MuJoCo robot with its rollers: a rendered frame (offscreen, EGL) and a drawing of the geometry.

    MUJOCO_GL=egl python benchmarks/mujoco_figure.py

Writes benchmarks/results/mujoco_robot.png (where offscreen rendering works) and mujoco_geometry.png.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported: headless rendering
os.environ.setdefault("MPLBACKEND", "Agg")

import matplotlib.pyplot as plt  # noqa: E402

from mecanum_mpc.mujoco.figure import draw_geometry, render  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    RESULTS.mkdir(exist_ok=True)
    fig = draw_geometry()
    fig.savefig(RESULTS / "mujoco_geometry.png", dpi=110)
    try:
        image = render(width=800, height=560)
    except RuntimeError as exc:
        print(f"no rendered frame: {exc}")
        return
    plt.imsave(RESULTS / "mujoco_robot.png", image)
    print("wrote", RESULTS / "mujoco_robot.png", RESULTS / "mujoco_geometry.png")


if __name__ == "__main__":
    main()
