"""The MuJoCo robot as a plant of the closed loop: stepped at its own rate under the controller's zero-order hold,
its state read back in the model's coordinates."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from .. import kinematics
from ..params import RobotParams
from .mjcf import MujocoOptions, mjcf

__all__ = ["MujocoPlant"]


class MujocoPlant:
    """A mecanum robot with passive rollers simulated by MuJoCo; implements :class:`~mecanum_mpc.sim.Plant`.

    Parameters
    ----------
    params : RobotParams
        The robot (mass, inertia, R, L, the friction b and beta, torque limit); see :func:`~.mjcf.mjcf` for how
        each maps onto MuJoCo.
    options : MujocoOptions, optional
        Rollers, timestep, contact and friction parameters.

    The state ``[X, Y, theta, vx, vy, w]`` (pose in the world frame, velocities in the robot frame) is read from
    MuJoCo's joints; :meth:`wheel_speeds` are the measured hub speeds (they differ from the kinematic ones when
    the rollers slip). A :meth:`reset` starts the robot at rest on the floor, its wheels and rollers at angle 0,
    after a short settling of its height (no planar motion: the planar joints are held during it).
    """

    name = "mujoco"

    def __init__(self, params: RobotParams, options: MujocoOptions | None = None) -> None:
        self.params = params
        self.options = MujocoOptions() if options is None else options
        self.xml = mjcf(params, self.options)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        joint = self.model.joint
        self._qpos = np.array([joint(n).qposadr[0] for n in ("x", "y", "yaw")])
        self._qvel = np.array([joint(n).dofadr[0] for n in ("x", "y", "yaw")])
        self._z = int(joint("z").qposadr[0])
        self._wheels = np.array([joint(f"wheel{i}").dofadr[0] for i in range(1, 5)])
        self._chassis = int(self.model.body("chassis").id)
        self._substeps = 1
        self._settled = self._settle()
        self.time = 0.0

    def _settle(self) -> np.ndarray:
        """The robot at rest on its rollers: its qpos after the height has settled (planar joints clamped)."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._z] = 0.0
        saved = m.dof_damping.copy()
        m.dof_damping[:] = 1e3  # heavy damping everywhere: nothing moves but the height, which sinks in
        m.dof_damping[int(self.model.joint("z").dofadr[0])] = 200.0 * self.params.mass  # settles well within 0.3 s
        for _ in range(int(round(0.3 / m.opt.timestep))):
            mujoco.mj_step(m, d)
        m.dof_damping[:] = saved
        qpos = d.qpos.copy()
        qpos[self._qpos] = 0.0
        return qpos

    # -- the Plant protocol ---------------------------------------------------------------------------
    def reset(self, x0: np.ndarray, dt: float) -> None:
        """Start at the state ``x0`` (6,) (velocities in the robot frame; wheels turning at the kinematic speeds)
        with control period ``dt`` s, an integer multiple of the timestep (else ValueError)."""
        ratio = dt / self.options.timestep
        k = int(round(ratio))
        if k < 1 or abs(ratio - k) > 1e-6 * max(1.0, ratio):
            raise ValueError(f"control period dt={dt!r} s must be an integer multiple of the MuJoCo timestep "
                             f"{self.options.timestep!r} s")
        self._substeps = k
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        x0 = np.asarray(x0, dtype=float)
        d.qpos[:] = self._settled
        d.qpos[self._qpos] = x0[0:3]
        vg = kinematics.local_to_global(float(x0[2]), x0[3:5])
        d.qvel[self._qvel] = (vg[0], vg[1], x0[5])
        d.qvel[self._wheels] = kinematics.inverse_kinematics_matrix(self.params) @ x0[3:6]
        mujoco.mj_forward(m, d)
        self.time = 0.0

    def step(self, u: np.ndarray, wrench: np.ndarray) -> np.ndarray:
        """Hold the wheel torques ``u`` (4,) N m (clipped to +-torque_max by the motors) and the world-frame
        wrench ``wrench`` [Fx, Fy, T] on the chassis over one control period; returns the state (6,)."""
        d = self.data
        d.ctrl[:] = u
        d.xfrc_applied[self._chassis, :] = (wrench[0], wrench[1], 0.0, 0.0, 0.0, wrench[2])
        mujoco.mj_step(self.model, d, nstep=self._substeps)
        self.time = float(d.time)
        return self.state()

    def state(self) -> np.ndarray:
        """``[X, Y, theta, vx, vy, w]``, shape (6,): the pose in the world frame, the velocities in the robot's."""
        d = self.data
        X, Y, theta = d.qpos[self._qpos]
        vgx, vgy, w = d.qvel[self._qvel]
        c, s = math.cos(theta), math.sin(theta)
        return np.array([X, Y, theta, c * vgx + s * vgy, -s * vgx + c * vgy, w])

    def wheel_speeds(self) -> np.ndarray:
        """The hubs' measured speeds, shape (4,), rad/s."""
        return np.array(self.data.qvel[self._wheels], dtype=float)

    def height(self) -> float:
        """The chassis's height offset from its nominal axle height R, m (it rides on the roller contacts)."""
        return float(self.data.qpos[self._z])

    def __repr__(self) -> str:
        return f"MujocoPlant({self.params!r}, {self.options!r})"

    def __getstate__(self) -> dict[str, Any]:
        """Pickled as its parameters (MuJoCo's model and data are rebuilt), so plants travel to sweep workers."""
        return {"params": self.params, "options": self.options}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["params"], state["options"])  # type: ignore[misc]
