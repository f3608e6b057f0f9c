"""PyBullet Mobile ALOHA: two ViperX-300-like arms on a differential-drive base, or facing each other on a table.

The simulator backs tests, demos and evaluation on a machine with no robot. It speaks the robot interface of
the project (reset / step / close, 16-D actions, 14-D joint states, RGB cameras), adds privileged sub-task
stages and a scripted expert per task, and makes the base track velocity commands imperfectly (lag, delay and
noise) so that open-loop replay drifts the way it does on the real Tracer.

    python sim_env.py list [--json]          # tasks, layouts, stages, episode lengths
    python sim_env.py expert --task T --trials 50  # expert success rate, no rendering
    python sim_env.py show --task T               # docs/tasks/T.png: every camera at an expert run's start, middle, end
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb
from tqdm import tqdm

import cli
from episodes import CAMERA_NAMES, DT

# ----------------------------------------------------------------------------------------------------------------
# Arm kinematics (ViperX 300 6DoF, from the Interbotix description): parent->child offsets, axes and limits.

JOINT_OFFSETS = np.array([
    [0.0, 0.0, 0.079],        # waist, from the arm's base
    [0.0, 0.0, 0.04805],      # shoulder
    [0.05955, 0.0, 0.3],      # elbow
    [0.2, 0.0, 0.0],          # forearm_roll
    [0.1, 0.0, 0.0],          # wrist_angle
    [0.069744, 0.0, 0.0],     # wrist_rotate -> gripper_link
])
JOINT_AXES = np.array([[0, 0, 1], [0, 1, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]], dtype=float)
JOINT_LOWER = np.array([-3.14158, -1.85005, -1.76278, -3.14158, -1.86750, -3.14158])
JOINT_UPPER = np.array([3.14158, 1.25664, 1.60570, 3.14158, 2.23402, 3.14158])
JOINT_FORCE = np.array([60.0, 120.0, 80.0, 30.0, 30.0, 20.0])  # generous: position servos that track well
START_ARM_POSE = np.array([0.0, -0.96, 1.16, 0.0, -0.3, 0.0])
FINGER_X = 0.0687          # finger rail, from gripper_link
TCP_X = 0.125              # middle of the finger pads, from gripper_link: where IK puts the target
FINGER_LEN = 0.085
FINGER_FACE = 0.0224       # follower finger position at which the jaw faces touch (ALOHA finger)
GRIPPER_CLOSE, GRIPPER_OPEN = 0.01844, 0.05800   # follower finger position for normalized 0 and 1
FINGER_FORCE = 20.0        # N; with coupled fingers this holds objects without squeezing them out

# Tracer-sized base and the Mobile ALOHA frame on it (base frame: x forward, y left, z up, origin on the floor).
BASE_SIZE = (0.66, 0.52, 0.16)
BASE_CLEARANCE = 0.03
ARM_MOUNT = {"left": (0.18, 0.30, 0.82), "right": (0.18, -0.30, 0.82)}
# Static ALOHA: arms on a table top, facing each other across x, 0.938 m apart (as in ALOHA's sim).
TABLE_HEIGHT = 0.75
STATIC_MOUNT = {"left": (-0.469, 0.0, TABLE_HEIGHT, 0.0), "right": (0.469, 0.0, TABLE_HEIGHT, math.pi)}

PHYSICS_HZ = 250           # 5 substeps per 20 ms control step (spec/pybullet-grasping.md)
SOLVER_ITERATIONS = 50


def rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    C = 1 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def rot_z(angle: float) -> np.ndarray:
    return rot(np.array([0.0, 0.0, 1.0]), angle)


def pose_matrix(pos, R) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = pos
    return T


def arm_fk(q: np.ndarray, base: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World positions and axes of the 6 joints, and the TCP pose, for joint angles q and a 4x4 arm base pose."""
    T = base.copy()
    origins, axes = np.zeros((6, 3)), np.zeros((6, 3))
    for i in range(6):
        T = T @ pose_matrix(JOINT_OFFSETS[i], np.eye(3))
        origins[i] = T[:3, 3]
        axes[i] = T[:3, :3] @ JOINT_AXES[i]
        T = T @ pose_matrix(np.zeros(3), rot(JOINT_AXES[i], q[i]))
    tcp = T @ pose_matrix([TCP_X, 0.0, 0.0], np.eye(3))
    return origins, axes, tcp


# IK keeps forearm_roll within a half turn: past that the same pose is reached with the wrist flipped, and a
# solver left free to drift there ends up pinned on the joint limit.
IK_LOWER = np.maximum(JOINT_LOWER, [-np.inf, -np.inf, -np.inf, -1.9, -np.inf, -np.inf])
IK_UPPER = np.minimum(JOINT_UPPER, [np.inf, np.inf, np.inf, 1.9, np.inf, np.inf])
IK_WEIGHT_INV = np.array([1.0, 1.0, 1.0, 0.25, 1.0, 1.0])   # forearm_roll moves last
IK_ROLL_MASK = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])


def _ik_solve(base: np.ndarray, pos: np.ndarray, R: np.ndarray, q0: np.ndarray, iters: int,
              tol: float) -> tuple[np.ndarray, float]:
    q = np.clip(np.asarray(q0, dtype=float).copy(), IK_LOWER, IK_UPPER)
    lam, err_norm = 0.02, np.inf
    for _ in range(iters):
        origins, axes, tcp = arm_fk(q, base)
        dp = pos - tcp[:3, 3]
        Re = R @ tcp[:3, :3].T
        dw = 0.5 * np.array([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])
        err = np.concatenate([dp, 0.3 * dw])
        err_norm = float(np.linalg.norm(err))
        if err_norm < tol:
            break
        J = np.zeros((6, 6))
        J[:3] = np.cross(axes, tcp[:3, 3] - origins).T
        J[3:] = 0.3 * axes.T
        # weighted DLS with a pull of forearm_roll toward zero in the null space: near a straight wrist,
        # forearm_roll and wrist_rotate turn about one axis, and the solver must not wind them up in opposition
        dq0 = -0.1 * min(1.0, err_norm / 0.01) * q * IK_ROLL_MASK   # fades out as the target is reached
        JW = J * IK_WEIGHT_INV
        dq = IK_WEIGHT_INV * (J.T @ np.linalg.solve(JW @ J.T + lam * lam * np.eye(6), err - J @ dq0)) + dq0
        q = np.clip(q + dq, IK_LOWER, IK_UPPER)
    return q, err_norm


def arm_ik(base: np.ndarray, pos: np.ndarray, R: np.ndarray, q0: np.ndarray, iters: int = 60,
           tol: float = 1e-4) -> np.ndarray:
    """Damped-least-squares IK for the TCP pose, within joint limits, warm-started at q0."""
    return _ik_solve(base, pos, R, q0, iters, tol)[0]


JAW_FLIP = rot(np.array([1.0, 0.0, 0.0]), math.pi)


def jaw_flip_better(R: np.ndarray, R_now: np.ndarray) -> bool:
    """Whether R turned by pi about the approach axis is nearer the hand's current orientation than R.

    The jaw is symmetric under that half turn, so both are the same grasp. Choosing the nearer one once per
    motion (not per step) keeps the wrist from rolling over, and the forearm off its limits, on the way.
    """
    return np.linalg.norm(R @ JAW_FLIP - R_now) < np.linalg.norm(R - R_now)


def gripper_to_finger(g: float) -> float:
    """Normalized gripper (0 closed, 1 open) -> finger joint (half jaw gap, m); below 0 means squeeze."""
    return g * (GRIPPER_OPEN - GRIPPER_CLOSE) + GRIPPER_CLOSE - FINGER_FACE


def finger_to_gripper(h: float) -> float:
    return (h + FINGER_FACE - GRIPPER_CLOSE) / (GRIPPER_OPEN - GRIPPER_CLOSE)


# ----------------------------------------------------------------------------------------------------------------
# Robot model: URDF text built from the tables above, so the kinematics used by IK and physics are one source.

def _inertial(mass: float, size) -> str:
    sx, sy, sz = size
    ixx, iyy, izz = (mass * (sy * sy + sz * sz) / 12, mass * (sx * sx + sz * sz) / 12,
                     mass * (sx * sx + sy * sy) / 12)
    return (f'<inertial><mass value="{mass}"/><inertia ixx="{ixx:.6g}" iyy="{iyy:.6g}" izz="{izz:.6g}" '
            f'ixy="0" ixz="0" iyz="0"/></inertial>')


def _box_link(name: str, center, size, mass: float, color: str, collide: bool = True) -> str:
    xyz = " ".join(f"{v:.5f}" for v in center)
    sz = " ".join(f"{v:.5f}" for v in size)
    geom = f'<origin xyz="{xyz}"/><geometry><box size="{sz}"/></geometry>'
    coll = f"<collision>{geom}</collision>" if collide else ""
    return (f'<link name="{name}">{_inertial(mass, size)}'
            f'<visual>{geom}<material name="{color}"/></visual>{coll}</link>')


def _joint(name: str, kind: str, parent: str, child: str, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=(0, 0, 1),
           limits=None) -> str:
    lim = ""
    if limits is not None:
        lo, hi, effort, vel = limits
        lim = f'<limit lower="{lo}" upper="{hi}" effort="{effort}" velocity="{vel}"/>'
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}" rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/>'
            f'<axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>{lim}<dynamics damping="0.1" friction="0.0"/></joint>')


# (link name, box center, box size, mass) for the link that each joint moves (approximate ViperX envelopes)
_ARM_LINKS = [
    ("shoulder", (0, 0, 0.03), (0.09, 0.09, 0.06), 0.8),
    ("upper_arm", (0.028, 0, 0.16), (0.06, 0.06, 0.32), 0.79),
    ("upper_forearm", (0.1, 0, 0), (0.2, 0.05, 0.04), 0.32),
    ("lower_forearm", (0.05, 0, 0), (0.1, 0.05, 0.046), 0.42),
    ("wrist", (0.035, 0, 0.005), (0.07, 0.05, 0.05), 0.12),
    ("gripper", (0.034, 0, 0.008), (0.068, 0.05, 0.05), 0.25),
]
ARM_JOINT_NAMES = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")


def _arm_urdf(side: str, parent: str, xyz, yaw: float) -> str:
    s = []
    s.append(_box_link(f"{side}_arm_base", (0, 0, 0.04), (0.1, 0.1, 0.079), 0.97, "dark"))
    s.append(_joint(f"{side}_mount", "fixed", parent, f"{side}_arm_base", xyz=xyz, rpy=(0, 0, yaw)))
    prev = f"{side}_arm_base"
    for i, (link, center, size, mass) in enumerate(_ARM_LINKS):
        name = f"{side}_{link}"
        s.append(_box_link(name, center, size, mass, "dark" if i < 5 else "grey", collide=i >= 4))
        s.append(_joint(f"{side}_{ARM_JOINT_NAMES[i]}", "revolute", prev, name, xyz=JOINT_OFFSETS[i],
                        axis=JOINT_AXES[i], limits=(JOINT_LOWER[i], JOINT_UPPER[i], JOINT_FORCE[i], 3.14)))
        prev = name
    h_max = gripper_to_finger(1.0)
    for finger, sign in (("left_finger", 1), ("right_finger", -1)):
        name = f"{side}_{finger}"
        # the finger frame sits on its inner face; the pad is 1 cm thick outward and 3 cm tall
        s.append(_box_link(name, (FINGER_LEN / 2, sign * 0.005, 0), (FINGER_LEN, 0.01, 0.03), 0.035, "finger"))
        s.append(_joint(name, "prismatic", prev, name, xyz=(FINGER_X, 0, 0), axis=(0, sign, 0),
                        limits=(0.0, h_max, FINGER_FORCE, 1.0)))
    cam = f"{side}_wrist_cam"
    s.append(f'<link name="{cam}">{_inertial(0.01, (0.01, 0.01, 0.01))}</link>')
    s.append(_joint(f"{side}_wrist_cam_mount", "fixed", prev, cam, xyz=(0.045, 0, 0.06)))
    return "\n".join(s)


_MATERIALS = """
<material name="dark"><color rgba="0.12 0.12 0.13 1"/></material>
<material name="grey"><color rgba="0.45 0.45 0.47 1"/></material>
<material name="finger"><color rgba="0.75 0.75 0.72 1"/></material>
<material name="base"><color rgba="0.25 0.27 0.30 1"/></material>
<material name="frame"><color rgba="0.55 0.56 0.58 1"/></material>
"""


def robot_urdf(layout: str) -> str:
    """The whole robot as one multibody, so arms, base and grasped objects share one physics solve.

    Mobile: world -> x, y slide and yaw joints (the planar pose of the base, velocity-driven like a
    differential drive) -> Tracer body and frame -> both arms facing forward. Static: world -> both arms on
    the table top, facing each other.
    """
    s = ['<?xml version="1.0"?>', f'<robot name="{layout}_aloha">', _MATERIALS,
         f'<link name="world">{_inertial(0.0, (0.1, 0.1, 0.1))}</link>']
    if layout == "mobile":
        s.append(f'<link name="base_x">{_inertial(1.0, (0.1, 0.1, 0.1))}</link>')
        s.append(f'<link name="base_y">{_inertial(1.0, (0.1, 0.1, 0.1))}</link>')
        s.append(_joint("base_x", "prismatic", "world", "base_x", axis=(1, 0, 0), limits=(-50, 50, 1e4, 5)))
        s.append(_joint("base_y", "prismatic", "base_x", "base_y", axis=(0, 1, 0), limits=(-50, 50, 1e4, 5)))
        L, W, H = BASE_SIZE
        s.append('<link name="base_link">' + _inertial(45.0, BASE_SIZE)
                 + f'<visual><origin xyz="0 0 {BASE_CLEARANCE + H / 2}"/><geometry><box size="{L} {W} {H}"/>'
                 + '</geometry><material name="base"/></visual>'
                 + f'<collision><origin xyz="0 0 {BASE_CLEARANCE + H / 2}"/><geometry><box size="{L} {W} {H}"/>'
                 + '</geometry></collision>'
                 # the frame that carries the arms and the top camera, behind the arms
                 + '<visual><origin xyz="-0.02 0 0.5"/><geometry><box size="0.08 0.7 0.04"/></geometry>'
                 + '<material name="frame"/></visual>'
                 + '<visual><origin xyz="-0.02 0 0.49"/><geometry><box size="0.06 0.06 0.66"/></geometry>'
                 + '<material name="frame"/></visual>'
                 + '<visual><origin xyz="0.1 0 0.8"/><geometry><box size="0.25 0.72 0.03"/></geometry>'
                 + '<material name="frame"/></visual>'
                 + '</link>')
        s.append(_joint("base_yaw", "continuous", "base_y", "base_link", axis=(0, 0, 1),
                        limits=(-1e9, 1e9, 1e4, 5)))
        for side in ("left", "right"):
            s.append(_arm_urdf(side, "base_link", ARM_MOUNT[side], 0.0))
        s.append(f'<link name="cam_high">{_inertial(0.01, (0.01, 0.01, 0.01))}</link>')
        s.append(_joint("cam_high_mount", "fixed", "base_link", "cam_high", xyz=(0.05, 0, 1.25)))
    elif layout == "static":
        for side in ("left", "right"):
            x, y, z, yaw = STATIC_MOUNT[side]
            s.append(_arm_urdf(side, "world", (x, y, z), yaw))
    else:
        raise ValueError(f"unknown layout {layout!r}: expected 'mobile' or 'static'")
    s.append("</robot>")
    return "\n".join(s)


# ----------------------------------------------------------------------------------------------------------------
# The simulator

@dataclass
class BaseModel:
    """How the simulated base tracks (linear, angular) velocity commands.

    The real Tracer follows commands late and not exactly (the paper's reason for the base delay and for
    closed-loop policies). Lag and delay are deterministic; gain error and noise are random per episode.
    """
    delay_steps: int = 3          # transport delay of commands, in control steps
    lag: float = 0.12             # first-order time constant, s
    gain_std: float = 0.025       # per-episode relative error of linear and angular gain (wheel radius, slip)
    curvature_std: float = 0.02   # per-episode yaw rate per m/s of forward speed (unequal wheels), rad/m
    noise_std: float = 0.05       # relative noise per step, low-passed by the lag
    noise: bool = True            # False: only lag and delay, so a replay reproduces its recording


# The base delay d (steps) a policy trained on sim recordings should execute with: with base_action labelled as
# the measured velocity (teleop.py's default, as on the robot), the measured velocity matches the command d steps
# earlier best (BaseModel's 3-step delay, its 0.12 s lag, and the label taken before the step); measured on the
# open_drawer expert, tests/test_teleop.py checks it.
BASE_DELAY = 9

OUTSIDE_VIEW_SIZE = (240, 320)  # (H, W) of SimEnv.outside_view, the camera of evaluation videos for people


class Frames(Mapping):
    """An observation's camera images, each rendered when first read and kept (SimEnv's lazy_images).
    Rendering is most of a step's cost, and a chunked policy reads the cameras once a chunk: in a rollout most
    steps never pay for it. The images of a step can only be read while the sim is still at that step."""

    def __init__(self, env: SimEnv):
        self._env, self._when, self._images = env, env.now(), {}

    def __getitem__(self, cam: str) -> np.ndarray:
        if cam not in self._images:
            if cam not in self._env.camera_names:
                raise KeyError(cam)
            if self._env.now() != self._when:
                raise RuntimeError(f"the {cam} image of step {self._when[1]} was first read after the sim moved "
                                   f"on (to step {self._env.t}); read an observation's images before stepping")
            self._images[cam] = self._env.render(cam)
        return self._images[cam]

    def __contains__(self, cam: object) -> bool:  # without rendering
        return cam in self._env.camera_names

    def __iter__(self) -> Iterator[str]:
        return iter(self._env.camera_names)

    def __len__(self) -> int:
        return len(self._env.camera_names)


class SimEnv:
    """One task in one PyBullet world: reset(seed) -> obs, step(action16) -> obs, expert() -> action16."""

    def __init__(self, task: str, image_size: tuple[int, int] = (120, 160),
                 cameras: tuple[str, ...] | None = CAMERA_NAMES, base: BaseModel | None = None,
                 gui: bool = False, lazy_images: bool = False, park_error: Sequence[float] | None = None,
                 park_push: Sequence[float] = (0.0, 0.0, 0.0), drive_push: Sequence[float] = (0.0, 0.0, 0.0)):
        """lazy_images: render each camera only when an observation's image is read (a rollout of a chunked
        policy reads them once a chunk), which must then be before the next step or reset.
        park_error: how far off its goal a mobile task's expert parks, at most (m along, m across, rad);
        None: PARK_ERROR.
        park_push: how far a push moves the base once the expert has parked, at most (m along, m across, rad);
        zeros: no push (see push).
        drive_push: how far each of the pushes on the expert's way to its goal moves the base, at most (m along,
        m across, rad); zeros: none (see drive_to)."""
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}: expected one of {', '.join(TASKS)}")
        self.task = TASKS[task]()
        self.layout = self.task.layout
        self.camera_names = tuple(cameras or ())
        for cam in self.camera_names:
            if cam not in CAMERA_NAMES + ("cam_low",):
                raise ValueError(f"unknown camera {cam!r}: expected some of {CAMERA_NAMES + ('cam_low',)}")
        self.image_size = tuple(image_size)
        self.lazy_images = lazy_images
        self.park_bound = tuple(float(v) for v in (PARK_ERROR if park_error is None else park_error))
        if len(self.park_bound) != 3 or min(self.park_bound) < 0:
            raise ValueError(f"park_error must be 3 values >= 0 (m along, m across, rad), got {park_error}")
        self.push_bound = tuple(float(v) for v in park_push)
        if len(self.push_bound) != 3 or min(self.push_bound) < 0:
            raise ValueError(f"park_push must be 3 values >= 0 (m along, m across, rad), got {park_push}")
        self.drive_push_bound = tuple(float(v) for v in drive_push)
        if len(self.drive_push_bound) != 3 or min(self.drive_push_bound) < 0:
            raise ValueError(f"drive_push must be 3 values >= 0 (m along, m across, rad), got {drive_push}")
        self._push, self._push_steps = np.zeros(3), 0
        self.base_model = base or BaseModel()
        self.dt = DT
        self.episode_len = self.task.episode_len
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        fd, self._urdf = tempfile.mkstemp(suffix=".urdf", prefix="aloha_")
        with os.fdopen(fd, "w") as f:
            f.write(robot_urdf(self.layout))
        self.t = 0
        self.stage = 0
        self._resets = 0
        self._outside: tuple | None = None  # outside_view's camera for the episode: (reset count, eye, target)

    def now(self) -> tuple[int, int]:
        """(episode, step): which state of the world an observation belongs to."""
        return self._resets, self.t

    # --- world -------------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, noise_seed: int | None = None) -> dict:
        """Rebuild the world, so the same seed gives the same episode bit for bit.

        Task randomization draws from `seed`; base noise from `noise_seed` (default: derived from `seed`),
        so a replay can keep the scene and change only the base's errors.
        """
        c = self.client
        seed = int(np.random.SeedSequence().entropy % 2**31) if seed is None else int(seed)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        noise_seed = seed + 7919 if noise_seed is None else int(noise_seed)
        self.noise_rng = np.random.default_rng(noise_seed)
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setPhysicsEngineParameter(fixedTimeStep=1.0 / PHYSICS_HZ, numSolverIterations=SOLVER_ITERATIONS,
                                     numSubSteps=0, deterministicOverlappingPairs=1, physicsClientId=c)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        plane_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[15, 15, 0.001], rgbaColor=[0.62, 0.6, 0.56, 1],
                                         physicsClientId=c)
        self.floor = pb.createMultiBody(0, plane, plane_vis, physicsClientId=c)
        self.robot = pb.loadURDF(self._urdf, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                 physicsClientId=c)
        self._index_robot()
        self.task.build(self, self.rng)
        # start pose: arms at ALOHA's start pose, grippers open, base at the pose the task chose
        for side in ("left", "right"):
            for j, q in zip(self.arm_joints[side], START_ARM_POSE, strict=True):
                pb.resetJointState(self.robot, j, q, physicsClientId=c)
            for j in self.finger_joints[side]:
                pb.resetJointState(self.robot, j, gripper_to_finger(1.0), physicsClientId=c)
        if self.layout == "mobile":
            x, y, yaw = self.task.base_start
            for j, v in zip(self.base_joints, (x, y, yaw), strict=True):
                pb.resetJointState(self.robot, j, v, physicsClientId=c)
        self._arm_target = {s: START_ARM_POSE.copy() for s in ("left", "right")}
        self._grip_target = {"left": 1.0, "right": 1.0}
        self._setup_base_noise()
        self.t = 0
        self._resets += 1
        self.stage = 0
        self._expert = self.task.expert(self)
        # let objects settle under the arms' hold before the first observation
        for _ in range(10):
            self._apply_controls(np.zeros(2))
            pb.stepSimulation(physicsClientId=c)
        self._update_stage()
        return self._observe()

    def _index_robot(self) -> None:
        c = self.client
        names, links = {}, {}
        for j in range(pb.getNumJoints(self.robot, physicsClientId=c)):
            info = pb.getJointInfo(self.robot, j, physicsClientId=c)
            names[info[1].decode()] = j
            links[info[12].decode()] = j
            if info[2] != pb.JOINT_FIXED:  # turn off the default velocity motors
                pb.setJointMotorControl2(self.robot, j, pb.VELOCITY_CONTROL, force=0, physicsClientId=c)
        self.link = links  # link name -> link index (the index of the joint that carries it)
        self.arm_joints = {s: [names[f"{s}_{n}"] for n in ARM_JOINT_NAMES] for s in ("left", "right")}
        self.finger_joints = {s: [names[f"{s}_left_finger"], names[f"{s}_right_finger"]] for s in ("left", "right")}
        self.base_joints = [names[n] for n in ("base_x", "base_y", "base_yaw")] if self.layout == "mobile" else []
        for side in ("left", "right"):
            a, b = self.finger_joints[side]
            # couple the fingers so the jaw centres on what it grasps (an internal constraint, not an attachment)
            cid = pb.createConstraint(self.robot, a, self.robot, b, pb.JOINT_GEAR, [0, 1, 0], [0, 0, 0], [0, 0, 0],
                                      physicsClientId=c)
            pb.changeConstraint(cid, gearRatio=-1, maxForce=100, erp=0.2, physicsClientId=c)
            for j in (a, b):
                pb.changeDynamics(self.robot, j, lateralFriction=1.0, physicsClientId=c)

    def _setup_base_noise(self) -> None:
        m, r = self.base_model, self.noise_rng
        on = m.noise
        self._gain = 1.0 + (r.normal(0, m.gain_std, 2) if on else np.zeros(2))
        self._curvature = r.normal(0, m.curvature_std) if on else 0.0
        self._cmd_queue = deque([np.zeros(2)] * m.delay_steps, maxlen=m.delay_steps + 1)
        self._base_vel = np.zeros(2)  # the velocity the base actually has (lagged, noisy)
        self._push, self._push_steps = np.zeros(3), 0
        self.pushes: list[list[float]] = []  # this episode's pushes, each [step, along, left, yaw, steps]

    def close(self) -> None:
        if self.client is not None:
            pb.disconnect(self.client)
            self.client = None
        if os.path.exists(self._urdf):
            os.remove(self._urdf)

    # --- stepping ----------------------------------------------------------------------------------------
    def step(self, action: np.ndarray) -> dict:
        """Apply one 16-D action (14 joint targets + base linear/angular velocity) for DT seconds."""
        # float32, as episode files store it, so replaying a file repeats a recording bit for bit
        action = np.asarray(action, dtype=np.float32).astype(np.float64)
        if action.shape != (16,):
            raise ValueError(f"action must have shape (16,), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError("action contains NaN or inf")
        for side, k in (("left", 0), ("right", 7)):
            self._arm_target[side] = np.clip(action[k:k + 6], JOINT_LOWER, JOINT_UPPER)
            self._grip_target[side] = float(np.clip(action[k + 6], -0.2, 1.0))
        base_cmd = self._track_base(action[14:16])
        for _ in range(round(DT * PHYSICS_HZ)):
            self._apply_controls(base_cmd)
            pb.stepSimulation(physicsClientId=self.client)
        self.t += 1
        self._update_stage()
        obs = self._observe()
        self._push_steps = max(0, self._push_steps - 1)
        if self._push_steps == 0:
            self._push = np.zeros(3)
        return obs

    @property
    def pushing(self) -> bool:
        return self._push_steps > 0

    def push(self, offset: Sequence[float], steps: int = 20) -> None:
        """Slide the base by offset (m along its heading, m to its left, rad) over the next steps, not by its
        drive: the base's measured velocity (the observation's base_vel, a label's source) leaves the push out.
        The sim's stand-in for DART-style noise injection: an expert pushed off its stop goes on from there,
        so its demonstrations show the arms reaching from imperfect stops while their base labels, and so
        a policy's base, still aim square."""
        if self.layout != "mobile":
            raise ValueError(f"{self.task.name} has no mobile base to push")
        if steps < 1:
            raise ValueError(f"a push takes at least 1 step, got {steps}")
        along, left, turn = (float(v) for v in offset)
        self.pushes.append([self.t, along, left, turn, int(steps)])  # recorded with the episode, for replays
        yaw = self.base_pose()[2]
        T = steps * DT
        self._push = np.array([(along * math.cos(yaw) - left * math.sin(yaw)) / T,
                               (along * math.sin(yaw) + left * math.cos(yaw)) / T, turn / T])
        self._push_steps = int(steps)

    def _track_base(self, cmd: np.ndarray) -> np.ndarray:
        """Delay, lag and perturb the command: the velocity the base will really have during this step."""
        if self.layout != "mobile":
            return np.zeros(2)
        m = self.base_model
        self._cmd_queue.append(np.asarray(cmd, dtype=float).copy())
        delayed = self._cmd_queue[0]
        alpha = 1.0 - math.exp(-DT / m.lag) if m.lag > 0 else 1.0
        target = delayed * self._gain
        target[1] += self._curvature * delayed[0]
        if m.noise:
            target = target * (1.0 + self.noise_rng.normal(0, m.noise_std, 2))
        self._base_vel = self._base_vel + alpha * (target - self._base_vel)
        return self._base_vel

    def _apply_controls(self, base_vel: np.ndarray) -> None:
        c = self.client
        for side in ("left", "right"):
            pb.setJointMotorControlArray(self.robot, self.arm_joints[side], pb.POSITION_CONTROL,
                                         targetPositions=self._arm_target[side], forces=JOINT_FORCE,
                                         positionGains=[0.3] * 6, physicsClientId=c)
            h = gripper_to_finger(self._grip_target[side])
            pb.setJointMotorControlArray(self.robot, self.finger_joints[side], pb.POSITION_CONTROL,
                                         targetPositions=[h, h], forces=[FINGER_FORCE] * 2,
                                         positionGains=[0.3] * 2, physicsClientId=c)
        if self.layout == "mobile":
            yaw = pb.getJointState(self.robot, self.base_joints[2], physicsClientId=c)[0]
            v, w = base_vel
            px, py, pw = self._push
            pb.setJointMotorControlArray(self.robot, self.base_joints, pb.VELOCITY_CONTROL,
                                         targetVelocities=[v * math.cos(yaw) + px, v * math.sin(yaw) + py, w + pw],
                                         forces=[3000, 3000, 1000], physicsClientId=c)

    # --- state -------------------------------------------------------------------------------------------
    def base_pose(self) -> np.ndarray:
        """(x, y, yaw) of the base in the world; zeros for the static layout."""
        if self.layout != "mobile":
            return np.zeros(3)
        return np.array([s[0] for s in pb.getJointStates(self.robot, self.base_joints, physicsClientId=self.client)])

    def link_pose(self, name: str) -> np.ndarray:
        """4x4 world pose of a robot link's frame."""
        st = pb.getLinkState(self.robot, self.link[name], computeForwardKinematics=1, physicsClientId=self.client)
        R = np.array(pb.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return pose_matrix(st[4], R)

    def arm_base(self, side: str) -> np.ndarray:
        return self.link_pose(f"{side}_arm_base")

    def tcp_pose(self, side: str) -> np.ndarray:
        """World pose of the point between the finger pads."""
        return self.link_pose(f"{side}_gripper") @ pose_matrix([TCP_X, 0, 0], np.eye(3))

    def arm_qpos(self, side: str) -> np.ndarray:
        return np.array([s[0] for s in pb.getJointStates(self.robot, self.arm_joints[side],
                                                          physicsClientId=self.client)])

    def object_pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """(position, 3x3 rotation) of a body."""
        pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=self.client)
        return np.array(pos), np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)

    def touching(self, side: str, body: int, link: int = -1) -> bool:
        """Both fingers of one hand touch the body (a pinch, not a graze)."""
        c = self.client
        return all(len(pb.getContactPoints(self.robot, body, j, link, physicsClientId=c)) > 0
                   for j in self.finger_joints[side])

    def finger_contact(self, side: str, body: int, link: int = -1) -> bool:
        """Any part of the hand touches the body."""
        c = self.client
        links = self.finger_joints[side] + [self.link[f"{side}_gripper"]]
        return any(len(pb.getContactPoints(self.robot, body, j, link, physicsClientId=c)) > 0 for j in links)

    def in_contact(self, a: int, b: int) -> bool:
        return len(pb.getContactPoints(a, b, physicsClientId=self.client)) > 0

    @property
    def success(self) -> bool:
        return self.stage == len(self.task.stages)

    def _update_stage(self) -> None:
        """Sub-tasks are done in order: only the next stage's condition is checked."""
        while self.stage < len(self.task.stages) and self.task.stage_done(self, self.stage):
            self.stage += 1

    def expert(self) -> np.ndarray:
        """The scripted expert's next action (privileged state, inverse kinematics)."""
        try:
            return next(self._expert)
        except StopIteration:
            return self.hold_action()

    def hold_action(self, base=(0.0, 0.0)) -> np.ndarray:
        return np.concatenate([self._arm_target["left"], [self._grip_target["left"]],
                               self._arm_target["right"], [self._grip_target["right"]], base])

    def _observe(self) -> dict:
        c = self.client
        qpos, qvel, effort = [], [], []
        for side in ("left", "right"):
            st = pb.getJointStates(self.robot, self.arm_joints[side] + self.finger_joints[side][:1],
                                   physicsClientId=c)
            qpos += [s[0] for s in st[:6]] + [finger_to_gripper(st[6][0])]
            qvel += [s[1] for s in st[:6]] + [st[6][1] / (GRIPPER_OPEN - GRIPPER_CLOSE)]
            effort += [s[3] for s in st]
        base_vel = np.zeros(2)
        if self.layout == "mobile":
            (vx, vy, w), yaw = [s[1] for s in pb.getJointStates(self.robot, self.base_joints, physicsClientId=c)], \
                self.base_pose()[2]
            vx, vy, w = vx - self._push[0], vy - self._push[1], w - self._push[2]  # a push is not the drive's
            base_vel = np.array([vx * math.cos(yaw) + vy * math.sin(yaw), w])
        return {
            "qpos": np.array(qpos, dtype=np.float32),
            "qvel": np.array(qvel, dtype=np.float32),
            "effort": np.array(effort, dtype=np.float32),
            "base_vel": base_vel.astype(np.float32),
            "images": Frames(self) if self.lazy_images else {cam: self.render(cam) for cam in self.camera_names},
            "stage": self.stage,
            "success": self.success,
        }

    # --- cameras -----------------------------------------------------------------------------------------
    def camera_pose(self, cam: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(eye, target, up, vertical fov in degrees) of a camera in the world."""
        if cam in ("cam_left_wrist", "cam_right_wrist"):
            T = self.link_pose(f"{cam.split('_')[1]}_wrist_cam")
            R = T[:3, :3]
            look = R @ np.array([0.87, 0.0, -0.5])  # forward and down, at the finger tips
            return T[:3, 3], T[:3, 3] + look, R @ np.array([0.5, 0.0, 0.87]), 75.0
        if self.layout == "mobile":
            T = self.link_pose("cam_high") if cam == "cam_high" else self.link_pose("base_link") @ pose_matrix(
                [0.35, 0, 0.45], np.eye(3))
            R = T[:3, :3]
            look = R @ np.array([0.8, 0.0, -0.6 if cam == "cam_high" else -0.1])
            return T[:3, 3], T[:3, 3] + look, R @ np.array([0.0, 0.0, 1.0]), 62.0
        if cam == "cam_high":  # static ALOHA's top camera, above the table, looking down at the work area
            return (np.array([0.0, -0.32, TABLE_HEIGHT + 0.75]), np.array([0.0, 0.02, TABLE_HEIGHT]),
                    np.array([0.0, 1.0, 0.0]), 62.0)
        return (np.array([0.0, -0.55, TABLE_HEIGHT + 0.12]), np.array([0.0, 0.0, TABLE_HEIGHT]),
                np.array([0.0, 0.0, 1.0]), 62.0)

    def render(self, cam: str) -> np.ndarray:
        """H x W x 3 uint8 RGB from the CPU TinyRenderer, shadows off."""
        return self._render(*self.camera_pose(cam), self.image_size)

    def outside_view(self, size: tuple[int, int] = OUTSIDE_VIEW_SIZE) -> np.ndarray:
        """An image for a person watching, not for a policy: a camera fixed in the world for the episode, above
        and to one side, that sees the base's start and the task's goal together (mobile) or the whole table."""
        if self._outside is None or self._outside[0] != self._resets:
            if self.layout == "mobile":
                x, y, yaw = self.task.base_start
                start, goal = np.array([x, y]), self.task.park_goal(self)
                goal = start + 1.5 * np.array([math.cos(yaw), math.sin(yaw)]) if goal is None else np.asarray(goal[:2])
                target = np.append((start + goal) / 2, 0.45)
                line = goal - start
                span = float(np.linalg.norm(line))
                side = np.array([-line[1], line[0]]) / max(span, 1e-6)  # to the left of the way from start to goal
                back = -line / max(span, 1e-6)
                eye = target + np.append((0.9 * side + 0.4 * back) * (0.7 * span + 0.9), 0.7 * span + 0.8)
            else:
                target = np.array([0.0, 0.0, TABLE_HEIGHT])
                eye = np.array([0.75, -0.75, TABLE_HEIGHT + 0.8])
            self._outside = (self._resets, eye, target)
        _, eye, target = self._outside
        return self._render(eye, target, np.array([0.0, 0.0, 1.0]), 60.0, size, far=30.0)

    def _render(self, eye: np.ndarray, target: np.ndarray, up: np.ndarray, fov: float,
                size: tuple[int, int], far: float = 6.0) -> np.ndarray:
        h, w = size
        view = pb.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist(), physicsClientId=self.client)
        proj = pb.computeProjectionMatrixFOV(fov, w / h, 0.02, far, physicsClientId=self.client)
        img = pb.getCameraImage(w, h, view, proj, renderer=pb.ER_TINY_RENDERER, shadow=0,
                                flags=pb.ER_NO_SEGMENTATION_MASK, physicsClientId=self.client)[2]
        return np.asarray(img, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()

    # --- helpers for tasks -------------------------------------------------------------------------------
    def add_box(self, half, pos, yaw: float = 0.0, mass: float = 0.0, color=(0.5, 0.5, 0.5, 1),
                friction: float = 1.0) -> int:
        c = self.client
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=color, physicsClientId=c)
        body = pb.createMultiBody(mass, col, vis, basePosition=pos,
                                  baseOrientation=pb.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=friction, rollingFriction=1e-3, physicsClientId=c)
        return body


# ----------------------------------------------------------------------------------------------------------------
# Scripted motion: Cartesian hand targets through IK, the building block of every expert.

def grasp_frame(approach, closing) -> np.ndarray:
    """Gripper orientation: x along the approach, y along the fingers' closing direction (made orthogonal)."""
    x = np.asarray(approach, dtype=float)
    x = x / np.linalg.norm(x)
    y = np.asarray(closing, dtype=float)
    y = y - x * (x @ y)
    y = y / np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def down_grasp(yaw: float) -> np.ndarray:
    """Gripper pointing straight down, fingers closing along the horizontal direction at `yaw` + 90 deg."""
    return grasp_frame([0, 0, -1], [-math.sin(yaw), math.cos(yaw), 0])


def side_grasp(direction) -> np.ndarray:
    """Gripper pointing horizontally along `direction`, fingers closing vertically."""
    return grasp_frame(direction, [0, 0, 1])


def _rotvec(R: np.ndarray) -> np.ndarray:
    angle = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))
    if angle < 1e-8:
        return np.zeros(3)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    n = np.linalg.norm(v)
    if n < 1e-8:  # angle near pi: axis from the symmetric part
        w, V = np.linalg.eigh(R + np.eye(3))
        return V[:, -1] * angle
    return v / n * angle


def _smooth(s: float) -> float:
    return s * s * s * (10 - 15 * s + 6 * s * s)  # minimum-jerk profile


class Hands:
    """Both hands' Cartesian targets in the world, turned into joint targets by IK at every step.

    Targets are world poses, or callables giving one, so a hand keeps reaching for an object's current pose
    even if the base creeps: the expert is closed-loop on privileged state.
    """

    def __init__(self, env: SimEnv):
        self.env = env
        self.q = {s: env.arm_qpos(s) for s in ("left", "right")}
        self.grip = {"left": 1.0, "right": 1.0}
        self.sync()

    def sync(self) -> None:
        """Re-read the targets from the joint targets, e.g. after the base moved the hands."""
        self.pose = {s: arm_fk(self.q[s], self.env.arm_base(s))[2] for s in ("left", "right")}

    def hold(self, base=(0.0, 0.0)) -> np.ndarray:
        """Keep the joint targets (the hands ride along with the base) and command the base."""
        return np.array([*self.q["left"], self.grip["left"], *self.q["right"], self.grip["right"], *base])

    def settle(self):
        """Hold still until the base's delayed, lagging motion has died out, then take the hands from there."""
        for _ in range(self.env.base_model.delay_steps + 15):
            yield self.hold()
        self.sync()

    def action(self, base=(0.0, 0.0)) -> np.ndarray:
        out = []
        for s in ("left", "right"):
            T = self.pose[s]
            self.q[s] = arm_ik(self.env.arm_base(s), T[:3, 3], T[:3, :3], self.q[s])
            out += [*self.q[s], self.grip[s]]
        return np.array(out + list(base))

    def solve(self, side: str, goal: np.ndarray) -> np.ndarray:
        """Joint angles for a goal pose: both jaw half-turns from a few seeds; best fit, then least motion."""
        base, q_now = self.env.arm_base(side), self.q[side]
        local = np.linalg.inv(base)[:3, :3] @ (goal[:3, 3] - base[:3, 3])
        reach = START_ARM_POSE.copy()
        reach[0], reach[4] = math.atan2(local[1], local[0]), 1.0
        best = None
        for seed in (q_now, START_ARM_POSE, reach):
            for R in (goal[:3, :3], goal[:3, :3] @ JAW_FLIP):
                q, err = _ik_solve(base, goal[:3, 3], R, seed, 150, 1e-5)
                key = (round(err, 3), float(np.abs(q - q_now).sum()))
                if best is None or key < best[0]:
                    best = (key, q)
        return best[1]

    def move(self, steps: int, left=None, right=None, grip=None, base=(0.0, 0.0), cartesian: bool = False):
        """Go to new hand targets over `steps` control steps with a minimum-jerk profile; yields actions.

        left/right: a 4x4 world pose, or a callable returning one (followed in Cartesian space, for reaching
        a moving object). A fixed pose is reached by interpolating joints, which stays clear of the wrist's
        singularity, unless `cartesian` asks for a straight line (descending onto or lifting an object).
        grip: dict side -> normalized gripper target.
        """
        start = {s: self.pose[s].copy() for s in ("left", "right")}
        q_start = {s: self.q[s].copy() for s in ("left", "right")}
        goals = {"left": left, "right": right}
        q_goal = {s: self.solve(s, g) for s, g in goals.items()
                  if g is not None and not callable(g) and not cartesian}
        g0, g1 = dict(self.grip), dict(grip or {})
        flip = {}
        for i in range(1, steps + 1):
            a = _smooth(i / steps)
            out = []
            for s in ("left", "right"):
                if s in g1:
                    self.grip[s] = g0[s] + a * (g1[s] - g0[s])
                goal = goals[s]() if callable(goals[s]) else goals[s]
                if s in q_goal:
                    self.q[s] = q_start[s] + a * (q_goal[s] - q_start[s])
                    self.pose[s] = arm_fk(self.q[s], self.env.arm_base(s))[2]
                elif goal is not None:
                    if s not in flip:
                        flip[s] = jaw_flip_better(goal[:3, :3], start[s][:3, :3])
                    if flip[s]:
                        goal = pose_matrix(goal[:3, 3], goal[:3, :3] @ JAW_FLIP)
                    p = start[s][:3, 3] + a * (goal[:3, 3] - start[s][:3, 3])
                    R = start[s][:3, :3] @ rot_unit(_rotvec(start[s][:3, :3].T @ goal[:3, :3]) * a)
                    self.pose[s] = pose_matrix(p, R)
                    self.q[s] = arm_ik(self.env.arm_base(s), p, R, self.q[s])
                else:
                    self.q[s] = arm_ik(self.env.arm_base(s), self.pose[s][:3, 3], self.pose[s][:3, :3], self.q[s])
                out += [*self.q[s], self.grip[s]]
            yield np.array(out + list(base))

    def wait(self, steps: int, base=(0.0, 0.0)):
        for _ in range(steps):
            yield self.action(base)

    def servo(self, steps: int, side: str, error, gain: float = 0.25, base=(0.0, 0.0)):
        """Integral visual-servo-like correction: each step move the hand by a fraction of `error()`.

        error() returns (position error, rotation-vector error) in the world, of whatever the hand holds,
        so tracking errors of the arm and slip in the grasp are corrected, not assumed away.
        """
        for _ in range(steps):
            dp, dw = error()
            T = self.pose[side]
            self.pose[side] = pose_matrix(T[:3, 3] + gain * dp, rot_unit(gain * dw) @ T[:3, :3])
            yield self.action(base)


def rot_unit(v: np.ndarray) -> np.ndarray:
    """Rotation matrix from a rotation vector."""
    angle = float(np.linalg.norm(v))
    return np.eye(3) if angle < 1e-12 else rot(v / angle, angle)


def drive_to(env: SimEnv, hands: Hands, goal: tuple[float, float, float], v_max: float = 0.5,
             w_max: float = 0.8, approach: float = 0.2, push: Sequence[float] | None = None,
             disturb: np.random.Generator | None = None):
    """Drive the base to a planar pose (x, y, yaw) on privileged odometry; the arms hold their joints.

    A differential drive cannot slide sideways, so: head for a point `approach` m short of the goal on its
    heading line, turn onto the line, roll in along it correcting the cross-track error, and square up.
    With push (m along, m across, rad), the base is pushed that far off as it squares up (SimEnv.push) and
    the expert stays where it was pushed to: no still frames of the square stop come before the push.
    With disturb (drive_pushes), the base is pushed off its way to the approach point now and then, by up to
    env.drive_push_bound, and the expert steers back: DART's noise injection, whose labels are the expert's
    corrections, so a policy learns to recover from where its own errors take it. They end before the
    expert turns onto its line, so where it stops is unchanged.
    """
    gx, gy, gyaw = goal
    hx, hy = math.cos(gyaw), math.sin(gyaw)
    px, py = gx - approach * hx, gy - approach * hy
    next_push = int(disturb.integers(*DRIVE_PUSH_GAP)) if disturb is not None else -1
    for i in range(400):   # to the approach point
        x, y, yaw = env.base_pose()
        rho = math.hypot(px - x, py - y)
        if rho < 0.04 and not env.pushing:
            break
        if i == next_push and rho > DRIVE_PUSH_UNTIL:
            env.push(disturb.uniform(-1.0, 1.0, 3) * np.asarray(env.drive_push_bound), PUSH_STEPS)
            next_push = i + PUSH_STEPS + int(disturb.integers(*DRIVE_PUSH_GAP))
        err = _wrap(math.atan2(py - y, px - x) - yaw)
        v = min(v_max, 1.5 * rho + 0.05) * max(0.0, math.cos(err)) ** 2
        yield hands.hold(base=(v, float(np.clip(2.5 * err, -w_max, w_max))))
    yield from _turn_to(env, hands, gyaw, 0.02, w_max)
    for _ in range(300):   # along the line
        x, y, yaw = env.base_pose()
        along = (gx - x) * hx + (gy - y) * hy
        cross = -(gx - x) * hy + (gy - y) * hx
        if abs(along) < 0.006:
            break
        v = float(np.clip(2.0 * along, -0.3, 0.3) + 0.02 * np.sign(along))
        w = 2.5 * _wrap(gyaw - yaw) + 6.0 * cross * np.sign(v)
        yield hands.hold(base=(v, float(np.clip(w, -w_max, w_max))))
    yield from _turn_to(env, hands, gyaw, 0.008, w_max)
    if push is not None and np.any(push):
        env.push(push, PUSH_STEPS)
        for _ in range(PUSH_STEPS):
            yield hands.hold()
    yield from hands.settle()


# How far off its goal a mobile expert parks the base, at most (m along the goal's heading, m to its left, rad),
# drawn per scene. A policy never parks exactly where the expert would. Demonstrations that all stop square
# never show the arms reaching for an object seen from an imperfect stop, and a policy trained on them reaches
# where the object would be from a square stop: what open_drawer's policies did, one hand beside its handle.
PARK_ERROR = (0.02, 0.04, 0.06)
# The drive controller stops near, not at, its goal (within 4 mm along, 7 mm across and 0.01 rad of it over
# 20 expert scenes): the demonstrations' stops lie within PARK_ERROR widened by this, the yardstick for a policy's.
PARK_TOLERANCE = (0.01, 0.01, 0.01)


def demonstrated_park(bound: Sequence[float] = PARK_ERROR) -> tuple[float, float, float]:
    """How far off the square goal demonstrations recorded with this parking-error bound stop, at most."""
    return tuple(float(e) + t for e, t in zip(bound, PARK_TOLERANCE, strict=True))


DEMONSTRATED_PARK = demonstrated_park()


def park_error(rng: np.random.Generator, bound: Sequence[float] = PARK_ERROR) -> np.ndarray:
    """This scene's parking error, uniform within bound; drawn last in a build, so the scene is unchanged."""
    return rng.uniform(-1.0, 1.0, 3) * np.asarray(bound, dtype=float)


# A push off the stop (SimEnv's park_push) takes this many control steps: 0.4 s, while the drive's own last
# motion dies out.
PUSH_STEPS = 20
# Pushes on the way (SimEnv's drive_push) come this many control steps after the one before ends (low, high),
# and only while the approach point is more than DRIVE_PUSH_UNTIL m off: the last stretch is the expert's own,
# so it arrives there, and stops, as precisely as unpushed (pushed nearer, it circled the point for seconds).
DRIVE_PUSH_GAP = (3, 20)
DRIVE_PUSH_UNTIL = 0.4


def park_push(rng: np.random.Generator, bound: Sequence[float]) -> np.ndarray | None:
    """This scene's push off the expert's stop, uniform within bound, drawn after the parking error; None,
    with no draw, for a zero bound, so scenes recorded without pushes are drawn as before."""
    return rng.uniform(-1.0, 1.0, 3) * np.asarray(bound, dtype=float) if any(bound) else None


def drive_pushes(rng: np.random.Generator, bound: Sequence[float]) -> np.random.Generator | None:
    """The generator of this scene's pushes on the way (drive_to's disturb), seeded by one draw after the
    scene's others; None, with no draw, for a zero bound, so scenes recorded without them are drawn as before."""
    return np.random.default_rng(int(rng.integers(2**31))) if any(bound) else None


def _parked(goal: tuple[float, float, float], error: np.ndarray) -> tuple[float, float, float]:
    x, y, yaw = goal
    along, left, turn = error
    return (x + along * math.cos(yaw) - left * math.sin(yaw), y + along * math.sin(yaw) + left * math.cos(yaw),
            yaw + turn)


def _turn_to(env: SimEnv, hands: Hands, yaw_goal: float, tol: float, w_max: float):
    for _ in range(200):
        err = _wrap(yaw_goal - env.base_pose()[2])
        if abs(err) < tol:
            break
        yield hands.hold(base=(0.0, float(np.clip(2.5 * err + 0.04 * np.sign(err), -w_max, w_max))))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------------------------------------------
# Tasks: scene, sub-task stages from simulator state, and a scripted expert each.

class Task:
    name = ""
    layout = "static"
    stages: tuple[str, ...] = ()
    episode_len = 400
    description = ""
    base_start = (0.0, 0.0, 0.0)

    def build(self, env: SimEnv, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def stage_done(self, env: SimEnv, k: int) -> bool:
        raise NotImplementedError

    def expert(self, env: SimEnv):
        raise NotImplementedError

    def park_goal(self, env: SimEnv) -> tuple[float, float, float] | None:
        """A mobile task's square base goal (x, y, yaw), which the expert parks near (within PARK_ERROR);
        None where the base does not move. Valid from the scene's build until the first object moves."""
        return None


def park_offset(goal: tuple[float, float, float], pose: Sequence[float]) -> tuple[float, float, float]:
    """A base pose relative to a park goal: (along, across, yaw) in the goal's frame, m and rad."""
    gx, gy, gyaw = goal
    dx, dy = pose[0] - gx, pose[1] - gy
    return (math.cos(gyaw) * dx + math.sin(gyaw) * dy, -math.sin(gyaw) * dx + math.cos(gyaw) * dy,
            _wrap(pose[2] - gyaw))


def _static_table(env: SimEnv) -> int:
    """Static ALOHA's black table top, 1.22 x 0.76 m, its surface at TABLE_HEIGHT."""
    return env.add_box([0.61, 0.38, TABLE_HEIGHT / 2], [0, 0, TABLE_HEIGHT / 2], color=(0.05, 0.05, 0.05, 1))


class TransferCube(Task):
    name = "transfer_cube"
    layout = "static"
    stages = ("right_grasp", "lift", "left_grasp", "transfer")
    episode_len = 400
    description = "right arm picks the red cube up and hands it to the left arm (ACT's sim task)"

    def build(self, env, rng):
        self.table = _static_table(env)
        self.half = 0.02
        x, y, yaw = rng.uniform(0.0, 0.2), rng.uniform(-0.1, 0.1), rng.uniform(-0.4, 0.4)
        self.cube = env.add_box([self.half] * 3, [x, y, TABLE_HEIGHT + self.half], yaw, mass=0.05,
                                color=(0.85, 0.1, 0.1, 1))

    def _lifted(self, env) -> bool:
        pos, _ = env.object_pose(self.cube)
        return pos[2] > TABLE_HEIGHT + self.half + 0.03 and not env.in_contact(self.cube, self.table)

    def stage_done(self, env, k):
        if k == 0:
            return env.touching("right", self.cube)
        if k == 1:
            return env.touching("right", self.cube) and self._lifted(env)
        if k == 2:
            return env.touching("left", self.cube) and self._lifted(env)
        return env.touching("left", self.cube) and not env.finger_contact("right", self.cube) and self._lifted(env)

    def expert(self, env):
        hands = Hands(env)
        pos, R = env.object_pose(self.cube)
        yaw = math.atan2(R[1, 0], R[0, 0])
        yaw = (yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4  # the cube face closest to the jaw's axis
        grasp_z = 0.012
        meet = np.array([0.0, 0.0, TABLE_HEIGHT + 0.22])
        yield from hands.move(50, right=pose_matrix(pos + [0, 0, 0.10], down_grasp(yaw)))
        yield from hands.move(30, right=pose_matrix(pos + [0, 0, grasp_z], down_grasp(yaw)), cartesian=True)
        yield from hands.move(20, grip={"right": -0.1})
        yield from hands.wait(5)
        left_ready = pose_matrix(meet + [-0.14, 0, -grasp_z], side_grasp([1, 0, 0]))
        yield from hands.move(60, right=pose_matrix(meet, down_grasp(0.0)), left=left_ready)
        cube_now = lambda: pose_matrix(env.object_pose(self.cube)[0], side_grasp([1, 0, 0]))  # noqa: E731
        yield from hands.move(40, left=cube_now)
        yield from hands.move(20, grip={"left": -0.1})
        yield from hands.wait(5)
        yield from hands.move(15, grip={"right": 1.0})
        yield from hands.move(40, right=pose_matrix(meet + [0.08, 0, 0.10], down_grasp(0.0)),
                              left=pose_matrix(meet + [-0.08, 0, -grasp_z], side_grasp([1, 0, 0])))


def _yaw_of(R: np.ndarray) -> float:
    return math.atan2(R[1, 0], R[0, 0])


def _pose_of(env: SimEnv, body: int) -> np.ndarray:
    return pose_matrix(*env.object_pose(body))


class Insertion(Task):
    name = "insertion"
    layout = "static"
    stages = ("grasp", "lift", "align", "insert")
    episode_len = 400
    description = "left arm picks up a socket, right arm a peg; they meet in the air and insert the peg"

    PEG_HALF = (0.06, 0.012, 0.012)
    SOCKET_LEN, SOCKET_OUT, SOCKET_IN = 0.10, 0.030, 0.019   # half sizes of the square tube

    def build(self, env, rng):
        c = env.client
        self.table = _static_table(env)
        px, py, pyaw = rng.uniform(0.1, 0.2), rng.uniform(-0.1, 0.1), rng.uniform(-0.3, 0.3)
        sx, sy, syaw = rng.uniform(-0.2, -0.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.3, 0.3)
        self.peg = env.add_box(self.PEG_HALF, [px, py, TABLE_HEIGHT + self.PEG_HALF[2]], pyaw, mass=0.05,
                               color=(0.85, 0.1, 0.1, 1))
        # the socket: a square tube along its x axis, four walls in one rigid body
        L, o, i = self.SOCKET_LEN / 2, self.SOCKET_OUT, self.SOCKET_IN
        w = (o - i) / 2
        halves = [[L, o, w], [L, o, w], [L, w, i], [L, w, i]]
        offsets = [[0, 0, o - w], [0, 0, -(o - w)], [0, o - w, 0], [0, -(o - w), 0]]
        col = pb.createCollisionShapeArray([pb.GEOM_BOX] * 4, halfExtents=halves, collisionFramePositions=offsets,
                                           physicsClientId=c)
        vis = pb.createVisualShapeArray([pb.GEOM_BOX] * 4, halfExtents=halves, visualFramePositions=offsets,
                                        rgbaColors=[[0.2, 0.35, 0.85, 1]] * 4, physicsClientId=c)
        self.socket = pb.createMultiBody(0.1, col, vis, basePosition=[sx, sy, TABLE_HEIGHT + o],
                                         baseOrientation=pb.getQuaternionFromEuler([0, 0, syaw]),
                                         physicsClientId=c)
        pb.changeDynamics(self.socket, -1, lateralFriction=1.0, rollingFriction=1e-3, physicsClientId=c)

    def _peg_tip_in_socket(self, env) -> np.ndarray:
        """The peg's inner tip in the socket's frame (x along the tube, 0 at its middle)."""
        tip = _pose_of(env, self.peg) @ np.array([-self.PEG_HALF[0], 0, 0, 1])
        return (np.linalg.inv(_pose_of(env, self.socket)) @ tip)[:3]

    def _aloft(self, env, body) -> bool:
        return not env.in_contact(body, self.table) and env.object_pose(body)[0][2] > TABLE_HEIGHT + 0.06

    def stage_done(self, env, k):
        held = env.touching("left", self.socket) and env.touching("right", self.peg)
        if k == 0:
            return held
        if k == 1:
            return held and self._aloft(env, self.socket) and self._aloft(env, self.peg)
        tip = self._peg_tip_in_socket(env)
        in_line = abs(tip[1]) < self.SOCKET_IN and abs(tip[2]) < self.SOCKET_IN
        if k == 2:
            return held and in_line and tip[0] < self.SOCKET_LEN / 2 + 0.03
        return in_line and tip[0] < self.SOCKET_LEN / 2 - 0.03 and not env.in_contact(self.peg, self.table)

    def expert(self, env):
        hands = Hands(env)
        T_peg, T_sock = _pose_of(env, self.peg), _pose_of(env, self.socket)
        grip_z = 0.031 - self.PEG_HALF[2]   # finger tips just above the table
        peg_grasp = T_peg[:3, 3] + T_peg[:3, :3] @ [0.03, 0, 0] + [0, 0, grip_z]
        sock_grasp = T_sock[:3, 3] + [0, 0, 0.031 - self.SOCKET_OUT]
        ryaw, lyaw = _yaw_of(T_peg[:3, :3]), _yaw_of(T_sock[:3, :3])
        yield from hands.move(50, right=pose_matrix(peg_grasp + [0, 0, 0.1], down_grasp(ryaw)),
                              left=pose_matrix(sock_grasp + [0, 0, 0.1], down_grasp(lyaw)))
        yield from hands.move(30, right=pose_matrix(peg_grasp, down_grasp(ryaw)),
                              left=pose_matrix(sock_grasp, down_grasp(lyaw)), cartesian=True)
        yield from hands.move(20, grip={"left": -0.1, "right": -0.1})
        yield from hands.wait(5)
        meet = np.array([-0.06, 0.0, TABLE_HEIGHT + 0.20])
        yield from hands.move(60, left=pose_matrix(meet, down_grasp(0.0)),
                              right=pose_matrix(meet + [0.25, 0, 0], down_grasp(0.0)))

        def peg_error(depth: float):
            """Where the right hand should move so the peg's tip is `depth` inside the socket, on its axis."""
            def error():
                T_s, T_p, T_h = _pose_of(env, self.socket), _pose_of(env, self.peg), env.tcp_pose("right")
                T_des = T_s @ pose_matrix([self.SOCKET_LEN / 2 - depth + self.PEG_HALF[0], 0, 0], np.eye(3))
                T_hand = T_des @ np.linalg.inv(T_p) @ T_h   # the grasp, as it is now, carried to the goal
                return (T_hand - T_h)[:3, 3], _rotvec(T_hand[:3, :3] @ T_h[:3, :3].T)
            return error

        align = peg_error(-0.02)
        for _ in range(80):  # line up in front of the mouth, until within 2 mm
            yield from hands.servo(1, "right", align)
            if self.stage_done(env, 2) and np.linalg.norm(align()[0]) < 0.002:
                break
        for depth in np.linspace(-0.02, 0.05, 50):
            yield from hands.servo(1, "right", peg_error(depth))
        yield from hands.servo(20, "right", peg_error(0.05))


def _planar(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    return pose_matrix([x, y, z], rot_z(yaw))


def _base_goal(T_target: np.ndarray, offset) -> tuple[float, float, float]:
    """Base pose (x, y, yaw) that puts `T_target`'s origin at `offset` (x, y) in the base frame, facing
    along the target's x axis."""
    yaw = _yaw_of(T_target[:3, :3])
    p = T_target[:3, 3] - rot_z(yaw)[:3, :2] @ np.asarray(offset)
    return float(p[0]), float(p[1]), yaw


MOBILE_TABLE_HEIGHT = 0.70


class MobileHandover(Task):
    name = "mobile_handover"
    layout = "mobile"
    stages = ("navigate", "grasp", "handover", "place")
    episode_len = 900   # the slowest parks take the expert about 800 steps
    description = ("drive to a table at a random pose; the right arm picks the cube up and hands it to the left "
                   "arm, which sets it down on the green pad")

    def build(self, env, rng):
        self.base_start = (0.0, 0.0, rng.uniform(-0.3, 0.3))
        tx, ty, tyaw = rng.uniform(1.45, 1.75), rng.uniform(-0.3, 0.3), rng.uniform(-0.35, 0.35)
        self.T_table = _planar(tx, ty, tyaw)
        depth, width, h = 0.5, 0.9, MOBILE_TABLE_HEIGHT
        self.table = env.add_box([depth / 2, width / 2, h / 2], [tx, ty, h / 2], tyaw, color=(0.55, 0.38, 0.22, 1))
        self.half = 0.02
        # cube and pad in the table's frame, near its edge that faces the robot (the table's -x side)
        cube = np.array([-depth / 2 + rng.uniform(0.09, 0.15), rng.uniform(-0.25, -0.05)])
        self.pad_xy = np.array([-depth / 2 + rng.uniform(0.10, 0.15), rng.uniform(0.18, 0.28)])
        cw = (self.T_table @ [*cube, 0, 1])[:3]
        self.cube = env.add_box([self.half] * 3, [cw[0], cw[1], h + self.half], tyaw + rng.uniform(-0.4, 0.4),
                                mass=0.05, color=(0.85, 0.1, 0.1, 1))
        pw = (self.T_table @ [*self.pad_xy, 0, 1])[:3]
        self.pad = env.add_box([0.04, 0.04, 0.0015], [pw[0], pw[1], h + 0.0015], tyaw, color=(0.1, 0.7, 0.2, 1))
        pb.setCollisionFilterGroupMask(self.pad, -1, 0, 0, physicsClientId=env.client)  # a mark, not an obstacle
        self.park_error = park_error(rng, env.park_bound)
        self.park_push = park_push(rng, env.push_bound)
        self.drive_pushes = drive_pushes(rng, env.drive_push_bound)

    def _cube_in(self, env: SimEnv, T: np.ndarray) -> np.ndarray:
        """The cube's position in the frame T."""
        return (np.linalg.inv(T) @ [*env.object_pose(self.cube)[0], 1])[:3]

    def stage_done(self, env, k):
        lifted = not env.in_contact(self.cube, self.table)
        if k == 0:  # the cube is within the right arm's grasping zone
            c = self._cube_in(env, env.arm_base("right"))
            return 0.22 < c[0] < 0.5 and abs(c[1]) < 0.2
        if k == 1:
            return env.touching("right", self.cube) and lifted
        if k == 2:
            return env.touching("left", self.cube) and not env.finger_contact("right", self.cube) and lifted
        c = self._cube_in(env, self.T_table)
        on_pad = np.linalg.norm(c[:2] - self.pad_xy) < 0.04 and abs(c[2] - MOBILE_TABLE_HEIGHT - self.half) < 0.01
        return on_pad and not env.finger_contact("left", self.cube) and not env.finger_contact("right", self.cube)

    def park_goal(self, env):
        """With the cube in front of the right arm, slightly inside it."""
        T_cube_on_table = pose_matrix(env.object_pose(self.cube)[0], self.T_table[:3, :3])
        return _base_goal(T_cube_on_table, (0.50, -0.24))

    def expert(self, env):
        hands = Hands(env)
        yield from drive_to(env, hands, _parked(self.park_goal(env), self.park_error), push=self.park_push,
                            disturb=self.drive_pushes)
        pos, R = env.object_pose(self.cube)
        yaw = (_yaw_of(R) + math.pi / 4) % (math.pi / 2) - math.pi / 4
        grasp_z = 0.031 - self.half
        yield from hands.move(45, right=pose_matrix(pos + [0, 0, 0.10], down_grasp(yaw)))
        yield from hands.move(30, right=pose_matrix(pos + [0, 0, grasp_z], down_grasp(yaw)), cartesian=True)
        yield from hands.move(20, grip={"right": -0.1})
        yield from hands.wait(5)
        yield from hands.move(25, right=pose_matrix(pos + [0, 0, 0.08], down_grasp(yaw)), cartesian=True)
        # hand over in front of the robot: right hand turns to point left, holding the cube by its x faces
        T_base = env.link_pose("base_link")
        Rb = T_base[:3, :3]
        meet = (T_base @ [0.48, -0.02, MOBILE_TABLE_HEIGHT + 0.25, 1])[:3]
        right_meet = grasp_frame(Rb @ [0, 1, 0], Rb @ [1, 0, 0])
        left_ready = pose_matrix(meet + Rb @ [0, 0, 0.12], grasp_frame([0, 0, -1], Rb @ [0, 1, 0]))
        yield from hands.move(60, right=pose_matrix(meet, right_meet), left=left_ready)
        cube_now = lambda: pose_matrix(env.object_pose(self.cube)[0] + [0, 0, 0.003],  # noqa: E731
                                       grasp_frame([0, 0, -1], Rb @ [0, 1, 0]))
        yield from hands.move(35, left=cube_now)
        yield from hands.move(20, grip={"left": -0.1})
        yield from hands.wait(5)
        yield from hands.move(15, grip={"right": 1.0})
        yield from hands.move(30, right=pose_matrix(meet + Rb @ [-0.02, -0.12, -0.02], right_meet), cartesian=True)
        pad = (self.T_table @ [*self.pad_xy, MOBILE_TABLE_HEIGHT + self.half + 0.003, 1])[:3]
        down = grasp_frame([0, 0, -1], Rb @ [0, 1, 0])
        yield from hands.move(50, left=pose_matrix(pad + [0, 0, 0.08], down),
                              right=pose_matrix(meet + Rb @ [-0.15, -0.2, 0], right_meet))
        yield from hands.move(30, left=pose_matrix(pad, down), cartesian=True)
        yield from hands.move(15, grip={"left": 1.0})
        yield from hands.move(30, left=pose_matrix(pad + [0, 0, 0.12], down), cartesian=True)
        yield from hands.wait(20)


class OpenDrawer(Task):
    name = "open_drawer"
    layout = "mobile"
    stages = ("navigate", "grasp", "open", "release")
    episode_len = 700
    description = ("drive up to a cabinet at a random pose, grasp both handles of its heavy drawer and open it "
                   "by backing up while holding on")

    OPEN = 0.25        # m the drawer must come out
    WIDTH, DEPTH, HEIGHT = 0.7, 0.45, 0.85      # cabinet
    HANDLE_Y, HANDLE_Z, STANDOFF = 0.2, 0.74, 0.065   # handles in the drawer front's frame

    def build(self, env, rng):
        c = env.client
        self.base_start = (0.0, 0.0, rng.uniform(-0.3, 0.3))
        # the cabinet's front faces the robot: its x axis points out of the front, toward the start
        cx, cy = rng.uniform(1.6, 1.9), rng.uniform(-0.3, 0.3)
        cyaw = math.pi + rng.uniform(-0.35, 0.35)
        self.friction = rng.uniform(10.0, 20.0)    # N the drawer's slides resist with
        W, D, H = self.WIDTH, self.DEPTH, self.HEIGHT
        box = lambda half, rgba: (pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c),  # noqa: E731
                                  pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba,
                                                       physicsClientId=c))
        body_col, body_vis = box([D / 2, W / 2, H / 2], [0.85, 0.85, 0.8, 1])
        # the drawer: front panel plus two handles on standoffs, one compound shape
        hz = self.HANDLE_Z - (H - 0.11)  # handle height relative to the drawer front's centre
        halves = [[0.01, W / 2 - 0.02, 0.09], [0.011, 0.05, 0.011], [0.011, 0.05, 0.011],
                  [self.STANDOFF / 2, 0.008, 0.008], [self.STANDOFF / 2, 0.008, 0.008],
                  [self.STANDOFF / 2, 0.008, 0.008], [self.STANDOFF / 2, 0.008, 0.008]]
        offs = [[0, 0, 0], [self.STANDOFF, self.HANDLE_Y, hz], [self.STANDOFF, -self.HANDLE_Y, hz]]
        for y in (self.HANDLE_Y, -self.HANDLE_Y):
            offs += [[self.STANDOFF / 2, y + 0.04, hz], [self.STANDOFF / 2, y - 0.04, hz]]
        colors = [[0.6, 0.42, 0.25, 1]] + [[0.15, 0.15, 0.15, 1]] * 6
        d_col = pb.createCollisionShapeArray([pb.GEOM_BOX] * 7, halfExtents=halves, collisionFramePositions=offs,
                                             physicsClientId=c)
        d_vis = pb.createVisualShapeArray([pb.GEOM_BOX] * 7, halfExtents=halves, visualFramePositions=offs,
                                          rgbaColors=colors, physicsClientId=c)
        self.cabinet = pb.createMultiBody(
            0, body_col, body_vis, basePosition=[cx, cy, H / 2],
            baseOrientation=pb.getQuaternionFromEuler([0, 0, cyaw]),
            linkMasses=[3.0], linkCollisionShapeIndices=[d_col], linkVisualShapeIndices=[d_vis],
            linkPositions=[[D / 2 + 0.01, 0, H / 2 - 0.11]], linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0], linkJointTypes=[pb.JOINT_PRISMATIC], linkJointAxis=[[1, 0, 0]],
            physicsClientId=c)
        pb.changeDynamics(self.cabinet, 0, jointLowerLimit=0.0, jointUpperLimit=0.38, lateralFriction=1.0,
                          physicsClientId=c)
        # Coulomb friction of the slides: a velocity motor that holds still with a bounded force
        pb.setJointMotorControl2(self.cabinet, 0, pb.VELOCITY_CONTROL, targetVelocity=0, force=self.friction,
                                 physicsClientId=c)
        self.T_cab = _planar(cx, cy, cyaw)
        self.park_error = park_error(rng, env.park_bound)
        self.park_push = park_push(rng, env.push_bound)
        self.drive_pushes = drive_pushes(rng, env.drive_push_bound)

    def opening(self, env) -> float:
        return pb.getJointState(self.cabinet, 0, physicsClientId=env.client)[0]

    def handle(self, env, side: str) -> np.ndarray:
        """World position of a handle's grip point. The robot's left hand takes the handle on its left."""
        st = pb.getLinkState(self.cabinet, 0, computeForwardKinematics=1, physicsClientId=env.client)
        T = pose_matrix(st[4], np.array(pb.getMatrixFromQuaternion(st[5])).reshape(3, 3))
        y = -self.HANDLE_Y if side == "left" else self.HANDLE_Y   # the cabinet faces the robot: sides swap
        return (T @ [self.STANDOFF, y, self.HANDLE_Z - (self.HEIGHT - 0.11), 1])[:3]

    def _holding(self, env, side) -> bool:
        return env.touching(side, self.cabinet, 0)

    def stage_done(self, env, k):
        if k == 0:
            return all(np.linalg.norm((np.linalg.inv(env.arm_base(s)) @ [*self.handle(env, s), 1])[:2]) < 0.48
                       for s in ("left", "right"))
        if k == 1:
            return self._holding(env, "left") and self._holding(env, "right")
        if k == 2:
            return self.opening(env) > self.OPEN and (self._holding(env, "left") or self._holding(env, "right"))
        return (self.opening(env) > self.OPEN and not env.finger_contact("left", self.cabinet, 0)
                and not env.finger_contact("right", self.cabinet, 0))

    def park_goal(self, env):
        """Square in front of the cabinet, facing into it, its front 0.62 m ahead."""
        front = self.T_cab @ pose_matrix([self.DEPTH / 2, 0, 0], rot_z(math.pi))
        return _base_goal(front, (0.62, 0.0))

    def expert(self, env):
        hands = Hands(env)
        yield from drive_to(env, hands, _parked(self.park_goal(env), self.park_error), push=self.park_push,
                            disturb=self.drive_pushes)
        Rb = env.link_pose("base_link")[:3, :3]
        down = grasp_frame([0, 0, -1], Rb @ [1, 0, 0])  # fingers close front-to-back around the bar
        pre = {s: pose_matrix(self.handle(env, s) + [0, 0, 0.1], down) for s in ("left", "right")}
        yield from hands.move(50, **pre)
        at = {s: pose_matrix(self.handle(env, s) + [0, 0, 0.004], down) for s in ("left", "right")}
        yield from hands.move(30, cartesian=True, **at)
        yield from hands.move(20, grip={"left": -0.1, "right": -0.1})
        yield from hands.wait(5)
        # back up, holding on: arms keep their joint targets, the base steers to stay square to the cabinet
        cab_yaw = _yaw_of(self.T_cab[:3, :3])
        for _ in range(300):
            if self.opening(env) > self.OPEN + 0.05:
                break
            x, y, yaw = env.base_pose()
            heading_err = _wrap(cab_yaw + math.pi - yaw)
            yield hands.hold(base=(-0.12, float(np.clip(1.5 * heading_err, -0.3, 0.3))))
        yield from hands.settle()
        yield from hands.move(15, grip={"left": 1.0, "right": 1.0})
        up = {s: pose_matrix(hands.pose[s][:3, 3] + [0, 0, 0.12], hands.pose[s][:3, :3]) for s in ("left", "right")}
        yield from hands.move(30, cartesian=True, **up)
        yield from hands.wait(10)


TASKS: dict[str, type[Task]] = {t.name: t for t in (TransferCube, Insertion, MobileHandover, OpenDrawer)}


# ----------------------------------------------------------------------------------------------------------------
# Open-loop replay, and the command line

def replay(env: SimEnv, actions: np.ndarray, seed: int, noise_seed: int | None = None,
           bare: bool = False) -> np.ndarray:
    """Run recorded actions open loop from the recorded scene; returns the right hand's path (T+1, 3).

    With the same noise seed (or base noise off) this reproduces the recording; with another the base errs
    differently and the hands end up elsewhere, as when a demonstration is replayed on the real robot.
    `bare` moves the task's objects far out of the way, for base-only tests on an empty floor.
    """
    env.reset(seed=seed, noise_seed=noise_seed)
    if bare:
        for i in range(pb.getNumBodies(physicsClientId=env.client)):
            uid = pb.getBodyUniqueId(i, physicsClientId=env.client)
            if uid not in (env.robot, env.floor):
                pb.resetBasePositionAndOrientation(uid, [50.0 + 5 * i, 50.0, 1.0], [0, 0, 0, 1],
                                                   physicsClientId=env.client)
    path = [env.tcp_pose("right")[:3, 3]]
    for a in actions:
        env.step(a)
        path.append(env.tcp_pose("right")[:3, 3])
    return np.array(path)


LAYOUT_LEVER = 0.1  # m: an object's yaw counts as the ends of a lever this long, so 0.1 rad weighs as 1 cm


def object_layout(env: SimEnv, seed: int) -> np.ndarray:
    """Where scene `seed` puts its objects: (x, y) and the yaw, as (cos, sin) times LAYOUT_LEVER, of every body
    but the robot and the floor. What a blind baseline knows of a scene (evaluate.py --nearest)."""
    env.reset(seed=seed)
    layout = []
    for i in range(pb.getNumBodies(physicsClientId=env.client)):
        uid = pb.getBodyUniqueId(i, physicsClientId=env.client)
        if uid not in (env.robot, env.floor):
            pos, orn = pb.getBasePositionAndOrientation(uid, physicsClientId=env.client)
            yaw = pb.getEulerFromQuaternion(orn)[2]
            layout += [pos[0], pos[1], LAYOUT_LEVER * math.cos(yaw), LAYOUT_LEVER * math.sin(yaw)]
    return np.array(layout)


def turn_actions(radius: float = 1.0, speed: float = 0.5, angle: float = math.pi) -> np.ndarray:
    """Base commands for a turn of `angle` on a circle of `radius` (the paper's replay test), arms still,
    with half-second ramps at both ends."""
    ramp = int(0.5 / DT)
    cruise = int(round((angle * radius / speed - 0.5) / DT))  # the ramps together cover 0.5 s of cruise
    profile = np.concatenate([np.linspace(0, 1, ramp), np.ones(cruise), np.linspace(1, 0, ramp), np.zeros(25)])
    arms = np.concatenate([START_ARM_POSE, [1.0], START_ARM_POSE, [1.0]])
    return np.array([np.concatenate([arms, [speed * s, speed / radius * s]]) for s in profile])


def show_cameras(layout: str) -> tuple[str, ...]:
    """The cameras a layout's data has: static ALOHA adds cam_low below the table's front edge."""
    return CAMERA_NAMES + (("cam_low",) if layout == "static" else ())


def expert_strip(task: str, seed: int = 0, image_size: tuple[int, int] = (120, 160)) -> np.ndarray:
    """An RGB picture of a task: a row each for the start, the middle and the end of an expert run, each the
    outside view beside every camera of the layout (scaled to its height), with the step and the sub-task."""
    import cv2  # here: only this picture needs it

    env = SimEnv(task, image_size=image_size, cameras=show_cameras(TASKS[task].layout))
    try:
        obs, rows = env.reset(seed=seed), []
        shown = (0, env.episode_len // 2, env.episode_len)
        for t in range(env.episode_len + 1):
            if t > 0:
                obs = env.step(env.expert())
            if t not in shown:
                continue
            outside = env.outside_view()
            h = outside.shape[0]
            panels = [outside] + [cv2.resize(obs["images"][cam], (round(h * image_size[1] / image_size[0]), h),
                                             interpolation=cv2.INTER_NEAREST) for cam in env.camera_names]
            for panel, name in zip(panels, ("outside", *env.camera_names), strict=True):
                for colour, width in (((0, 0, 0), 3), ((255, 255, 0), 1)):
                    cv2.putText(panel, name, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, width, cv2.LINE_AA)
            row = np.hstack(panels)
            stage = env.task.stages[obs["stage"]] if obs["stage"] < len(env.task.stages) else "done"
            bar = np.zeros((22, row.shape[1], 3), dtype=np.uint8)
            cv2.putText(bar, f"{task}, seed {seed}: step {t}, {stage}" + (", success" if obs["success"] else ""),
                        (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
            rows.append(np.vstack([bar, row]))
        return np.vstack(rows)
    finally:
        env.close()


def write_png(rgb: np.ndarray, out: Path) -> Path:
    """Write an RGB image as a PNG, whole or not at all (a temporary file beside it, then renamed)."""
    import cv2

    ok, data = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise ValueError(f"{out}: the image could not be encoded as PNG")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_bytes(data.tobytes())
    os.replace(tmp, out)
    return out


def _expert_stats(task: str, seeds: range, cameras: tuple[str, ...], image_size) -> dict:
    env = SimEnv(task, image_size=image_size, cameras=cameras)
    reached = np.zeros(len(env.task.stages), dtype=int)
    ok, steps, t0 = 0, 0, time.perf_counter()
    bar = tqdm(seeds, desc=task, unit="scene", leave=False)
    for seed in bar:
        env.reset(seed=seed)
        for _ in range(env.episode_len):
            env.step(env.expert())
        steps += env.episode_len
        reached[:env.stage] += 1
        ok += env.success
        bar.set_postfix(success=ok, refresh=False)
    bar.close()
    env.close()
    return {"task": task, "episodes": len(seeds), "success": ok, "stages": dict(zip(env.task.stages,
            reached.tolist(), strict=True)), "ms_per_step": 1000 * (time.perf_counter() - t0) / steps}


def build_parser() -> argparse.ArgumentParser:
    """The command line: one subcommand per diagnosis, every flag with its help."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True, help="what to show")
    p = sub.add_parser("list", help="tasks, their layout, stages and episode length")
    p.add_argument("--json", action="store_true", help="print the tasks as JSON")
    p = sub.add_parser("expert", help="success of the scripted expert over seeds (stage by stage)")
    p.add_argument("--task", default="all", help="a task, or all of them (default: %(default)s)")
    p.add_argument("--trials", type=cli.at_least(1), default=50, help="scenes to run, one seed each (default: "
                                                                      "%(default)s)")
    p.add_argument("--seed", type=int, default=0, help="first scene seed (default: %(default)s)")
    p.add_argument("--render", action="store_true", help="render the three cameras (to time a full step)")
    p.add_argument("--image-size", type=cli.at_least(1), nargs=2, default=(120, 160), metavar=("H", "W"),
                   help="camera resolution with --render (default: 120 160)")
    p = sub.add_parser("show", help="a PNG strip of the outside view and every camera at the start, middle and "
                                    "end of an expert run")
    p.add_argument("--task", required=True, help="the task")
    p.add_argument("--seed", type=int, default=0, help="scene seed (default: %(default)s)")
    p.add_argument("--image-size", type=cli.at_least(1), nargs=2, default=(120, 160), metavar=("H", "W"),
                   help="camera resolution (default: 120 160)")
    p.add_argument("--out", metavar="FILE", help="the PNG (default: docs/tasks/TASK.png)")
    p = sub.add_parser("drift", help="open-loop replay error after a 180-degree, 1 m radius turn of the base")
    p.add_argument("--replays", type=cli.at_least(1), default=20, help="replays, each with other base noise "
                                                                       "(default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="scene seed of the turn (default: %(default)s)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    if args.cmd == "list":
        rows = [{"task": t.name, "layout": t.layout, "stages": list(t.stages), "episode_len": t.episode_len,
                 "description": t.description} for t in TASKS.values()]
        if args.json:
            print(json.dumps(rows, indent=2))
        else:
            for r in rows:
                print(f"{r['task']:<16} {r['layout']:<7} {r['episode_len']:>4} steps   "
                      f"{' > '.join(r['stages'])}\n{'':<16} {r['description']}")
        return 0
    if args.cmd == "expert":
        names = list(TASKS) if args.task == "all" else [args.task]
        for name in names:
            if name not in TASKS:
                print(f"error: unknown task {name!r}: expected one of {', '.join(TASKS)}", file=sys.stderr)
                return 2
        cams = CAMERA_NAMES if args.render else ()
        for name in names:
            r = _expert_stats(name, range(args.seed, args.seed + args.trials), cams, tuple(args.image_size))
            stages = "  ".join(f"{k} {v}/{r['episodes']}" for k, v in r["stages"].items())
            print(f"{name:<16} success {r['success']}/{r['episodes']}   {stages}   "
                  f"{r['ms_per_step']:.1f} ms/step{' with cameras' if args.render else ''}")
        return 0
    if args.cmd == "show":
        if args.task not in TASKS:
            print(f"error: unknown task {args.task!r}: expected one of {', '.join(TASKS)}", file=sys.stderr)
            return 2
        out = write_png(expert_strip(args.task, args.seed, tuple(args.image_size)),
                        Path(args.out or f"docs/tasks/{args.task}.png"))
        print(f"wrote {out}")
        return 0
    # drift: record the turn once, replay it with other base noise, compare where the right hand ends up
    env = SimEnv("open_drawer", cameras=())
    actions = turn_actions()
    ref = replay(env, actions, args.seed, noise_seed=0, bare=True)[-1]
    ends = np.array([replay(env, actions, args.seed, noise_seed=1 + i, bare=True)[-1]
                     for i in range(args.replays)])
    err = np.linalg.norm((ends - ref)[:, :2], axis=1)
    quiet = SimEnv("open_drawer", cameras=(), base=BaseModel(noise=False))
    same = np.linalg.norm(replay(quiet, actions, args.seed, bare=True)[-1]
                          - replay(quiet, actions, args.seed, bare=True)[-1])
    env.close()
    quiet.close()
    print(f"180-degree turn, 1 m radius, {len(actions)} steps: right hand's end off the recording by "
          f"{100 * err.mean():.1f} cm on average (min {100 * err.min():.1f}, max {100 * err.max():.1f}) "
          f"over {args.replays} replays; with base noise off a replay reproduces it to {100 * same:.4f} cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
