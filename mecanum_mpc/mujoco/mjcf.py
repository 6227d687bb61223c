"""The MuJoCo model (MJCF text) of a mecanum robot written from RobotParams: a chassis on planar joints, four
wheel hubs driven by torque motors, passive rollers at +-45 deg, each an ellipsoid touching the floor.

This file needs numpy only: the text can be written (``mecanum-mpc mujoco-model``) without MuJoCo installed.
How each parameter maps onto MuJoCo is in docs/mujoco.md.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from .._util import atomic_write, integer, nonnegative, positive
from ..params import RobotParams

__all__ = ["MujocoOptions", "mjcf", "write_mjcf", "wheel_positions", "roller_geometry", "WHEEL_GAMMA"]

#: gamma_i of wheels 1..4: the angle, in the ground plane from the robot's x axis, of the axis of the roller
#: touching the floor (omega_i R = v_ix + v_iy tan(gamma_i)).
WHEEL_GAMMA = (-math.pi / 4, math.pi / 4, math.pi / 4, -math.pi / 4)
#: Wheels 1..4 sit at (+L, +L), (+L, -L), (-L, +L), (-L, -L): their signs (x, y).
_WHEEL_SIGNS = ((1, 1), (1, -1), (-1, 1), (-1, -1))


@dataclasses.dataclass(frozen=True)
class MujocoOptions:
    """What the MuJoCo robot has beyond :class:`~mecanum_mpc.params.RobotParams`.

    Parameters
    ----------
    rollers : int
        Passive rollers per wheel (at least 3); each is an ellipsoid, its own contact geometry.
    timestep : float
        MuJoCo's integration step, s; a control period must be an integer multiple of it.
    floor_friction : float
        Coulomb friction coefficient of the roller-floor contact (MuJoCo's tangential friction).
    rolling_friction : float
        Rolling-resistance length of the roller-floor contact, m (0: none; >0 turns on MuJoCo's rolling
        friction, condim 6).
    roller_damping : float
        Viscous friction of each roller's axle, N m s/rad.
    wheel_damping : float
        Viscous friction of each wheel's axle, N m s/rad (0: the model's friction ``b``, ``beta`` acts on the
        chassis only).
    wheel_mass : float
        Mass of one wheel (hub plus rollers), kg; part of ``RobotParams.mass``, not added to it.
    roller_mass_share : float
        The share of ``wheel_mass`` in the rollers, in (0, 1).
    contact_stiffness, contact_damping : float
        The roller-floor contact's stiffness (1/s^2) and damping (1/s), MuJoCo's solref in its direct form
        (-stiffness, -damping). Stiff and lightly damped: MuJoCo's contact damping acts on the velocity of the
        roller's material at the contact point, which moves as the wheel turns, and would otherwise act as a
        rolling resistance the lecture's model does not have (docs/mujoco.md).
    chassis_height : float
        Height of the chassis box drawn (and of its centre above the axles: 0), m; visual only.
    """

    rollers: int = 8
    timestep: float = 0.001
    floor_friction: float = 1.0
    rolling_friction: float = 0.0
    roller_damping: float = 1e-5
    wheel_damping: float = 0.0
    wheel_mass: float = 0.1
    roller_mass_share: float = 0.2
    contact_stiffness: float = 1e5
    contact_damping: float = 10.0
    chassis_height: float = 0.06

    def __post_init__(self) -> None:
        object.__setattr__(self, "rollers", integer(self.rollers, "rollers", 3, 64))
        for name, unit in (("timestep", "s"), ("floor_friction", ""), ("wheel_mass", "kg"),
                           ("contact_stiffness", "1/s^2"), ("contact_damping", "1/s"), ("chassis_height", "m")):
            object.__setattr__(self, name, positive(getattr(self, name), name, unit))
        for name, unit in (("rolling_friction", "m"), ("roller_damping", "N m s/rad"),
                           ("wheel_damping", "N m s/rad")):
            object.__setattr__(self, name, nonnegative(getattr(self, name), name, unit))
        share = positive(self.roller_mass_share, "roller_mass_share")
        if share >= 1:
            raise ValueError(f"roller_mass_share={self.roller_mass_share!r} must be in (0, 1)")

    def replace(self, **changes: Any) -> "MujocoOptions":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def wheel_positions(params: RobotParams) -> np.ndarray:
    """The wheel centres (x, y) in the robot frame, shape (4, 2), m: (+L, +L), (+L, -L), (-L, +L), (-L, -L)."""
    L = params.half_length
    return np.array([(sx * L, sy * L) for sx, sy in _WHEEL_SIGNS], dtype=float)


@dataclasses.dataclass(frozen=True)
class RollerGeometry:
    """One roller's shape: its axis at ``axis_radius`` from the wheel's axle, tilted 45 deg out of the wheel's
    plane; an ellipsoid of revolution about that axis with the equatorial radius ``radius`` and the half-length
    ``half_length`` (m); ``span``: the half-length of the axis that covers the roller's share, 2 pi / n, of the
    circumference (m)."""

    axis_radius: float
    radius: float
    half_length: float
    span: float


#: The ellipsoid's half-length as a share of the one that meets the wheel's circle at the seam: a little short,
#: so that the seams between rollers never stand out (a protruding seam catches on the floor).
SEAM_SHARE = 0.93


def roller_geometry(params: RobotParams, options: MujocoOptions) -> RollerGeometry:
    """The rollers of a wheel of radius R with n rollers.

    The roller axis lies at c = 0.65 R from the wheel's axle. A point of the roller's surface at s along the
    axis, radially outwards, is at sqrt((c + rho(s))^2 + s^2 / 2) from the axle; the wheel is round when that is
    R. The ellipsoid has rho(0) = R - c and meets that barrel profile at the seam s = span, where the roller's end
    is pi / n around the axle (its half-length shortened by :data:`SEAM_SHARE`).
    """
    R = params.wheel_radius
    n = options.rollers
    c = 0.65 * R
    span = c * math.tan(math.pi / n) / math.cos(math.pi / 4)  # atan(span cos45 / c) = pi / n
    span = min(span, 0.9 * math.sqrt(2.0 * (R * R - c * c)))
    radius = R - c
    barrel = math.sqrt(R * R - span * span / 2.0) - c
    half_length = SEAM_SHARE * span / math.sqrt(1.0 - (barrel / radius) ** 2)
    return RollerGeometry(axis_radius=c, radius=radius, half_length=half_length, span=span)


def _masses(params: RobotParams, options: MujocoOptions, geometry: RollerGeometry) -> dict[str, float]:
    """Masses and inertias of chassis, hub and roller so that the whole robot has ``params.mass`` and the yaw
    inertia ``params.inertia`` about its centre (for any wheel angle: n >= 3 rollers at equal spacing)."""
    M, I, R = params.mass, params.inertia, params.wheel_radius
    n = options.rollers
    m_wheel = options.wheel_mass
    m_roller = m_wheel * options.roller_mass_share / n
    m_hub = m_wheel - n * m_roller
    chassis_mass = M - 4 * m_wheel
    if chassis_mass <= 0.2 * M:
        raise ValueError(f"wheel_mass={options.wheel_mass!r} kg: four wheels leave too little of mass={M!r} kg "
                         "for the chassis (need 4 wheel_mass < 0.8 mass)")
    hub_radius = 0.6 * R
    hub_width = 0.8 * R
    hub_axial = 0.5 * m_hub * hub_radius**2  # about the axle
    hub_cross = m_hub * (3 * hub_radius**2 + hub_width**2) / 12.0  # about a diameter (the vertical one included)
    roller_i = 0.4 * m_roller * geometry.radius**2  # isotropic: its yaw share never changes
    c = geometry.axis_radius
    d2 = 2 * params.half_length**2  # squared distance of each wheel from the centre
    # a roller at angle phi about the axle sits at x_i + c sin(phi): summed over n equal spacings the cross terms
    # cancel and sin^2 sums to n/2
    wheel_yaw = hub_cross + m_hub * d2 + n * (m_roller * d2 + m_roller * c * c / 2.0 + roller_i)
    chassis_izz = I - 4 * wheel_yaw
    if chassis_izz <= 0:
        raise ValueError(f"wheel_mass={options.wheel_mass!r} kg: the wheels alone exceed inertia={I!r} kg m^2 about "
                         "the vertical axis; lighten them")
    return dict(chassis_mass=chassis_mass, chassis_izz=chassis_izz, m_hub=m_hub, m_roller=m_roller,
                hub_axial=hub_axial, hub_cross=hub_cross, roller_i=roller_i, hub_radius=hub_radius,
                hub_width=hub_width)


def _f(value: float) -> str:
    return f"{value:.9g}"


def _v(values: Any) -> str:
    return " ".join(_f(float(v)) for v in np.ravel(values))


def _roller_frames(gamma: float, n: int, c: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(centre, axis) of each roller of a wheel in the wheel's frame (axle along y, x forward, z up): roller 0
    at the bottom with its axis at gamma in the ground plane, the others turned about the axle by 2 pi k / n."""
    frames = []
    for k in range(n):
        phi = 2 * math.pi * k / n
        cp, sp = math.cos(phi), math.sin(phi)
        rot = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])  # about +y
        centre = rot @ np.array([0.0, 0.0, -c])
        axis = rot @ np.array([math.cos(gamma), math.sin(gamma), 0.0])
        frames.append((centre, axis))
    return frames


def mjcf(params: RobotParams, options: MujocoOptions | None = None) -> str:
    """The MJCF text of the robot on a flat floor, for :class:`~mecanum_mpc.mujoco.MujocoPlant` or MuJoCo's viewer.

    Joints: ``x``, ``y`` (world-frame slides, damping b), ``z`` (vertical slide: the chassis rides on its
    rollers), ``yaw`` (hinge, damping beta); ``wheel1..4`` (hinges on the axles, driven by the motors
    ``motor1..4`` with ctrlrange +-torque_max); ``roller{i}_{k}`` (passive hinges on the rollers' axes).
    Roll and pitch are not joints: the planar robot of the model.
    """
    options = MujocoOptions() if options is None else options
    geometry = roller_geometry(params, options)
    mass = _masses(params, options, geometry)
    R, L = params.wheel_radius, params.half_length
    n = options.rollers
    condim = 6 if options.rolling_friction > 0 else 3
    rolling = _f(max(options.rolling_friction, 1e-9))
    pair_friction = f"{_f(options.floor_friction)} {_f(options.floor_friction)} 0.005 {rolling} {rolling}"
    solref = f"{_f(-options.contact_stiffness)} {_f(-options.contact_damping)}"
    # the tangential rows keep MuJoCo's default stiffness (a time constant of two steps, critically damped): soft
    # friction rows would let the rollers creep
    solreffriction = f"{_f(2 * options.timestep)} 1"
    box = (L + 0.2 * R, L - 0.9 * R, 0.5 * options.chassis_height)  # clear of the rollers' sides
    # roll and pitch are no joints: their inertia only has to be a valid one (A + B >= C)
    chassis_ixx = 0.6 * mass["chassis_izz"]
    lines = [
        '<mujoco model="mecanum_mpc robot">',
        f"  <!-- written by mecanum_mpc from RobotParams: mass {_f(params.mass)} kg, inertia {_f(params.inertia)} kg m^2,"
        f" R {_f(R)} m, L {_f(L)} m, b {_f(params.viscous_friction)} N s/m, beta {_f(params.rotational_friction)} N m s,"
        f" torque_max {_f(params.torque_max)} N m; {n} rollers a wheel -->",
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(options.timestep)}" integrator="implicitfast" cone="elliptic" gravity="0 0 -9.81"/>',
        "  <visual><global offwidth=\"800\" offheight=\"600\"/></visual>",
        "  <default>",
        '    <geom contype="0" conaffinity="0"/>',
        '    <default class="roller"><geom type="ellipsoid" rgba="0.15 0.15 0.15 1"/></default>',
        f'    <default class="floor_contact"><pair condim="{condim}" friction="{pair_friction}" solref="{solref}" '
        f'solreffriction="{solreffriction}"/></default>',
        "  </default>",
        "  <asset>",
        '    <texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.85" rgb2="0.7 0.7 0.7" '
        'width="256" height="256"/>',
        '    <material name="grid" texture="grid" texrepeat="8 8"/>',
        "  </asset>",
        "  <worldbody>",
        '    <light pos="0 0 3" dir="0 0 -1" directional="true"/>',
        '    <geom name="floor" type="plane" size="20 20 0.1" material="grid"/>',
        f'    <body name="chassis" pos="0 0 {_f(R)}">',
        f'      <joint name="x" type="slide" axis="1 0 0" damping="{_f(params.viscous_friction)}"/>',
        f'      <joint name="y" type="slide" axis="0 1 0" damping="{_f(params.viscous_friction)}"/>',
        '      <joint name="z" type="slide" axis="0 0 1"/>',
        f'      <joint name="yaw" type="hinge" axis="0 0 1" damping="{_f(params.rotational_friction)}"/>',
        f'      <inertial pos="0 0 0" mass="{_f(mass["chassis_mass"])}" '
        f'diaginertia="{_v([chassis_ixx, chassis_ixx, mass["chassis_izz"]])}"/>',
        f'      <geom name="chassis" type="box" size="{_v(box)}" rgba="0.2 0.4 0.8 1"/>',
        f'      <geom name="front" type="box" size="{_v([0.15 * R, 0.3 * box[1], 0.55 * box[2]])}" '
        f'pos="{_v([box[0] - 0.15 * R, 0, 0.5 * box[2]])}" rgba="0.9 0.9 0.2 1"/>',
    ]
    for i, ((x, y), gamma) in enumerate(zip(wheel_positions(params), WHEEL_GAMMA), start=1):
        lines += [
            f'      <body name="wheel{i}" pos="{_v([x, y, 0])}">',
            f'        <joint name="wheel{i}" type="hinge" axis="0 1 0" damping="{_f(options.wheel_damping)}"/>',
            f'        <inertial pos="0 0 0" mass="{_f(mass["m_hub"])}" '
            f'diaginertia="{_v([mass["hub_cross"], mass["hub_axial"], mass["hub_cross"]])}"/>',
            f'        <geom name="hub{i}" type="cylinder" size="{_v([mass["hub_radius"], 0.5 * mass["hub_width"]])}" '
            'zaxis="0 1 0" rgba="0.6 0.6 0.6 1"/>',
        ]
        for k, (centre, axis) in enumerate(_roller_frames(gamma, n, geometry.axis_radius)):
            lines += [
                f'        <body name="roller{i}_{k}" pos="{_v(centre)}" zaxis="{_v(axis)}">',
                f'          <joint name="roller{i}_{k}" type="hinge" axis="0 0 1" '
                f'damping="{_f(options.roller_damping)}"/>',
                f'          <inertial pos="0 0 0" mass="{_f(mass["m_roller"])}" '
                f'diaginertia="{_v([mass["roller_i"]] * 3)}"/>',
            ]
            lines.append(f'          <geom name="roller{i}_{k}" class="roller" '
                         f'size="{_v([geometry.radius, geometry.radius, geometry.half_length])}"/>')
            lines.append("        </body>")
        lines.append("      </body>")
    # every contact is an explicit roller-floor pair: the rollers touch nothing else (not each other, not the hubs)
    lines += ["    </body>", "  </worldbody>", "  <contact>"]
    lines += [f'    <pair class="floor_contact" geom1="floor" geom2="roller{i}_{k}"/>' for i in range(1, 5) for k in range(n)]
    lines += ["  </contact>", "  <actuator>"]
    lines += [f'    <motor name="motor{i}" joint="wheel{i}" gear="1" ctrlrange="{_v([-params.torque_max, params.torque_max])}"/>'
              for i in range(1, 5)]
    lines += ["  </actuator>", "</mujoco>", ""]
    return "\n".join(lines)


def write_mjcf(path: str | Path, params: RobotParams, options: MujocoOptions | None = None) -> Path:
    """Write :func:`mjcf` to ``path`` whole or not at all (a file MuJoCo's viewer opens); returns the path."""
    text = mjcf(params, options)

    def write(tmp: str) -> None:
        Path(tmp).write_text(text, encoding="utf-8")

    return atomic_write(path, write)
