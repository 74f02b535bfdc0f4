"""Lifting diagnostics of Fetch training rollouts, read off the observations (no physics, no random numbers).

Per epoch and training start type (:mod:`hme.fetch.starts`):

* ``lift_rate/<start>``: share of rollouts in which some block is lifted, i.e. at some step at least
  :data:`LIFT_HEIGHT` above its resting height while held between the fingers (:func:`held_blocks`);
* ``tilt_rate/<start>``: share of rollouts in which some block has ``on_table`` false although it is
  neither lifted that high, nor above another block, nor held: a block tilted on the table or leaning on
  another, whose centre rose past the 0.426 threshold (the authors' ``on_table``);
* ``train_sr/<start>/<class>``: success of the rollouts whose (sub-)goal is in a class that needs a block
  lifted (S2, S3, P3, ...), by start type (``train_rollouts/<start>/<class>`` counts them).

and per epoch of SAC updates, ``her/positives_per_batch/<class>`` (:func:`positives_by_class`): the
transitions of a sampled batch that reach a relabelled goal of each evaluation class at their step, what
hindsight gives the learner to learn a class from (a stack is 1–3 % of plain replay's goals in the lifting
runs).

Whether a block is held is judged geometrically, so that it is cheap on every rollout: the fingers closed
on something a block wide (their summed openings within :data:`FINGER_TOLERANCE` of a block's width) and
the block's centre between the finger pads, in a box around the grip site: at most :data:`GRIP_ALONG_CLOSING`
along the fingers' closing axis (world y: the gripper's rotation is fixed), :data:`GRIP_ACROSS` across the
pads (x) and :data:`GRIP_HEIGHT` up or down (z). Learnt policies grip blocks off centre (in the lifting
runs the centre sits a median 1.7 cm below the grip site and 1.6 cm across it while both fingers touch), so
the box is wider across and in height than along the closing axis. Tests check it against MuJoCo's
contacts of both finger geoms (:func:`finger_contacts`) on a scripted expert's centred grasps and on
off-centre ones.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hme.envs.fetch_core import BLOCK_DIM, BODY_DIM
from hme.envs.fetch_scene import BLOCK_HALF_SIZE, BLOCK_REST_Z
from hme.fetch.starts import START_NAMES
from hme.goals.evaluation import CLASS_NAMES, class_names, classify_codes
from hme.semantics.configuration import pack_configurations
from hme.semantics.layout import ON_TABLE_Z, layout

LIFT_HEIGHT = 0.02
"""Rise (m) of a block's centre above its resting height that counts as lifted."""
GRIP_ALONG_CLOSING = 0.01
"""Largest offset (m) of a held block's centre from the grip site along the fingers' closing axis (y)."""
GRIP_ACROSS = 0.03
"""Largest offset (m) of a held block's centre from the grip site across the finger pads (x)."""
GRIP_HEIGHT = 0.04
"""Largest vertical offset (m) of a held block's centre from the grip site."""
FINGER_TOLERANCE = 0.003
"""Largest difference (m) between the fingers' summed openings and a block's width for both to touch it."""
LIFT_CLASSES: tuple[str, ...] = tuple(name for name in CLASS_NAMES if not name.startswith("C"))
"""Classes whose configurations need a block lifted (every class but the coplanar C1-C3)."""


def block_positions(observations: np.ndarray, n_blocks: int) -> np.ndarray:
    """(..., N, 3) block centres of observations (..., 10 + 15 N)."""
    starts = BODY_DIM + BLOCK_DIM * np.arange(n_blocks)
    return observations[..., starts[:, None] + np.arange(3)]


def held_blocks(observations: np.ndarray, n_blocks: int) -> np.ndarray:
    """(..., N) whether each block is held between the two fingers (geometric test, module docstring)."""
    offset = np.abs(block_positions(observations, n_blocks) - observations[..., None, :3])
    fingers = observations[..., 3:5]
    touching = np.abs(fingers.sum(axis=-1) - 2.0 * BLOCK_HALF_SIZE) <= FINGER_TOLERANCE
    between = (
        (offset[..., 0] <= GRIP_ACROSS)
        & (offset[..., 1] <= GRIP_ALONG_CLOSING)
        & (offset[..., 2] <= GRIP_HEIGHT)
    )
    result: np.ndarray = between & touching[..., None]
    return result


def finger_contacts(model: mujoco.MjModel, data: mujoco.MjData, n_blocks: int) -> np.ndarray:
    """(N,) whether each block touches both finger geoms in one world's MuJoCo contacts (after a forward
    pass): the ground truth :func:`held_blocks` approximates, for tests and probes, not for every step."""
    fingers = [
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        for name in ("robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")
    ]
    blocks = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"object{i}") for i in range(n_blocks)]
    touching = np.zeros((n_blocks, 2), dtype=bool)
    for contact in data.contact[: data.ncon]:
        if contact.dist >= 1e-3:
            continue
        pair = {int(model.geom_bodyid[contact.geom1]), int(model.geom_bodyid[contact.geom2])}
        for i, block in enumerate(blocks):
            for j, finger in enumerate(fingers):
                if pair == {block, finger}:
                    touching[i, j] = True
    return np.asarray(touching.all(axis=1))


def lifted(observations: np.ndarray, n_blocks: int) -> np.ndarray:
    """(K,) whether rollouts (K, T+1, O) lift some block at some step."""
    z = block_positions(observations, n_blocks)[..., 2]
    result: np.ndarray = ((z >= BLOCK_REST_Z + LIFT_HEIGHT) & held_blocks(observations, n_blocks)).any(
        axis=(1, 2)
    )
    return result


def tilted(observations: np.ndarray, achieved: np.ndarray, n_blocks: int) -> np.ndarray:
    """(K,) whether rollouts (K, T+1, O) with configurations (K, T+1, D) have a block off the table by
    ``on_table`` although it is low, above no block and not held, at some step."""
    lay = layout(n_blocks)
    z = block_positions(observations, n_blocks)[..., 2]
    off_table = z > ON_TABLE_Z
    above = achieved[..., lay.n_close : lay.n_close + lay.n_above] > 0  # (K, T+1, n_above)
    is_upper = lay.above_pair_array[:, 0][:, None] == np.arange(n_blocks)  # (n_above, N)
    on_block = (above[..., :, None] & is_upper).any(axis=-2)  # (K, T+1, N): above some block
    low = z < BLOCK_REST_Z + LIFT_HEIGHT
    spurious = off_table & low & ~on_block & ~held_blocks(observations, n_blocks)
    result: np.ndarray = spurious.any(axis=(1, 2))
    return result


def positives_by_class(
    achieved: np.ndarray, next_achieved: np.ndarray, goal: np.ndarray, n_blocks: int
) -> dict[str, float]:
    """``her/positives_per_batch/<class>`` of one batch of (B, D) configurations before and after each step
    and (B, D) relabelled goals: the transitions whose goal, of that class, holds after the step and not
    before it, for every class that exists with ``n_blocks`` blocks."""
    reached = (next_achieved == goal).all(axis=1) & ~(achieved == goal).all(axis=1)
    ids = classify_codes(pack_configurations(goal[reached], check=False), n_blocks).astype(np.int64)
    counts = np.bincount(ids[ids >= 0], minlength=len(CLASS_NAMES))
    return {
        f"her/positives_per_batch/{name}": float(counts[CLASS_NAMES.index(name)])
        for name in class_names(n_blocks)
    }


class LiftDiagnostics:
    """Counts of one epoch's training rollouts by start type; :meth:`take` gives the columns and resets."""

    def __init__(self, n_blocks: int) -> None:
        self.n_blocks = n_blocks
        self.classes = tuple(name for name in class_names(n_blocks) if name in LIFT_CLASSES)
        self._class_ids = np.array([CLASS_NAMES.index(name) for name in self.classes], dtype=np.int64)
        starts = len(START_NAMES)
        self.rollouts = np.zeros(starts, dtype=np.int64)
        self.lifts = np.zeros(starts, dtype=np.int64)
        self.tilts = np.zeros(starts, dtype=np.int64)
        self.goal_rollouts = np.zeros((starts, len(self.classes)), dtype=np.int64)
        self.goal_successes = np.zeros((starts, len(self.classes)), dtype=np.int64)

    def add(
        self,
        observations: np.ndarray,
        achieved: np.ndarray,
        goal: np.ndarray,
        success: np.ndarray,
        start: np.ndarray,
    ) -> None:
        """One batched rollout: (K, T+1, O) observations, (K, T+1, D) configurations, (K, D) goals, (K,)
        successes and (K,) start types."""
        start = np.asarray(start, dtype=np.int64)
        n = len(START_NAMES)
        self.rollouts += np.bincount(start, minlength=n)
        self.lifts += np.bincount(start, weights=lifted(observations, self.n_blocks), minlength=n).astype(
            np.int64
        )
        self.tilts += np.bincount(
            start, weights=tilted(observations, achieved, self.n_blocks), minlength=n
        ).astype(np.int64)
        ids = classify_codes(pack_configurations(goal, check=False), self.n_blocks).astype(np.int64)
        match = ids[:, None] == self._class_ids[None]  # (K, classes)
        np.add.at(self.goal_rollouts, start, match.astype(np.int64))
        np.add.at(self.goal_successes, start, (match & success[:, None]).astype(np.int64))

    def take(self, start_types: tuple[int, ...]) -> dict[str, float]:
        """The epoch's columns for the start types ``start_types``, then zeros for the next epoch."""
        out: dict[str, float] = {}
        for kind in start_types:
            name = START_NAMES[kind]
            total = max(int(self.rollouts[kind]), 1)
            out[f"lift_rate/{name}"] = self.lifts[kind] / total
            out[f"tilt_rate/{name}"] = self.tilts[kind] / total
            for j, label in enumerate(self.classes):
                count = int(self.goal_rollouts[kind, j])
                out[f"train_rollouts/{name}/{label}"] = count
                out[f"train_sr/{name}/{label}"] = (
                    self.goal_successes[kind, j] / count if count else float("nan")
                )
        for array in (self.rollouts, self.lifts, self.tilts, self.goal_rollouts, self.goal_successes):
            array[...] = 0
        return out


__all__ = [
    "FINGER_TOLERANCE",
    "GRIP_ACROSS",
    "GRIP_ALONG_CLOSING",
    "GRIP_HEIGHT",
    "LIFT_CLASSES",
    "LIFT_HEIGHT",
    "LiftDiagnostics",
    "block_positions",
    "finger_contacts",
    "held_blocks",
    "lifted",
    "tilted",
]
