"""MuJoCo plant of the aerial manipulator: body wrench and joint torques in, rigid-body state out.

Conventions of the model (``models/hexarotor_arm.xml``) and of MuJoCo's free joint:

- qpos = [p_W_B (3, m), quat_W_B (4, w first), eta (n, rad)]: the base position and
  orientation in the world W (ENU), then the arm joint angles.
- qvel = [v_W_B (3, m/s, in W), omega_B (3, rad/s, in the body frame B, FLU), eta_dot (n, rad/s)]:
  the free joint's linear velocity is in the world frame, its angular velocity in the local
  body frame.
- B is the frame of body ``base``, whose origin is its centre of mass; the floor is z = 0.
"""

from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

DEFAULT_MODEL_PATH = Path(__file__).resolve().parent / "models" / "scene.xml"

_WRENCH_ACTUATORS = ("thrust", "torque_x", "torque_y", "torque_z")


@dataclass(frozen=True)
class PlantState:
    """Snapshot of the plant at time ``t_s`` (s); copies, safe to keep."""

    t_s: float
    p_W_B: np.ndarray
    """(3,) base position in W, m."""
    quat_W_B_wxyz: np.ndarray
    """(4,) base orientation (rotates B-coordinates into W), w first."""
    v_W_B: np.ndarray
    """(3,) base linear velocity in W, m/s."""
    omega_B: np.ndarray
    """(3,) base angular velocity in B (FLU), rad/s."""
    eta_rad: np.ndarray
    """(n,) joint angles, rad."""
    eta_dot_rad_s: np.ndarray
    """(n,) joint rates, rad/s."""
    p_W_E: np.ndarray
    """(3,) end-effector site ``ee`` in W, m."""


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _positive_finite(name: str, value: float) -> float:
    if not (_is_real(value) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0 (got {value!r})")
    return float(value)


def _finite_vector(name: str, value, size: int) -> list[float]:
    """The ``size`` elements of ``value``, as floats (Python's, for cheap checks and clipping on
    the physics thread's hot path)."""
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},) (got shape {array.shape})")
    values = array.tolist()
    if not all(map(math.isfinite, values)):
        raise ValueError(f"{name} must be finite (got {array!r})")
    return values


class TwinPlant:
    """The hexarotor-arm rigid-body plant in MuJoCo.

    Inputs: thrust (N) along +z_B and torques (N m) about the B axes, applied at the base's
    centre of mass, and the joint torques (N m); all clipped to the actuators' ctrlrange.
    Public attributes ``model`` and ``data`` are the MuJoCo structures themselves.
    """

    def __init__(
        self,
        model_path: str | os.PathLike | None = None,
        *,
        timestep_s: float = 0.001,
        mass_scale: float = 1.0,
        inertia_scale: float = 1.0,
    ) -> None:
        """Load the model (default: the packaged ``scene.xml``) and reset to keyframe ``ground``.

        ``timestep_s`` (s) overrides the model's timestep. ``mass_scale`` multiplies the mass of
        the base and of every arm link and ``inertia_scale`` their rotational inertias (kg m²),
        independently; centres of mass are unchanged. Keyframe controls are not rescaled.
        """
        self.timestep_s = _positive_finite("timestep_s", timestep_s)
        mass_scale = _positive_finite("mass_scale", mass_scale)
        inertia_scale = _positive_finite("inertia_scale", inertia_scale)
        path = Path(DEFAULT_MODEL_PATH if model_path is None else model_path)
        if not path.is_file():
            raise ValueError(f"model_path is not a file (got {str(path)!r})")

        def bad_model(reason: str) -> ValueError:
            return ValueError(f"model_path {str(path)!r}: {reason}")

        self.model = mujoco.MjModel.from_xml_path(str(path))
        self.model.opt.timestep = self.timestep_s
        self.data = mujoco.MjData(self.model)
        model = self.model

        self._base_id = model.body("base").id
        self._payload_id = model.body("payload").id
        self._robot_bodies = np.flatnonzero(model.body_rootid == self._base_id)
        model.body_mass[self._robot_bodies] *= mass_scale
        model.body_inertia[self._robot_bodies] *= inertia_scale
        mujoco.mj_setConst(model, self.data)
        self._total_mass_kg = float(model.body_mass[self._robot_bodies].sum())
        self._base_force_W = self.data.xfrc_applied[self._base_id, :3]

        base_joint = model.joint("base")
        if base_joint.type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise bad_model("joint 'base' is not a free joint")
        self._q_base = int(base_joint.qposadr[0])
        self._v_base = int(base_joint.dofadr[0])
        arm_joints = [
            j for j in range(model.njnt)
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
            and model.body_rootid[model.jnt_bodyid[j]] == self._base_id
        ]
        if not arm_joints:
            raise bad_model("body 'base' carries no hinge joint")
        self.n_joints = len(arm_joints)
        q0, v0 = int(model.jnt_qposadr[arm_joints[0]]), int(model.jnt_dofadr[arm_joints[0]])
        self._q_eta = slice(q0, q0 + self.n_joints)
        self._v_eta = slice(v0, v0 + self.n_joints)
        if list(model.jnt_qposadr[arm_joints]) != list(range(q0, q0 + self.n_joints)):
            raise bad_model("arm joints are not contiguous in qpos")

        self._ee_site = model.site("ee").id
        self._wrench_ids = np.array([model.actuator(n).id for n in _WRENCH_ACTUATORS])
        joint_motors = {
            int(model.actuator_trnid[a, 0]): a for a in range(model.nu)
            if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
        }
        missing = [model.joint(j).name for j in arm_joints if j not in joint_motors]
        if missing:
            raise bad_model("joints without a motor: {missing}")
        self._joint_ids = np.array([joint_motors[j] for j in arm_joints])
        lo, hi = model.actuator_ctrlrange.T.tolist()
        # (actuator, lower, upper ctrlrange) of each input
        self._wrench_ranges = [(a, lo[a], hi[a]) for a in self._wrench_ids.tolist()]
        self._joint_ranges = [(a, lo[a], hi[a]) for a in self._joint_ids.tolist()]
        # views into mjData, whose buffers live as long as it does
        self._warning_counts = self.data.warning.number
        self._qpos, self._qvel, self._ctrl = self.data.qpos, self.data.qvel, self.data.ctrl

        # Lowest point of the base's colliding geoms (the feet), in B; geom_rbound is exact for
        # spheres and conservative for other shapes.
        feet = [
            g for g in range(model.ngeom)
            if model.geom_bodyid[g] == self._base_id
            and (model.geom_contype[g] or model.geom_conaffinity[g])
        ]
        if not feet:
            raise bad_model("body 'base' has no colliding geom")
        self._ground_height_m = float(
            -min(model.geom_pos[g, 2] - model.geom_rbound[g] for g in feet)
        )
        self._keyframes = [model.key(k).name for k in range(model.nkey)]
        self.reset("ground")

    def reset(self, keyframe: str = "ground") -> None:
        """Reset time, state, controls and warnings to the model's ``keyframe``.

        Both keyframes are equilibria of the nominal plant, arm folded at eta = [0, 0.5, 1.0] rad
        and held by the joint torques: ``ground`` rests on the feet with zero wrench, ``hover``
        is 1 m up with thrust = nominal weight and the torque that cancels the arm's moment.
        """
        if keyframe not in self._keyframes:
            raise ValueError(f"keyframe {keyframe!r} is unknown; known: {self._keyframes}")
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._keyframes.index(keyframe))
        mujoco.mj_forward(self.model, self.data)

    def place(self, p_W_B, yaw_rad: float, eta_rad, *, on_ground: bool = False) -> None:
        """Put the base level at ``p_W_B`` (m, W) with yaw ``yaw_rad`` (rad, about +z_W) and the
        joints at ``eta_rad`` (rad), at rest; time, controls and warnings are reset to zero.

        ``on_ground=True`` replaces the z of ``p_W_B`` with :meth:`ground_height_m`, so the
        feet touch the floor.
        """
        p = _finite_vector("p_W_B", p_W_B, 3)
        eta = _finite_vector("eta_rad", eta_rad, self.n_joints)
        if not (_is_real(yaw_rad) and math.isfinite(yaw_rad)):
            raise ValueError(f"yaw_rad must be a finite number (got {yaw_rad!r})")
        mujoco.mj_resetData(self.model, self.data)
        qpos = self.data.qpos
        qpos[self._q_base:self._q_base + 3] = p
        if on_ground:
            qpos[self._q_base + 2] = self._ground_height_m
        qpos[self._q_base + 3:self._q_base + 7] = (
            math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)
        )
        qpos[self._q_eta] = eta
        mujoco.mj_forward(self.model, self.data)

    def set_wrench(self, thrust_N: float, torque_B_Nm) -> None:
        """Command thrust (N, along +z_B) and torques (N m, about x_B, y_B, z_B) at the base's
        centre of mass; clipped to the actuators' ctrlrange."""
        torque = _finite_vector("torque_B_Nm", torque_B_Nm, 3)
        thrust = float(thrust_N)
        if not math.isfinite(thrust):
            raise ValueError(f"thrust_N must be finite (got {thrust_N!r})")
        self._set_ctrl(self._wrench_ranges, (thrust, *torque))

    def set_joint_torques(self, tau_Nm) -> None:
        """Command the joint torques (N m, one per joint); clipped to the actuators' ctrlrange."""
        self._set_ctrl(self._joint_ranges, _finite_vector("tau_Nm", tau_Nm, self.n_joints))

    def _set_ctrl(self, ranges: list[tuple[int, float, float]], values) -> None:
        """Each value to its actuator, clipped to the ``(actuator, lower, upper)`` range."""
        ctrl = self._ctrl
        for (actuator, lo, hi), value in zip(ranges, values, strict=True):
            ctrl[actuator] = lo if value < lo else hi if value > hi else value

    def set_base_force_W(self, force_W_N) -> None:
        """Apply the external force ``force_W_N`` (N, in W) at the base's centre of mass (wind),
        held until set again; :meth:`place` and :meth:`reset` clear it."""
        self._base_force_W[:] = _finite_vector("force_W_N", force_W_N, 3)

    def set_payload_mass(self, mass_kg: float) -> None:
        """Make the point mass held at the end-effector (body ``payload``, at site ``ee``)
        ``mass_kg`` (kg, ≥ 0, not scaled by ``mass_scale``; kept by :meth:`place` and
        :meth:`reset`); the model's derived constants are recomputed, the state is untouched."""
        if not (_is_real(mass_kg) and math.isfinite(mass_kg) and mass_kg >= 0):
            raise ValueError(f"mass_kg must be a finite number >= 0 (got {mass_kg!r})")
        model = self.model
        self._total_mass_kg += float(mass_kg) - float(model.body_mass[self._payload_id])
        model.body_mass[self._payload_id] = mass_kg
        mujoco.mj_setConst(model, mujoco.MjData(model))  # scratch data: self.data keeps its state

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps of :attr:`timestep_s` with the current controls.

        Raises RuntimeError if MuJoCo has raised any warning (e.g. an unstable simulation, which
        it would silently reset) or the state is not finite.
        """
        integral = type(n) is int or (isinstance(n, numbers.Integral) and not isinstance(n, bool))
        if not (integral and n >= 1):
            raise ValueError(f"n must be an int >= 1 (got {n!r})")
        mujoco.mj_step(self.model, self.data, nstep=int(n))
        counts = self._warning_counts
        if np.count_nonzero(counts):
            warnings = [f"{mujoco.mjtWarning(i).name} x{c}" for i, c in enumerate(counts) if c]
            raise RuntimeError(
                f"MuJoCo warning within the last {n} step(s), state possibly reset: {warnings}")
        # a NaN or an infinity anywhere makes the sums non-finite
        if not (math.isfinite(self._qpos.sum()) and math.isfinite(self._qvel.sum())):
            raise RuntimeError(f"non-finite state at t = {self.data.time:.4f} s")

    def state(self) -> PlantState:
        """The current state; ``p_W_E`` is evaluated at the current qpos."""
        return self._state_of(self.data)

    def _state_of(self, data: mujoco.MjData) -> PlantState:
        """The state held in ``data`` (of this plant's model), whose frames it brings up to date
        (mj_step leaves them one step behind qpos)."""
        mujoco.mj_kinematics(self.model, data)
        qb, vb = self._q_base, self._v_base
        qpos, qvel = data.qpos.copy(), data.qvel.copy()  # the fields are slices of these copies
        return PlantState(
            t_s=float(data.time),
            p_W_B=qpos[qb:qb + 3],
            quat_W_B_wxyz=qpos[qb + 3:qb + 7],
            v_W_B=qvel[vb:vb + 3],
            omega_B=qvel[vb + 3:vb + 6],
            eta_rad=qpos[self._q_eta],
            eta_dot_rad_s=qvel[self._v_eta],
            p_W_E=data.site_xpos[self._ee_site].copy(),
        )

    def total_mass_kg(self) -> float:
        """Mass of base, arm (after ``mass_scale``) and payload, kg."""
        return self._total_mass_kg

    def base_inertia_kgm2(self) -> np.ndarray:
        """(3,) principal inertia of the base about its centre of mass, kg m² (after
        ``inertia_scale``); the principal axes are the B axes."""
        return self.model.body_inertia[self._base_id].copy()

    def ground_height_m(self) -> float:
        """Base z (m) at which the level base rests on its feet on the floor z = 0."""
        return self._ground_height_m


class StateRecorder:
    """The state of ``plant`` as recorded last, kept apart from the plant's mjData.

    :meth:`record` copies the plant's time, qpos and qvel (a few µs; in the thread that steps the
    plant); :meth:`state` builds the :class:`PlantState` of the latest record when first asked
    for, on an mjData of its own, so that it never touches the plant's. Not thread-safe by itself:
    the caller serializes the two (:class:`~.realtime.RealtimeTwin` does, under its lock).
    """

    def __init__(self, plant: TwinPlant) -> None:
        self._plant = plant
        self._data = mujoco.MjData(plant.model)
        self._state: PlantState | None = None
        self.record()

    @property
    def t_s(self) -> float:
        """Simulated time of the latest record, s."""
        return float(self._data.time)

    def record(self) -> None:
        """Record the plant's state now."""
        source, copy = self._plant.data, self._data
        copy.time = source.time
        copy.qpos[:] = source.qpos
        copy.qvel[:] = source.qvel
        self._state = None

    def state(self) -> PlantState:
        """The state of the latest record (built once per record)."""
        if self._state is None:
            self._state = self._plant._state_of(self._data)
        return self._state
