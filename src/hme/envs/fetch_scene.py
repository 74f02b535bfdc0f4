"""The N-block Fetch Manipulate scene, composed in code with ``mujoco.MjSpec``.

The robot is the Fetch of OpenAI's gym robotics, as shipped by the installed ``gymnasium-robotics``
package (``gymnasium_robotics/envs/assets/fetch/{robot,shared}.xml`` and the meshes under
``assets/stls/fetch``; Copyright (c) 2022 Farama Foundation, MIT licence; the Fetch model is based
on the models provided by Fetch Robotics and was adapted by OpenAI). The assets are read in place,
never copied. Around the robot this module adds what the authors' ``stack5.xml`` holds
(docs/authors_code.md §1.1): a table at (1.3, 0.75, 0.2) with half-sizes (0.25, 0.35, 0.2), N cubes
of 5 cm and mass 2 on free joints (damping 0.01, condim 3, one site at each centre), the two finger
position actuators (kp 30000, ctrlrange [0, 0.2]) and a 2 ms timestep.

Two edits make mujoco 4.0 reproduce the authors' mujoco_py 2.1 dynamics:

* **Unlimited arm joints.** Before MuJoCo 2.2.2 a joint with a ``range`` but no ``limited`` was
  unlimited; since 3.0 it is limited (``autolimits``). The authors ran with the 7 joints of
  :data:`UNLIMITED_JOINTS` unlimited. Limited, the torso starts below its range (qpos 0 < 0.0386)
  and creeps up ~1.3 cm per 100 steps, and the arm hits limits it never hit in their runs
  (docs/fetch_manipulate.md, "Physics choices"). gymnasium-robotics marks them ``limited="true"``; we set
  them unlimited.
* **Mocap weld pose.** The weld's ``relpose`` is set to the identity in the spec, which puts
  relpos = 0 and relquat = (1, 0, 0, 0) in ``eq_data[i, 3:10]`` of the (now 12-wide) row, as the
  authors' ``reset_mocap_welds`` did in the 7-wide row of MuJoCo 2.1. Done in the spec, it survives
  ``mj_setConst`` (which recomputes welds without an explicit relpose).
"""

from __future__ import annotations

import copy
import importlib.util
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import mujoco
import numpy as np

from hme.semantics.layout import check_n_blocks

TIMESTEP = 0.002
N_SUBSTEPS = 20
"""Physics substeps per env step: one env step is 20 x 2 ms = 40 ms."""

TABLE_POS = (1.3, 0.75, 0.2)
TABLE_HALF_SIZE = (0.25, 0.35, 0.2)
BLOCK_HALF_SIZE = 0.025
BLOCK_MASS = 2.0
BLOCK_DAMPING = 0.01
BLOCK_REST_Z = 0.425
"""Height of a block centre resting on the table (table top 0.40 + half-size)."""

FINGER_KP = 30000.0
FINGER_CTRLRANGE = (0.0, 0.2)

INITIAL_SLIDES = {"robot0:slide0": 0.405, "robot0:slide1": 0.48, "robot0:slide2": 0.0}
"""The authors' initial robot qpos (env/envs.py)."""
GRIPPER_SETUP_OFFSET = np.array([-0.498, 0.005, -0.431 + 0.2])
"""Mocap target relative to the initial grip site during setup (gripper_extra_height 0.2)."""
GRIPPER_ROTATION = np.array([1.0, 0.0, 1.0, 0.0])
"""The fixed end-effector rotation of the authors' code (a quaternion, also used as a delta)."""
SETUP_STEPS = 10
"""Env steps of 20 substeps run during setup to bring the gripper above the table."""
OPEN_FINGER_QPOS = 0.05
"""Finger joint position of a fully open gripper (the joints' upper limit): 10 cm between the fingers."""
LOWERING_STEPS = 20
"""Env steps of 20 substeps that bring the gripper from its initial pose down to a block's height."""
GRASP_HEIGHT_LIMIT = 0.1
"""Highest grip site above a resting block's centre that a grasp start may put the open fingers at (the
initial pose is 0.11 m above it)."""
GRIP_HEIGHT_LIMIT = 0.15
"""Highest grip site above a resting block's centre that any start may move the gripper to (a block held
over a stack of two with a gap under it)."""

UNLIMITED_JOINTS = (
    "robot0:torso_lift_joint",
    "robot0:head_pan_joint",
    "robot0:head_tilt_joint",
    "robot0:shoulder_pan_joint",
    "robot0:shoulder_lift_joint",
    "robot0:elbow_flex_joint",
    "robot0:wrist_flex_joint",
)
"""Joints that have a ``range`` but were unlimited in the authors' MuJoCo 2.1 runs."""

BLOCK_COLORS = (
    (0.85, 0.15, 0.15, 1.0),  # red
    (0.15, 0.7, 0.25, 1.0),  # green
    (0.15, 0.35, 0.9, 1.0),  # blue
    (1.0, 0.6, 0.1, 1.0),  # orange
    (0.95, 0.45, 0.75, 1.0),  # pink
)

OFFSCREEN_SIZE = 1024
"""Largest offscreen frame side the compiled model allows (MuJoCo's default is 640 x 480)."""

VIEWER_CAMERA = {"distance": 2.5, "azimuth": 132.0, "elevation": -14.0}
"""The authors' viewer camera, looking at the gripper link (``_viewer_setup``)."""


def fetch_assets_dir() -> Path:
    """Directory of the installed gymnasium-robotics assets (without importing that package).

    Importing ``gymnasium_robotics`` registers its own environments and prints warnings; only its
    files are needed, so the package is located through its import spec.
    """
    found = importlib.util.find_spec("gymnasium_robotics")
    if found is None or not found.submodule_search_locations:
        raise ModuleNotFoundError(
            "the Fetch robot assets come from the 'gymnasium-robotics' package: "
            "pip install gymnasium-robotics"
        )
    assets = Path(next(iter(found.submodule_search_locations))) / "envs" / "assets"
    robot = assets / "fetch" / "robot.xml"
    if not robot.is_file():
        raise FileNotFoundError(f"gymnasium-robotics is installed but has no Fetch robot at {robot}")
    return assets


def _robot_xml(assets: Path) -> str:
    """A world holding gymnasium-robotics' Fetch robot, its materials, meshes and weld."""
    fetch = assets / "fetch"
    return f"""<mujoco model="hme_fetch_manipulate">
  <compiler angle="radian" coordinate="local" meshdir="{assets / "stls" / "fetch"}"
            texturedir="{assets / "textures"}"/>
  <option timestep="{TIMESTEP}"><flag warmstart="enable"/></option>
  <include file="{fetch / "shared.xml"}"/>
  <worldbody><include file="{fetch / "robot.xml"}"/></worldbody>
</mujoco>"""


def build_spec(n_blocks: int) -> mujoco.MjSpec:
    """The editable spec of the scene with ``n_blocks`` cubes (2..5)."""
    n = check_n_blocks(n_blocks)
    spec = mujoco.MjSpec.from_string(_robot_xml(fetch_assets_dir()))
    spec.option.timestep = TIMESTEP
    spec.visual.global_.offwidth = OFFSCREEN_SIZE
    spec.visual.global_.offheight = OFFSCREEN_SIZE

    for name in UNLIMITED_JOINTS:
        spec.joint(name).limited = mujoco.mjtLimited.mjLIMITED_FALSE

    (weld,) = (eq for eq in spec.equalities if eq.type == mujoco.mjtEq.mjEQ_WELD)
    data = np.array(weld.data, dtype=np.float64)
    data[3:10] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)  # relpos 0, relquat identity
    weld.data = data

    world = spec.worldbody
    world.add_geom(
        name="floor0",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=(0.8, 0.75, 0.0),
        size=(0.85, 0.7, 1.0),
        condim=3,
        material="floor_mat",
    )
    table = world.add_body(name="table0", pos=TABLE_POS)
    table.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=TABLE_HALF_SIZE, mass=2000.0, material="table_mat")

    half = BLOCK_HALF_SIZE
    for i in range(n):
        # Parked in a row at the far edge of the table; every reset places the blocks anew.
        block = world.add_body(name=f"object{i}", pos=(1.5, 0.5 + 0.1 * i, BLOCK_REST_Z))
        block.add_joint(name=f"object{i}:joint", type=mujoco.mjtJoint.mjJNT_FREE, damping=BLOCK_DAMPING)
        block.add_geom(
            name=f"object{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=(half, half, half),
            condim=3,
            mass=BLOCK_MASS,
            rgba=BLOCK_COLORS[i],
        )
        block.add_site(
            name=f"object{i}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=(0.02, 0.02, 0.02),
            rgba=(1.0, 0.0, 0.0, 0.0),
        )

    world.add_light(
        name="light0",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=(0.0, 0.0, 4.0),
        dir=(0.0, 0.0, -1.0),
        ambient=(0.2, 0.2, 0.2),
        diffuse=(0.8, 0.8, 0.8),
        specular=(0.3, 0.3, 0.3),
        castshadow=False,
    )
    for side in ("l", "r"):
        joint = f"robot0:{side}_gripper_finger_joint"
        spec.add_actuator(
            name=joint,
            target=joint,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gaintype=mujoco.mjtGain.mjGAIN_FIXED,
            gainprm=[FINGER_KP] + [0.0] * 9,
            biastype=mujoco.mjtBias.mjBIAS_AFFINE,
            biasprm=[0.0, -FINGER_KP] + [0.0] * 8,
            ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            ctrlrange=FINGER_CTRLRANGE,
        )
    return spec


@dataclass(frozen=True)
class SceneIds:
    """Indices into a compiled scene, resolved once (never looked up by name per step)."""

    n_blocks: int
    grip_site: int
    gripper_body: int
    mocap: int
    block_sites: np.ndarray
    """(N,) site ids of the block centres."""
    block_bodies: np.ndarray
    block_qpos: np.ndarray
    """(N, 7) qpos indices of the block free joints (position, quaternion)."""
    block_dof: np.ndarray
    """(N, 6) dof indices of the block free joints (linear, angular in the body frame)."""
    finger_qpos: np.ndarray
    """(2,) qpos indices of the fingers in the authors' observation order (right, left)."""
    finger_dof: np.ndarray
    actuator_finger_qpos: np.ndarray
    """(nu,) qpos index each finger actuator drives (its target is set relative to it)."""
    grip_chain_joints: np.ndarray
    """Joints between the world and the grip site (all single-dof hinges or slides)."""
    grip_chain_dof: np.ndarray
    grip_chain_hinge: np.ndarray
    """(n_chain,) bool: hinge (True) or slide (False)."""


def scene_ids(model: mujoco.MjModel, n_blocks: int) -> SceneIds:
    """Resolve every index the env needs from a compiled scene with ``n_blocks`` blocks."""

    def joint_id(name: str) -> int:
        result: int = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        return result

    grip_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
    gripper_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot0:gripper_link")
    block_joints = [joint_id(f"object{i}:joint") for i in range(n_blocks)]
    fingers = [joint_id("robot0:r_gripper_finger_joint"), joint_id("robot0:l_gripper_finger_joint")]

    joints: list[int] = []
    body = int(model.site_bodyid[grip_site])
    while body > 0:
        start, count = model.body_jntadr[body], model.body_jntnum[body]
        joints.extend(range(start + count - 1, start - 1, -1))
        body = int(model.body_parentid[body])
    chain = np.array(joints[::-1], dtype=np.int64)
    kinds = model.jnt_type[chain]
    if not np.all((kinds == mujoco.mjtJoint.mjJNT_HINGE) | (kinds == mujoco.mjtJoint.mjJNT_SLIDE)):
        raise ValueError("the grip site's kinematic chain must consist of hinge and slide joints")

    return SceneIds(
        n_blocks=n_blocks,
        grip_site=grip_site,
        gripper_body=gripper_body,
        mocap=int(model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot0:mocap")]),
        block_sites=np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"object{i}") for i in range(n_blocks)]
        ),
        block_bodies=np.array([model.jnt_bodyid[j] for j in block_joints]),
        block_qpos=np.array([model.jnt_qposadr[j] + np.arange(7) for j in block_joints]),
        block_dof=np.array([model.jnt_dofadr[j] + np.arange(6) for j in block_joints]),
        finger_qpos=np.array([model.jnt_qposadr[j] for j in fingers]),
        finger_dof=np.array([model.jnt_dofadr[j] for j in fingers]),
        actuator_finger_qpos=np.array(
            [model.jnt_qposadr[model.actuator_trnid[a, 0]] for a in range(model.nu)]
        ),
        grip_chain_joints=chain,
        grip_chain_dof=model.jnt_dofadr[chain].astype(np.int64),
        grip_chain_hinge=kinds == mujoco.mjtJoint.mjJNT_HINGE,
    )


@dataclass(frozen=True)
class CompiledScene:
    """A compiled scene, its ids and the state right after the authors' ``_env_setup``."""

    model: mujoco.MjModel
    ids: SceneIds
    initial_state: np.ndarray
    """Full ``mjSTATE_INTEGRATION`` vector after setup; every reset starts from it."""
    initial_grip_pos: np.ndarray
    """Grip site position after setup (~(1.342, 0.749, 0.535)); blocks start around its xy."""


STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def _settle(model: mujoco.MjModel, ids: SceneIds) -> tuple[np.ndarray, np.ndarray]:
    """Run the authors' ``_env_setup``; return the integration state and the grip site position."""
    data = mujoco.MjData(model)
    for name, value in INITIAL_SLIDES.items():
        data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = value
    mujoco.mj_forward(model, data)
    data.mocap_pos[ids.mocap] = data.site_xpos[ids.grip_site] + GRIPPER_SETUP_OFFSET
    data.mocap_quat[ids.mocap] = GRIPPER_ROTATION
    mujoco.mj_step(model, data, nstep=SETUP_STEPS * N_SUBSTEPS)
    state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
    mujoco.mj_getState(model, data, state, STATE_SPEC)
    return state, data.site_xpos[ids.grip_site].copy()


def _lower(model: mujoco.MjModel, ids: SceneIds, initial_state: np.ndarray, height: float) -> np.ndarray:
    """From the state after setup, lower the grip site straight down to ``height`` above ``BLOCK_REST_Z``
    with the fingers opening, and let it settle; returns that integration state (the blocks stay where the
    model puts them, far from the gripper; a grasp start replaces them)."""
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, initial_state, STATE_SPEC)
    mujoco.mj_forward(model, data)
    target = data.site_xpos[ids.grip_site].copy()
    target[2] = BLOCK_REST_Z + height
    data.mocap_pos[ids.mocap] += target - data.site_xpos[ids.grip_site]
    data.ctrl[:] = OPEN_FINGER_QPOS
    mujoco.mj_step(model, data, nstep=LOWERING_STEPS * N_SUBSTEPS)
    state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
    mujoco.mj_getState(model, data, state, STATE_SPEC)
    return state


@cache
def _compiled(n_blocks: int) -> CompiledScene:
    model = build_spec(n_blocks).compile()
    ids = scene_ids(model, n_blocks)
    state, grip = _settle(model, ids)
    for array in (state, grip):
        array.setflags(write=False)
    return CompiledScene(model=model, ids=ids, initial_state=state, initial_grip_pos=grip)


def check_grasp_height(height: float) -> float:
    """``height`` as a float if a grasp start may put the grip site there, else a ValueError naming it."""
    if not 0.0 <= height <= GRASP_HEIGHT_LIMIT:
        raise ValueError(
            f"grasp height {height} m is outside [0, {GRASP_HEIGHT_LIMIT}] (the grip site's height above a "
            "resting block's centre, below the initial pose)"
        )
    return float(height)


@cache
def _lowered(n_blocks: int, height: float) -> np.ndarray:
    shared = _compiled(n_blocks)
    state = _lower(shared.model, shared.ids, shared.initial_state, height)
    state.setflags(write=False)
    return state


def grip_state(n_blocks: int, height: float) -> np.ndarray:
    """The robot with its grip site moved straight from the initial pose to ``height`` m above a resting
    block's centre (0: at it, the open fingers around a block there; above the initial pose too, up to
    :data:`GRIP_HEIGHT_LIMIT`), fingers open, as an integration state; computed once per process, block
    count and height."""
    if not 0.0 <= height <= GRIP_HEIGHT_LIMIT:
        raise ValueError(
            f"grip height {height} m is outside [0, {GRIP_HEIGHT_LIMIT}] (the grip site's height above a "
            "resting block's centre)"
        )
    return _lowered(check_n_blocks(n_blocks), float(height))


def compile_scene(n_blocks: int) -> CompiledScene:
    """The compiled scene for ``n_blocks`` blocks, with a private copy of the model.

    Compiling (meshes included) and settling run once per process and block count; each caller
    gets its own ``MjModel`` copy so that editing one env's model never changes another's.
    """
    shared = _compiled(check_n_blocks(n_blocks))
    return CompiledScene(
        model=copy.copy(shared.model),
        ids=shared.ids,
        initial_state=shared.initial_state,
        initial_grip_pos=shared.initial_grip_pos,
    )
