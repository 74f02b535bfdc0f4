"""The divergence warning: the bound on any return the rewards allow, and a Fetch run whose critic is
pushed above it logging one warning (real trainer, real updates)."""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path

import pytest
import torch

from fetch_settings import SMALL_FETCH
from hme.config.presets import resolve
from hme.envs.fetch_core import ACTION_DIM
from hme.fetch.trainer import FetchTrainer
from hme.rl.critic_watch import CriticWatch
from hme.rl.her import configuration_max_reward
from hme.rl.sac import largest_return
from hme.train.trainer import TrainerContext


def test_the_largest_return_is_the_highest_reward_and_entropy_bonus_forever() -> None:
    # 2 blocks, the authors' alpha and gamma: (2 + 0.2 x 4 ln 2) / 0.02
    assert largest_return(2.0, 0.2, 4, 0.98) == pytest.approx(127.73, abs=0.01)
    assert largest_return(1.0, 0.0, 4, 0.5) == pytest.approx(2.0)
    assert largest_return(2.0, 0.2, 4, 1.0) == math.inf


def _trainer(extra: list[str]) -> FetchTrainer:
    config = resolve("individual", "tiny", [*SMALL_FETCH, *extra], seed=0, epochs=2)
    return FetchTrainer(config, TrainerContext(None, logging.getLogger("hme.test.critic"), "cpu"))


def test_a_critic_above_the_bound_is_reported_once(caplog: pytest.LogCaptureFixture) -> None:
    trainer = _trainer([])
    try:
        assert trainer.sampler.max_reward == 2.0
        bound = trainer.agent.largest_return(trainer.sampler.max_reward)
        assert bound == pytest.approx(largest_return(2.0, 0.2, 4, 0.98))
        heads = [
            m
            for m in trainer.agent.critic.modules()
            if isinstance(m, torch.nn.Linear) and m.out_features == 1
        ]
        assert len(heads) == 2  # Q1 and Q2
        with torch.no_grad():
            for head in heads:
                head.bias += 10 * bound  # every Q value far above any possible return
        with caplog.at_level(logging.WARNING, logger="hme.test.critic"):
            first = trainer.train_epoch(1)
            second = trainer.train_epoch(2)
        assert first["q/mean"] > bound and second["q/mean"] > bound
        warnings = [r for r in caplog.records if "the critic diverges" in r.getMessage()]
        assert len(warnings) == 1
        assert warnings[0].getMessage().startswith("epoch 1: the critic diverges: mean Q")
        assert f"{bound:.1f}, the largest return possible" in warnings[0].getMessage()
        watch = trainer.state_dict()["critic_watch"]  # checkpointed: a resumed run warns no more
        assert watch["warned"] == ["bound"] and watch["losses"] == [
            first["loss/critic"],
            second["loss/critic"],
        ]
    finally:
        trainer.close()


def test_a_sane_critic_and_the_sparse_reward_are_not_reported(caplog: pytest.LogCaptureFixture) -> None:
    trainer = _trainer(["trainer.her.reward=sparse"])
    try:
        assert trainer.sampler.max_reward == 1.0
        with caplog.at_level(logging.WARNING, logger="hme.test.critic"):
            metrics = trainer.train_epoch(1)
        assert metrics["q/mean"] < trainer.agent.largest_return(1.0)
        assert not [r for r in caplog.records if "the critic diverges" in r.getMessage()]
    finally:
        trainer.close()


RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
REPORTED = {  # run: the warnings its rows give (docs/learner.md, "When the critic diverges")
    "fetch_learning/ablation_gamma_099_s0": ["epoch 24: the critic diverges"],
    "fetch_learning/learners2_tiny_s0": ["epoch 14: the critic breaks down", "epoch 27: the critic diverges"],
    "fetch_lifting/b3_from_h128_s1": ["epoch 6: the critic breaks down"],
    "fetch_lifting/b3_stackpair_gap_s0": ["epoch 11: the critic breaks down"],
    "fetch_lifting/b3_stackpair_gap_build_full_s0": ["epoch 12: the critic breaks down"],
    "fetch_lifting/b3_stackpair_gap_build_s0": ["epoch 26: the critic breaks down"],
    "fetch_lifting/below_held_future_s2": ["epoch 116: the critic breaks down"],
    "fetch_lifting/below_stratified_s0": [
        "epoch 52: the critic diverges",
        "epoch 57: the critic breaks down",
    ],
    "fetch_lifting/decstr_s0": ["epoch 68: the critic breaks down"],
    "fetch_social_3blocks/individual/seed1": [
        "epoch 8: the critic diverges",
        "epoch 8: the critic breaks down",
    ],
}


def _replay_rows(run: str) -> list[str]:
    """The watch's warnings over a recorded run's rows, with the bound of its config."""
    trainer = json.loads((RESULTS / run / "config.json").read_text())["trainer"]
    assert not trainer["sac"]["auto_alpha"]
    max_reward = configuration_max_reward(trainer["n_blocks"], trainer["her"]["reward"])
    bound = largest_return(max_reward, trainer["sac"]["alpha"], ACTION_DIM, trainer["sac"]["gamma"])
    watch = CriticWatch()
    warnings: list[str] = []
    with open(RESULTS / run / "metrics.csv", newline="") as f:
        for row in csv.DictReader(f):
            if row.get("loss/critic"):
                losses = {key: float(row[key]) for key in ("q/mean", "loss/critic")}
                warnings += watch.check(int(row["epoch"]), losses, bound, "its config")
    return warnings


def test_the_recorded_runs_are_reported_where_their_critic_broke_down() -> None:
    runs = [
        path.parent.relative_to(RESULTS).as_posix()
        for pattern in ("fetch_l*/*/metrics.csv", "fetch_social_3blocks/*/*/metrics.csv")
        for path in sorted(RESULTS.glob(pattern))
        if "trainer" in json.loads((path.parent / "config.json").read_text())  # not the SB3 reference
    ]
    assert len(runs) >= 30 and set(REPORTED) <= set(runs)
    reported = {run: [":".join(warning.split(":")[:2]) for warning in _replay_rows(run)] for run in runs}
    assert reported == {run: REPORTED.get(run, []) for run in runs}


def test_a_non_finite_loss_is_reported_and_the_history_survives_a_checkpoint() -> None:
    watch = CriticWatch()
    for epoch in range(1, 11):
        assert watch.check(epoch, {"loss/critic": 5.0 + epoch % 2}, 1.0, "") == []
    resumed = CriticWatch()
    resumed.load_state_dict(watch.state_dict())
    assert resumed.losses == watch.losses
    assert resumed.check(11, {"loss/critic": 30.0}, 1.0, "") == []  # 5.5x the median 5.5, under 6x
    (warning,) = resumed.check(12, {"loss/critic": math.nan}, 1.0, "")
    assert warning == (
        "epoch 12: the critic breaks down: its loss is nan; see docs/learner.md, 'When the critic diverges'"
    )
    assert resumed.check(13, {"loss/critic": 1e6}, 1.0, "") == []  # once per run


def test_the_fetch_agent_is_given_its_rewards_maximum_for_the_clip() -> None:
    trainer = _trainer(["trainer.sac.clip_target=true", "trainer.her.reward=sparse"])
    try:
        assert trainer.agent.config.clip_target
        assert trainer.agent.max_reward == trainer.sampler.max_reward == 1.0
    finally:
        trainer.close()
