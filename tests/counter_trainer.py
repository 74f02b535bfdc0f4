"""A small real trainer for the runner's tests: an epsilon-greedy learner on a Bernoulli bandit.

It has what the runner must handle in a real trainer: a seeded numpy Generator, state that evolves
each epoch, a "replay" that lives only in the latest checkpoint, a column that appears after the
first epochs, evaluation options, and nested config sections. Registered as kind ``counter`` with
the preset ``counter-bandit`` and the family ``counter-arms-<arms>``. Subprocesses get it through
``HME_PLUGINS=counter_trainer`` (with this directory on ``PYTHONPATH``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hme.config.presets import register_preset, register_preset_family
from hme.config.run import RunConfig
from hme.train.trainer import TrainerContext, evaluation_rng, register_trainer


class LearnerConfig(BaseModel):
    """The bandit learner's settings."""

    model_config = ConfigDict(extra="forbid")

    epsilon: float = Field(0.2, ge=0.0, le=1.0, description="Exploration probability.")
    step_size: float = Field(0.1, gt=0.0, le=1.0, description="Step size of the value update.")


class CounterConfig(BaseModel):
    """The trainer section of a ``counter`` run."""

    model_config = ConfigDict(extra="forbid")

    arms: int = Field(5, ge=2, description="Number of bandit arms.")
    pulls_per_epoch: int = Field(40, ge=1)
    eval_pulls: int = Field(20, ge=1)
    late_column_epoch: int = Field(2, ge=1, description="First epoch that reports the `late_metric` column.")
    sleep_s: float = Field(0.0, ge=0.0, description="Pause per epoch, so a test can kill a run mid-epoch.")
    hidden: tuple[int, ...] = Field(
        (8, 8), description="Unused by the bandit; a tuple field for --set tests."
    )
    learner: LearnerConfig = Field(default_factory=LearnerConfig)


class CounterTrainer:
    """Epsilon-greedy value estimates of Bernoulli arms whose means are drawn from the run seed."""

    latest_only_state = frozenset({"replay"})

    def __init__(self, config: RunConfig, context: TrainerContext) -> None:
        self.settings: CounterConfig = config.trainer  # type: ignore[assignment]
        self.logger = context.logger
        self.seed = config.seed
        self.rng = np.random.default_rng(config.seed)
        self.means = self.rng.uniform(0.05, 0.95, size=self.settings.arms)
        self.values = np.zeros(self.settings.arms)
        self.pulls = np.zeros(self.settings.arms, dtype=np.int64)
        self.replay: list[tuple[int, float]] = []
        self.episodes = 0
        self.updates = 0
        self.epoch = 0
        self.closed = False

    def train_epoch(self, epoch: int) -> dict[str, float]:
        started = time.perf_counter()
        if self.settings.sleep_s:
            time.sleep(self.settings.sleep_s)
        learner = self.settings.learner
        rewards = []
        for _ in range(self.settings.pulls_per_epoch):
            explore = self.rng.random() < learner.epsilon
            arm = int(self.rng.integers(self.settings.arms)) if explore else int(np.argmax(self.values))
            reward = float(self.rng.random() < self.means[arm])
            self.values[arm] += learner.step_size * (reward - self.values[arm])
            self.pulls[arm] += 1
            self.replay.append((arm, reward))
            rewards.append(reward)
            self.updates += 1
        self.episodes += self.settings.pulls_per_epoch
        self.epoch = epoch
        metrics = {
            "episodes": self.episodes,
            "env_steps": 3 * self.episodes,
            "updates": self.updates,
            "mean_reward": float(np.mean(rewards)),
            "profile/collect": time.perf_counter() - started,
        }
        if epoch >= self.settings.late_column_epoch:
            metrics["late_metric"] = float(self.values.max())
        return metrics

    def evaluate(self, options: Mapping[str, Any] | None = None) -> dict[str, float]:
        rng, options = evaluation_rng(self.seed, options)
        goals = options.pop("goals", "greedy")
        if options:
            raise ValueError(f"unknown evaluation option(s) {', '.join(options)}; expected: goals")
        if goals not in ("greedy", "all"):
            raise ValueError(f"goals must be 'greedy' or 'all', got {goals!r}")
        greedy = int(np.argmax(self.values))
        rewards = rng.random(self.settings.eval_pulls) < self.means[greedy]
        metrics: dict[str, float] = {
            "global_sr": float(rewards.mean()),
            "known_goals": int(np.count_nonzero(self.pulls)),
            "regret": float(self.means.max() - self.means[greedy]),
        }
        if goals == "all":
            metrics.update({f"sr/arm{k}": float(self.means[k]) for k in range(self.settings.arms)})
        return metrics

    def state_dict(self) -> dict[str, Any]:
        return {
            "rng": self.rng.bit_generator.state,
            "values": self.values.copy(),
            "pulls": self.pulls.copy(),
            "counters": {"episodes": self.episodes, "updates": self.updates, "epoch": self.epoch},
            "replay": np.array(self.replay, dtype=np.float64).reshape(-1, 2),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.values = np.array(state["values"], dtype=float)
        self.pulls = np.array(state["pulls"], dtype=np.int64)
        self.episodes = int(state["counters"]["episodes"])
        self.updates = int(state["counters"]["updates"])
        self.epoch = int(state["counters"]["epoch"])
        if "replay" in state:
            self.replay = [(int(arm), float(reward)) for arm, reward in state["replay"]]

    def close(self) -> None:
        self.closed = True


def counter_bandit(scale: str) -> dict[str, Any]:
    """The test preset: 4 epochs at tiny scale, 20 at paper scale."""
    return {"epochs": 4 if scale == "tiny" else 20, "checkpoint_every": 2, "trainer": {"arms": 4}}


def counter_arms(scale: str, arms: str) -> dict[str, Any]:
    """A family: ``counter-arms-<arms>``."""
    return {"epochs": 3 if scale == "tiny" else 10, "trainer": {"arms": int(arms)}}


register_trainer("counter", CounterConfig, CounterTrainer)
register_preset("counter-bandit", "counter", counter_bandit, "Test bandit trainer.")
register_preset_family(
    r"counter-arms-(?P<arms>\d+)", "counter", counter_arms, "Test bandit, <arms> arms.", "counter-arms-3"
)
