"""Evidence that the Fetch learner learns, within a CI budget (~1 minute on one loaded core).

No Fetch goal that needs a block to move is learnt within this budget on the project's 2-core machine
(measured with the tiny preset and 40 updates per cycle: bringing two far-apart blocks together, or
separating two close ones, stayed at 0-2 % deterministic success after 24 000 steps and 1 200 updates, 7
minutes of a loaded core; benchmarks/results/learning_curve.md has the hour-long run). What can
be learnt in a minute is the value of goals: after a few hundred SAC updates on random-action data relabelled
by multi-criteria HER, the critic must rate a goal the next state achieves (reward N per step) far above the
same goal with one predicate flipped (a goal that needs a block to move, reward 0). The test fails if
relabelling, rewards, goal inputs or the SAC update are broken: an untrained critic, or one that ignores the
goal, rates both alike.
"""

from __future__ import annotations

import logging

import numpy as np
import torch

from hme.config.presets import resolve
from hme.fetch.trainer import FetchTrainer
from hme.train.trainer import TrainerContext

OVERRIDES = [
    "trainer.worlds=4",
    "trainer.rollouts_per_world=5",
    "trainer.updates_per_cycle=0",
    "trainer.sac.batch_size=128",
    "trainer.network.hidden=32",
]
UPDATES = 300


def _goal_values(trainer: FetchTrainer, rng: np.random.Generator) -> tuple[float, float]:
    """Mean Q of replay transitions for the goal ag_{t+1}, and for ag_{t+1} with close(0, 1) flipped."""
    batch = trainer.sampler.sample(trainer.replay, 512, rng)
    hit = batch.next_achieved.copy()
    miss = hit.copy()
    miss[:, 0] = -miss[:, 0]  # close(0, 1): reaching it needs a block to move
    agent = trainer.agent
    with torch.no_grad():
        obs = agent._obs(batch.obs)
        achieved, action = agent._tensor(batch.achieved), agent._tensor(batch.action)
        q_hit = agent.critic(obs, achieved, agent._tensor(hit), action)[0].mean()
        q_miss = agent.critic(obs, achieved, agent._tensor(miss), action)[0].mean()
    return float(q_hit), float(q_miss)


def test_critic_learns_which_goals_the_next_state_achieves() -> None:
    config = resolve("individual", "tiny", OVERRIDES, seed=0, epochs=1)
    trainer = FetchTrainer(config, TrainerContext(None, logging.getLogger("test"), "cpu"))
    try:
        for _ in range(2):
            trainer._cycle(trainer._random_act)  # 2 x 4 worlds x 5 rollouts x 40 steps of random actions
        probe = np.random.default_rng(11)
        hit_before, miss_before = _goal_values(trainer, probe)
        assert abs(hit_before - miss_before) < 0.5  # untrained: the goal makes no difference yet
        rng = trainer.her_rng
        for _ in range(UPDATES):
            trainer.agent.update(trainer.sampler.sample(trainer.replay, 128, rng))
        hit, miss = _goal_values(trainer, np.random.default_rng(11))
        n_blocks = trainer.settings.n_blocks
        # more than one step of reward N apart (measured, seeds 0, 1, 2: 14.6, 14.9, 13.3 apart)
        assert hit - miss > n_blocks, (hit, miss)
        assert miss < hit and hit > n_blocks
    finally:
        trainer.close()
