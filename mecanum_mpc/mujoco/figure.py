"""Pictures of the MuJoCo robot: a rendered frame (where offscreen OpenGL works) and a drawing of its geometry."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from ..params import RobotParams
from .mjcf import WHEEL_GAMMA, MujocoOptions, mjcf, roller_geometry, wheel_positions

__all__ = ["render", "draw_geometry"]


def render(params: RobotParams | None = None, options: MujocoOptions | None = None, *, width: int = 640,
           height: int = 480, azimuth: float = 145.0, elevation: float = -20.0) -> np.ndarray:
    """A frame of the robot at rest, shape (height, width, 3), uint8, seen from ``azimuth``/``elevation`` (deg).

    Needs an offscreen OpenGL context (set ``MUJOCO_GL=egl`` or ``osmesa`` before importing MuJoCo on a headless
    machine); raises RuntimeError naming the cause where there is none.
    """
    params = RobotParams() if params is None else params
    model = mujoco.MjModel.from_xml_string(mjcf(params, options))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    camera = mujoco.MjvCamera()
    camera.lookat[:] = (0.0, 0.0, params.wheel_radius)
    camera.distance = 4.0 * params.half_length
    camera.azimuth, camera.elevation = azimuth, elevation
    try:
        with mujoco.Renderer(model, height, width) as renderer:
            renderer.update_scene(data, camera)
            return np.asarray(renderer.render())
    except Exception as exc:  # no display, no EGL/OSMesa: MuJoCo raises several kinds
        raise RuntimeError(f"MuJoCo cannot render offscreen here ({type(exc).__name__}: {exc}); try MUJOCO_GL=egl "
                           "or MUJOCO_GL=osmesa") from exc


def draw_geometry(params: RobotParams | None = None, options: MujocoOptions | None = None, ax: Any = None) -> Any:
    """A top view of the robot's wheels and the axes of the rollers touching the floor (the gamma of each wheel),
    and a side view of one wheel's rollers; returns the figure. Needs no OpenGL."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse, Rectangle

    params = RobotParams() if params is None else params
    options = MujocoOptions() if options is None else options
    g = roller_geometry(params, options)
    R, L = params.wheel_radius, params.half_length
    if ax is None:
        fig, (top, side) = plt.subplots(1, 2, figsize=(9, 4.2), gridspec_kw={"width_ratios": [1.4, 1]})
    else:
        top, fig = ax, ax.figure
        side = None
    top.add_patch(Rectangle((-L - 0.2 * R, -L + 0.5 * R), 2 * L + 0.4 * R, 2 * L - R, color="tab:blue", alpha=0.3))
    for i, ((x, y), gamma) in enumerate(zip(wheel_positions(params), WHEEL_GAMMA), start=1):
        top.add_patch(Rectangle((x - R, y - 0.4 * R), 2 * R, 0.8 * R, color="0.6"))
        length = 2 * g.half_length
        top.add_patch(Ellipse((x, y), length, 2 * g.radius, angle=math.degrees(gamma), color="0.15", alpha=0.8))
        top.annotate(f"{i}", (x, y + (0.9 * R if y > 0 else -1.3 * R)), ha="center")
    top.annotate("", xy=(L * 0.6, 0), xytext=(0, 0), arrowprops={"arrowstyle": "->"})
    top.text(L * 0.62, 0, " x", va="center")
    top.set_aspect("equal")
    top.set_xlim(-L - 2 * R, L + 2 * R)
    top.set_ylim(-L - 2 * R, L + 2 * R)
    top.set_title("top view: the rollers touching the floor")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    if side is not None:
        phi = np.linspace(0.0, 2 * math.pi, 200)
        side.plot(R * np.cos(phi), R * np.sin(phi), "k--", lw=0.8, label="radius R")
        for k in range(options.rollers):
            angle = 2 * math.pi * k / options.rollers - math.pi / 2
            cx, cz = g.axis_radius * math.cos(angle), g.axis_radius * math.sin(angle)
            # seen along the axle, the tilted ellipsoid's outline: its half-length and radius at 45 deg
            along = math.sqrt(0.5 * g.half_length**2 + 0.5 * g.radius**2)
            side.add_patch(Ellipse((cx, cz), 2 * along, 2 * g.radius,
                                   angle=math.degrees(angle) + 90.0, color="0.15", alpha=0.6))
        side.set_aspect("equal")
        side.set_title(f"a wheel along its axle: {options.rollers} rollers")
        side.set_xlabel("x [m]")
        side.set_ylabel("z [m]")
        side.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig
