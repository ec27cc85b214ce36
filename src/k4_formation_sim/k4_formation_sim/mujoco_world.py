"""
The MuJoCo world: four differential-drive robots with wheels, mass, friction and contacts.

The model is generated from the world's keys (:class:`k4_formation_agent.core.settings.
WorldSettings`, defaults from a TurtleBot3 Burger's published figures): each robot is a
cylindrical body of ``robot_radius`` and ``robot_mass`` on a free joint, two wheels of
``wheel_radius`` on hinge joints ``wheel_track`` apart, driven by velocity actuators of gain
``wheel_gain`` whose torque is limited to ``max_wheel_torque``, and one low-friction caster
behind; the floor's friction with the wheels is ``friction``.  Each robot's controlled
point is its hand point, ``hand_offset`` ahead of its centre (a site), as for
``kinematics: unicycle``.

A command ``(v, omega)`` becomes the wheel set-points ``(v -/+ omega track / 2) / r``
(left, right), clipped at ``max_wheel_speed``, held for one control period ``dt``, which the
physics covers in ``dt / physics_timestep`` steps.  After each physics step every contact
between two robots' geoms is recorded (pair, first step, deepest penetration).

``mujoco`` is imported when the world is built (deferred for start-up: only this world needs
it); offscreen rendering uses MuJoCo's own renderer (``MUJOCO_GL=egl`` by default here).
"""

from __future__ import annotations

import math
import os
from typing import Any

from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.geometry import distance_errors, EDGES
from k4_formation_agent.core.kinematics import hand_points
from k4_formation_agent.core.world import body_measurements
import numpy as np

__all__ = ['ARMATURE', 'MujocoWorld', 'mjcf', 'MujocoMissing']
_PI = np.array([e[0] for e in EDGES])
_PJ = np.array([e[1] for e in EDGES])

#: Each wheel joint's armature [kg m^2]: the motor's rotor inertia reflected through its
#: gearbox (a hobby servo's is of this order).  Without it a wheel's own inertia (4e-5 kg m^2)
#: makes the velocity actuator's time constant far shorter than the physics step, and a
#: stiff actuator chatters against the floor's friction (measured: larger paths' gaps).
ARMATURE = 0.003


class MujocoMissing(ConfigError):
    """The ``mujoco`` package is not installed (one line says how to install it)."""


def _import_mujoco():
    # MuJoCo picks its GL backend when imported: offscreen EGL unless the user chose one
    os.environ.setdefault('MUJOCO_GL', 'egl')
    try:
        import mujoco               # deferred for start-up: only the MuJoCo world needs it
    except ImportError:
        raise MujocoMissing('world: mujoco needs the mujoco package, which is not installed: '
                            'pip install mujoco==4.1.0 (requirements.txt has it; rerun '
                            'the set-up)') from None
    return mujoco


def mjcf(world, hand_offset: float, robots: np.ndarray, headings: np.ndarray) -> str:
    """
    Return the MJCF of four robots on a floor (one ``<body>`` per robot, named ``robot_<i>``).

    :param world: the world's settings (sizes [m], mass [kg], torque [N m], gain, friction).
    :param robots: ``(4, 2)`` initial centres [m; world]; headings ``(4,)`` [rad].
    """
    w = world
    r, h = w.wheel_radius, 0.06
    colours = ('0.12 0.47 0.71 1', '1 0.5 0.05 1', '0.17 0.63 0.17 1', '0.84 0.15 0.16 1')
    bodies = []
    for i in range(4):
        x, y = robots[i]
        c, s = math.cos(headings[i] / 2), math.sin(headings[i] / 2)
        n = i + 1
        bodies.append(f"""
    <body name="robot_{n}" pos="{x:.17g} {y:.17g} {r:.17g}" quat="{c:.17g} 0 0 {s:.17g}">
      <freejoint name="base_{n}"/>
      <geom name="chassis_{n}" class="chassis" type="cylinder" size="{w.robot_radius:.17g} {h / 2}"
            pos="{-0.2 * w.robot_radius:.17g} 0 {h / 2 + 0.2 * r:.17g}"
            mass="{0.8 * w.robot_mass:.17g}" rgba="{colours[i]}"/>
      <geom name="nose_{n}" type="box" size="{0.4 * w.robot_radius:.17g} 0.015 0.003"
            pos="{0.45 * w.robot_radius:.17g} 0 {h + 0.2 * r + 0.003:.17g}" mass="0"
            contype="0" conaffinity="0" rgba="1 1 1 1"/>
      <geom name="caster_{n}" class="caster" type="sphere" size="{r / 2:.17g}"
            pos="{-0.75 * w.robot_radius:.17g} 0 {-r / 2:.17g}" mass="{0.01 * w.robot_mass:.17g}"/>
      <site name="hand_{n}" pos="{hand_offset:.17g} 0 0" size="0.01"/>
      <body name="wheel_left_{n}" pos="0 {w.wheel_track / 2:.17g} 0">
        <joint name="left_{n}" type="hinge" axis="0 1 0" armature="{ARMATURE:.17g}"/>
        <geom class="wheel" type="sphere" size="{r:.17g}" mass="{0.1 * w.robot_mass:.17g}"/>
      </body>
      <body name="wheel_right_{n}" pos="0 {-w.wheel_track / 2:.17g} 0">
        <joint name="right_{n}" type="hinge" axis="0 1 0" armature="{ARMATURE:.17g}"/>
        <geom class="wheel" type="sphere" size="{r:.17g}" mass="{0.1 * w.robot_mass:.17g}"/>
      </body>
    </body>""")
    actuators = ''.join(f"""
    <velocity name="left_{n}" joint="left_{n}" kv="{w.wheel_gain:.17g}"
              forcerange="{-w.max_wheel_torque:.17g} {w.max_wheel_torque:.17g}"/>
    <velocity name="right_{n}" joint="right_{n}" kv="{w.wheel_gain:.17g}"
              forcerange="{-w.max_wheel_torque:.17g} {w.max_wheel_torque:.17g}"/>"""
                        for n in range(1, 5))
    return f"""<mujoco model="k4_formation">
  <option timestep="{w.physics_timestep:.17g}" integrator="implicitfast"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.78 0.78 0.78"
             rgb2="0.72 0.72 0.72" width="512" height="512"/>
    <material name="floor" texture="grid" texrepeat="50 50" reflectance="0"/>
  </asset>
  <default>
    <default class="chassis"><geom contype="1" conaffinity="1" friction="0.3 0.005 0.0001"/>
    </default>
    <default class="wheel">
      <geom contype="2" conaffinity="2" friction="{w.friction:.17g} 0.005 0.0001"
            rgba="0.1 0.1 0.1 1"/>
    </default>
    <default class="caster">
      <geom contype="2" conaffinity="2" friction="0.001 0.0001 0.0001" rgba="0.5 0.5 0.5 1"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0 20" dir="0 0 -1" directional="true" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" size="50 50 0.1" material="floor" contype="3"
          conaffinity="3"/>{''.join(bodies)}
  </worldbody>
  <actuator>{actuators}
  </actuator>
</mujoco>"""


class MujocoWorld:
    """
    Four differential-drive robots in MuJoCo, with the kinematic world's interface.

    :param world: the world's settings (:class:`...settings.WorldSettings`).
    :param positions: ``(4, 2)`` initial robot centres [m; world frame].
    :param headings: ``(4,)`` initial headings [rad].
    :param d2: ``(6,)`` desired squared distances [m^2], for error reporting.
    :param hand_offset: l [m] of the controlled hand point ahead of each centre.
    :param dt: the control period [s], a whole number of physics timesteps.
    """

    def __init__(self, world, positions: np.ndarray, headings: np.ndarray, d2: np.ndarray,
                 hand_offset: float, dt: float) -> None:
        self._mj = _import_mujoco()
        mj = self._mj
        self.settings = world
        self.hand_offset = float(hand_offset)
        self.d2 = np.asarray(d2, dtype=float)
        self.model = mj.MjModel.from_xml_string(
            mjcf(world, hand_offset, np.asarray(positions, float).reshape(4, 2),
                 np.asarray(headings, float).reshape(4)))
        self.data = mj.MjData(self.model)
        mj.mj_forward(self.model, self.data)
        m = self.model
        self._qadr = [m.joint(f'base_{n}').qposadr[0] for n in range(1, 5)]
        # each base's linear velocity (x, y) in qvel
        self._vadr = np.array([[m.joint(f'base_{n}').dofadr[0] + k for k in (0, 1)]
                               for n in range(1, 5)])
        self._root = [m.body(f'robot_{n}').id for n in range(1, 5)]
        # each geom's robot (0-based), -1 for the floor: contacts are classified in numpy
        robot_of_body = np.full(m.nbody, -1)
        for b in range(m.nbody):
            root = int(m.body_rootid[b])
            if root in self._root:
                robot_of_body[b] = self._root.index(root)
        self._robot_of_geom = robot_of_body[m.geom_bodyid]
        self._chassis = np.array([m.geom(f'chassis_{n}').id for n in range(1, 5)])
        w = world
        # the fastest a chassis centre can move on its wheels [m/s]: |v| + |omega| x its
        # offset from the wheel axle (0.2 radius), both at the wheels' speed limit
        self._chassis_speed = w.wheel_radius * w.max_wheel_speed * (
            1.0 + 2.0 * 0.2 * w.robot_radius / w.wheel_track)
        self._substeps = int(round(dt / world.physics_timestep))
        self.physics_steps = 0
        self.contacts: dict[tuple[int, int], dict[str, Any]] = {}
        self._read_state()

    # --- state ---------------------------------------------------------------------------------

    def _read_state(self) -> None:
        q = self.data.qpos
        self.robots = np.array([[q[a], q[a + 1]] for a in self._qadr])
        self.headings = np.array([2.0 * math.atan2(q[a + 6], q[a + 3]) for a in self._qadr])
        self.p = hand_points(self.robots, self.headings, self.hand_offset)

    @property
    def points(self) -> np.ndarray:
        """Return the controlled (hand) points ``(4, 2)`` [m; world frame]."""
        return self.p

    def all_measurements(self) -> np.ndarray:
        """Return every agent's measurements ``(4, 3, 2)`` [m; each robot's own frame]."""
        return body_measurements(self.p, self.headings)

    def errors(self) -> np.ndarray:
        """Signed distance errors ``(6,)`` [m] of the hand points in edge order."""
        return distance_errors(self.p, self.d2)

    def is_finite(self) -> bool:
        """Tell whether the physics state is still finite."""
        return bool(np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel)))

    # --- stepping ------------------------------------------------------------------------------

    def wheel_setpoints(self, commands: np.ndarray) -> np.ndarray:
        """Return ``(4, 2)`` wheel speed set-points [rad/s] (left, right) for ``(v, omega)``."""
        w = self.settings
        c = np.asarray(commands, dtype=float).reshape(4, 2)
        half = 0.5 * w.wheel_track * c[:, 1]
        wheels = np.stack([c[:, 0] - half, c[:, 0] + half], axis=-1) / w.wheel_radius
        return np.clip(wheels, -w.max_wheel_speed, w.max_wheel_speed)

    def step(self, commands: np.ndarray, dt: float) -> None:
        """Hold ``commands`` ``(4, 2)`` = (v [m/s], omega [rad/s]) for one control period."""
        mj = self._mj
        self.data.ctrl[:] = self.wheel_setpoints(commands).ravel()
        watch = self._may_touch(dt)
        for _ in range(self._substeps):
            mj.mj_step(self.model, self.data)
            self.physics_steps += 1
            if watch and self.data.ncon:
                self._record_contacts()
        self._read_state()

    def _may_touch(self, dt: float) -> bool:
        """
        Tell whether two robots' bodies can touch during the coming control period.

        The wheels always touch the floor, so MuJoCo has contacts at every physics step and
        reading them costs about as much as the step itself; robot-to-robot contacts are
        only looked for when two chassis are within twice the distance they can close in
        one period (each at the larger of its wheels' limit and its present speed, with a
        factor 2 of margin, plus 1 mm) of touching.
        """
        xy = self.data.geom_xpos[self._chassis, :2]
        gap = np.sqrt(np.min(np.sum((xy[_PI] - xy[_PJ]) ** 2, axis=-1)))
        gap -= 2.0 * self.settings.robot_radius
        speed = max(self._chassis_speed,
                    float(np.max(np.abs(self.data.qvel[self._vadr]))) * math.sqrt(2.0))
        return bool(gap <= 2.0 * 2.0 * speed * dt + 1e-3)

    def _record_contacts(self) -> None:
        con = self.data.contact
        a = self._robot_of_geom[con.geom1]
        b = self._robot_of_geom[con.geom2]
        between = np.flatnonzero((a >= 0) & (b >= 0) & (a != b))
        for k in between:
            pair = (int(min(a[k], b[k])) + 1, int(max(a[k], b[k])) + 1)
            depth = max(0.0, -float(con.dist[k]))
            rec = self.contacts.get(pair)
            if rec is None:
                self.contacts[pair] = {'pair': list(pair),
                                       'first_physics_step': self.physics_steps,
                                       'deepest_penetration': depth}
            else:
                rec['deepest_penetration'] = max(rec['deepest_penetration'], depth)

    def summary(self) -> dict[str, Any]:
        """Return the summary keys of the world (its kind, the contacts)."""
        contacts = sorted(self.contacts.values(), key=lambda r: r['first_physics_step'])
        for rec in contacts:
            rec['first_step'] = rec['first_physics_step'] // self._substeps
        return {'world': 'mujoco', 'physics_timestep': self.settings.physics_timestep,
                'physics_steps': self.physics_steps, 'contacts': contacts}

    # --- pictures ------------------------------------------------------------------------------

    def renderer(self, width: int = 640, height: int = 480):
        """Open MuJoCo's offscreen rendering, EGL unless ``MUJOCO_GL`` says otherwise."""
        return self._mj.Renderer(self.model, height, width)

    def frame(self, renderer, span: float, centre: np.ndarray) -> np.ndarray:
        """
        Return a top-down picture ``(H, W, 3)`` uint8 around ``centre`` [m; world].

        ``span``: the camera's distance above the floor [m]; the view's height there is
        ``2 span tan(fovy / 2)`` (``model.vis.global_.fovy``), x to the right, y up.
        """
        mj = self._mj
        cam = mj.MjvCamera()
        cam.type = mj.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = [float(centre[0]), float(centre[1]), 0.0]
        cam.distance = span
        cam.elevation = -90.0
        cam.azimuth = 90.0
        renderer.update_scene(self.data, camera=cam)
        return renderer.render()
