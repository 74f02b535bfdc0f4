"""HME in the Fetch trainer: social episodes, internalization, active queries, presets, resume, report.

Tiny but real runs (2 blocks, 2 worlds, short rollouts; MuJoCo worlds, torch networks, run directories), with
the small settings of the individual trainer's tests.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fetch_settings import SMALL_HME, comparable_rows, run_whole_and_split
from hme.config.presets import resolve
from hme.fetch.proposals import read_proposals
from hme.train.run_dir import read_metrics
from hme.train.runner import run

SMALL = SMALL_HME

HME_PRESETS = [
    "hme-20",
    "hme-50",
    "hme-100",
    "hme-200",
    "social",
    "individual",
    "hme-50-no-internalization",
    "hme-50-beyond-only",
    "hme-fixed-10",
    "hme-50-authors-code",
    "acl-lp",
    "go-explore-uniform",
    "go-explore-novelty",
    "go-explore-lp",
    "go-explore-social",
]


def _config(preset: str, epochs: int, extra: tuple[str, ...] = (), seed: int = 3):
    return resolve(preset, "tiny", [*SMALL, *extra], seed=seed, epochs=epochs)


def _last(root: Path) -> dict[str, float]:
    return read_metrics(root / "metrics.csv")[-1]


_comparable = comparable_rows


@pytest.mark.parametrize("scale", ["tiny", "paper"])
def test_presets_resolve_at_both_scales(scale: str) -> None:
    blocks = 2 if scale == "tiny" else 5
    configs = {name: resolve(name, scale).trainer for name in HME_PRESETS}
    assert all(t.n_blocks == blocks for t in configs.values())
    for beta in (20, 50, 100, 200):
        q = configs[f"hme-{beta}"].queries
        assert q.mode == "active" and q.beta == beta
        assert configs[f"hme-{beta}"].social.goal_space == "minimal"
    assert configs["social"].queries.beta == 0 and configs["social"].social.goal_space == "oracle"
    assert math.isinf(configs["individual"].queries.beta)
    assert configs["hme-50-no-internalization"].social.internalization is False
    assert configs["hme-50-beyond-only"].social.beyond_only is True
    fixed = configs["hme-fixed-10"].queries
    assert fixed.mode == "fixed" and fixed.fixed_probability == pytest.approx(0.1)
    authors = configs["hme-50-authors-code"]
    assert authors.competence.target == "reward" and authors.social.frontier == "all_reached"
    assert authors.planner == "direct" and authors.queries.beta == 50
    assert configs["hme-50"].queries.window_episodes == (100 if scale == "tiny" else 6000)
    for name in ("acl-lp", "go-explore-uniform", "go-explore-lp"):  # baselines never ask
        assert math.isinf(configs[name].queries.beta) and configs[name].queries.mode == "active"
    assert configs["acl-lp"].goals.kind == "acl-lp" and configs["acl-lp"].goals.needs_lp
    for stone in ("uniform", "novelty", "lp", "social"):
        goals = configs[f"go-explore-{stone}"].goals
        assert goals.kind == "go-explore" and goals.stepping_stone == stone
        assert goals.go_explore_probability == 0.8


def test_bad_fixed_percent_and_unknown_social_key_fail() -> None:
    from hme.config.run import ConfigError

    with pytest.raises((ValueError, ConfigError), match="percent"):
        resolve("hme-fixed-150", "tiny")
    with pytest.raises(ConfigError, match="internalisation"):
        resolve("hme-50", "tiny", ["trainer.social.internalisation=false"])


def test_individual_runs_no_social_episode(tmp_path: Path) -> None:
    last = _last(run(_config("individual", 1), tmp_path / "run", progress=False).paths.root)
    assert last["social_fraction"] == 0.0 and last["social_episodes"] == 0
    assert last["frontier_proposals"] == 0 and last["beyond_proposals"] == 0
    assert last["internalized_goals"] == 0 and last["query_proba"] == 0.0
    assert last["stepping_stones"] >= 1  # the partner still watches: Figure 2b for the individual agent
    assert "aux/competence" not in last  # beta = inf needs no competence estimator


def test_social_makes_every_post_warmup_episode_social(tmp_path: Path) -> None:
    rows = read_metrics(run(_config("social", 2), tmp_path / "run", progress=False).paths.metrics)
    for row in rows[1:]:
        assert row["stepping_stones"] >= 1  # the precondition held until the end (stones never come back)
        assert row["warmup_episodes"] >= 4
        assert row["social_episodes"] == row["episodes"] - row["warmup_episodes"] > 0
        assert row["social_fraction"] == pytest.approx(row["social_episodes"] / row["episodes"])
        assert row["query_proba"] == 1.0
        assert row["frontier_proposals"] == row["social_episodes"]  # one frontier goal per social episode
        assert row["beyond_proposals"] + row["consolidation_proposals"] >= 1


def _social_episodes(internalization: bool):
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.learning_progress import ActiveQueryConfig, QueryProbability
    from hme.fetch.social import FRONTIER, SocialConfig, SocialEpisodes
    from hme.semantics.configuration import Configuration, pack_configurations

    memory = GoalMemory(Configuration.coplanar(2).to_array().size, np.int8)
    social = SocialEpisodes(
        2,
        SocialConfig(goal_space="oracle", internalization=internalization),
        QueryProbability(ActiveQueryConfig(beta=0.0)),
        memory,
        seed=0,
    )
    start = Configuration.coplanar(2).to_array()[None]
    memory.add_reached(pack_configurations(start).tolist(), start)
    social.observe(start)
    social.allowed = True
    [(phase, frontier)] = social.start(1, episodes_so_far=10)
    assert phase == FRONTIER and frontier == int(pack_configurations(start)[0])
    beyond = social.beyond(start[0])
    assert beyond is not None and beyond != frontier
    return memory, frontier, beyond


def test_internalization_adds_both_goals_and_the_ablation_does_not() -> None:
    memory, frontier, beyond = _social_episodes(internalization=True)
    assert frontier in memory and beyond in memory
    assert memory.n_told == 2 and memory.n_internalized == 1  # the frontier was known already (reached)
    ablation, frontier, beyond = _social_episodes(internalization=False)
    assert frontier in ablation and beyond not in ablation and ablation.n_told == 0


def test_internalization_in_runs(tmp_path: Path) -> None:
    on = _last(run(_config("hme-fixed-100", 1), tmp_path / "on", progress=False).paths.root)
    off_config = _config("hme-fixed-100", 1, ("trainer.social.internalization=false",))
    off = _last(run(off_config, tmp_path / "off", progress=False).paths.root)
    assert on["frontier_proposals"] > 0 and off["frontier_proposals"] > 0
    assert on["internalized_goals"] >= 1 and on["known_goals"] >= on["internalized_goals"]
    assert off["internalized_goals"] == 0


@pytest.mark.parametrize("preset", ["hme-50", "go-explore-lp"])
def test_resume_with_social_episodes_and_active_queries(preset: str, tmp_path: Path) -> None:
    """2 epochs in one go == 1 epoch + resume + 1 epoch, with the competence net, the LP tracker, the
    partner and the decision generator in the checkpoint."""
    whole, split_dir = run_whole_and_split(lambda epochs: _config(preset, epochs), tmp_path)
    rows_whole = read_metrics(whole.paths.metrics)
    assert _comparable(read_metrics(split_dir / "metrics.csv")) == _comparable(rows_whole)
    last = rows_whole[-1]
    if preset == "go-explore-lp":
        assert last["explore_rollouts"] >= 1 and last["aux/competence"] > 0
        return
    assert last["social_episodes"] >= 1 and last["lp/goals"] >= 1 and last["aux/competence"] > 0
    assert 0.0 < last["query_proba"] < 1.0
    for column in ("discovered/S2", "ended/C1", "proposed/C1", "stepping_stones", "internalized_goals"):
        assert column in last
    # the first proposal of each configuration is logged, and the resumed run logs the same rows
    assert (split_dir / "proposals.csv").read_text() == whole.paths.proposals.read_text()
    assert len(read_proposals(whole.paths.proposals)) >= 1


def test_proposals_log_first_proposals_of_a_run_that_asks(tmp_path: Path) -> None:
    """``proposals.csv`` of an always-asking run: one row per configuration, in the order first proposed,
    with its class, kind and the clock of the run; every logged goal was internalized. A run that never
    asks writes no file."""
    from hme.goals.evaluation import CLASS_NAMES
    from hme.train.run_dir import load_checkpoint

    result = run(_config("social", 2), tmp_path / "social", progress=False)
    rows = read_proposals(result.paths.proposals)
    metrics = read_metrics(result.paths.metrics)
    codes = [row.configuration for row in rows]
    assert len(codes) == len(set(codes)) >= 2
    assert {row.kind for row in rows} == {"frontier", "beyond"}
    assert all(row.label in (*CLASS_NAMES, "other") for row in rows)
    for earlier, later in itertools.pairwise(rows):
        assert (earlier.epoch, earlier.episode, earlier.env_step) <= (
            later.epoch,
            later.episode,
            later.env_step,
        )
    by_epoch = {int(row["epoch"]): row for row in metrics}
    for row in rows:
        assert 1 <= row.epoch <= 2 and row.env_step <= by_epoch[row.epoch]["env_steps"]
        assert row.episode <= by_epoch[row.epoch]["episodes"]
        if row.epoch > 1:  # proposed after the previous epoch's end
            assert row.env_step > by_epoch[row.epoch - 1]["env_steps"]
    # the logged configurations are exactly the goals the memory marks as told by the partner
    memory = load_checkpoint(result.paths.latest)["trainer"]["memory"]
    told = {key for key, flag in zip(memory["keys"], memory["told"], strict=True) if flag}
    assert set(codes) == told
    # a class count of the log never exceeds the proposals of that class the metrics count
    for name in CLASS_NAMES:
        column = f"proposed/{name}"
        if column in metrics[-1]:
            assert sum(row.label == name for row in rows) <= metrics[-1][column]
    individual = run(_config("individual", 1), tmp_path / "individual", progress=False)
    assert not individual.paths.proposals.exists()


def test_report_table2_matches_the_runs(tmp_path: Path) -> None:
    from hme.experiments.report import write_report

    root = tmp_path / "sweep"
    for preset in ("social", "individual", "hme-fixed-50"):
        run(_config(preset, 1, seed=0), root / preset / "seed0", progress=False)
    report = write_report(root, reference="individual")
    table = json.loads((report.parent / "table2.json").read_text())
    for preset in ("social", "individual", "hme-fixed-50"):
        expected = _last(root / preset / "seed0")["social_fraction"]
        assert table["rows"]["social_fraction"][preset]["values"] == pytest.approx([expected])
    assert table["rows"]["social_fraction"]["social"]["values"][0] > 0.0
    assert table["rows"]["social_fraction"]["individual"]["values"] == [0.0]
    assert "% social episodes" in report.read_text()


def test_explore_act_is_random_only_for_exploring_worlds() -> None:
    from hme.fetch.episodes import explore_act

    def policy(obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return np.full((obs.shape[0], 4), 0.25, dtype=np.float32)

    mask = np.array([False, True, False, True])
    act = explore_act(policy, mask, np.random.default_rng(0))
    first = act(np.zeros((4, 3)), np.zeros((4, 2)), np.zeros((4, 2)))
    second = act(np.zeros((4, 3)), np.zeros((4, 2)), np.zeros((4, 2)))
    assert (first[~mask] == 0.25).all()
    assert (np.abs(first[mask]) <= 1.0).all() and not np.allclose(first[mask], 0.25)
    assert not np.allclose(first[mask], second[mask])  # fresh noise at every step


@pytest.mark.parametrize("preset", ["go-explore-uniform", "go-explore-social"])
def test_go_explore_explores_after_the_stepping_stone(preset: str, tmp_path: Path) -> None:
    last = _last(run(_config(preset, 1), tmp_path / "run", progress=False).paths.root)
    assert last["go_explore_episodes"] >= 1 and last["explore_rollouts"] >= 1
    assert last["explore_rollouts"] <= last["go_explore_episodes"]
    assert last["social_fraction"] == 0.0 and last["internalized_goals"] == 0


def test_acl_lp_trains_the_competence_net_and_never_asks(tmp_path: Path) -> None:
    last = _last(run(_config("acl-lp", 2), tmp_path / "run", progress=False).paths.root)
    assert last["aux/competence"] > 0 and last["lp/goals"] >= 1
    assert last["query_proba"] == 0.0 and last["social_fraction"] == 0.0


@pytest.mark.parametrize("skip", [True, False])
def test_an_episode_that_starts_at_its_frontier_goal_goes_beyond_at_once(skip: bool) -> None:
    """With the minimal goal space at 2 blocks the only stepping stone is the blocks apart, where most resets
    start: with ``skip_satisfied_goals`` the first rollout pursues the partner's beyond goal (a stack), not a
    frontier goal it already satisfies; without it (the paper's text), the frontier goal itself."""
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.learning_progress import ActiveQueryConfig, QueryProbability
    from hme.agent.semantic_graph import SemanticGraph
    from hme.envs.vector import FetchManipulateVectorEnv
    from hme.fetch.episodes import EpisodeRunner, PlannerSettings, Profile
    from hme.fetch.social import BEYOND, FRONTIER, SocialConfig, SocialEpisodes
    from hme.goals.spaces import load_goal_space
    from hme.semantics.configuration import Configuration, pack_configurations

    apart = Configuration.coplanar(2).to_array()[None]
    apart_key = int(pack_configurations(apart)[0])
    memory = GoalMemory(apart.shape[1], np.int8)
    memory.add_reached([apart_key], apart)
    social = SocialEpisodes(2, SocialConfig(), QueryProbability(ActiveQueryConfig(beta=0.0)), memory, seed=0)
    social.observe(apart)
    social.allowed = True
    env = FetchManipulateVectorEnv(6, n_blocks=2, num_threads=1)
    still = lambda obs, achieved, goal: np.zeros((obs.shape[0], 4), dtype=np.float32)  # noqa: E731
    runner = EpisodeRunner(
        env, 5, 3, PlannerSettings("direct", 0.0, 5, 10), "always", skip_satisfied_goals=skip
    )
    batches: list = []
    runner.collect(
        1, still, memory, SemanticGraph(), np.random.default_rng(0), batches.append, Profile(), social
    )
    env.close()
    starts, goals, _ = batches[0].codes()
    at_frontier = starts == apart_key
    assert at_frontier.sum() >= 4  # most resets start apart
    if skip:
        np.testing.assert_array_equal(batches[0].phase[at_frontier], BEYOND)
        space = load_goal_space("minimal", 2)
        stacks = [space.node(int(i)).to_array() for i in space.successor_indices(space.index(apart[0]))]
        assert set(goals[at_frontier].tolist()) <= set(pack_configurations(np.stack(stacks)).tolist())
        assert social.counts["beyond_attempts"] == at_frontier.sum()
    else:
        np.testing.assert_array_equal(batches[0].phase, FRONTIER)
        np.testing.assert_array_equal(goals, apart_key)
        assert social.counts["beyond_attempts"] == 0
    np.testing.assert_array_equal(batches[0].phase[~at_frontier], FRONTIER)


def test_observe_mode_measures_progress_without_asking_and_chooses_beta(tmp_path: Path) -> None:
    """``trainer.queries.mode=observe``: the competence estimator trains and LP is estimated every N_e
    episodes, the agent never asks, and ``hme choose-beta`` turns the estimates into a beta."""
    from typer.testing import CliRunner

    from hme.agent.learning_progress import expected_share
    from hme.cli import COMMAND_MODULES, app

    observed = run(_config("hme-50", 3, ("trainer.queries.mode=observe",)), tmp_path / "obs", progress=False)
    rows = read_metrics(observed.paths.metrics)
    last = rows[-1]
    assert last["query_proba"] == 0.0 and last["social_fraction"] == 0.0 and last["social_episodes"] == 0
    assert last["aux/competence"] > 0 and last["lp/estimates"] >= 2
    estimates = sorted({(row["lp/estimates"], row["lp/mean_abs"]) for row in rows[1:] if row["lp/estimates"]})
    progress = [value for _, value in estimates]
    for name in COMMAND_MODULES:
        __import__(name)
    result = CliRunner().invoke(app, ["choose-beta", str(observed.paths.root), "--share", "0.2", "--json"])
    assert result.exit_code == 0, result.output
    chosen = json.loads(result.output)
    assert [e["lp_mean_abs"] for e in chosen["estimates"]] == progress
    assert expected_share(np.array(progress), chosen["beta"]) == pytest.approx(0.2, abs=1e-6)
    # several runs pool their estimates; --up-to-epoch keeps the estimates of the first epochs only
    first = next(row["epoch"] for row in rows if row["lp/estimates"] >= 1)
    early = sorted(
        {(r["lp/estimates"], r["lp/mean_abs"]) for r in rows[1:] if r["lp/estimates"] and r["epoch"] <= first}
    )
    root = str(observed.paths.root)
    pooled = CliRunner().invoke(
        app, ["choose-beta", root, root, "--share", "0.2", "--up-to-epoch", str(int(first)), "--json"]
    )
    assert pooled.exit_code == 0, pooled.output
    pooled_estimates = [e["lp_mean_abs"] for e in json.loads(pooled.output)["estimates"]]
    assert pooled_estimates == [value for _, value in early] * 2 and len(early) < len(progress)
    refused = CliRunner().invoke(app, ["choose-beta", root, "--up-to-epoch", "-1"])
    assert refused.exit_code == 2 and "--up-to-epoch must be >= 0, got -1" in refused.output
    # the agent that observes is the individual agent: the same rows but for the LP columns
    plain = run(_config("individual", 3), tmp_path / "plain", progress=False)
    for mine, theirs in zip(_comparable(rows), _comparable(read_metrics(plain.paths.metrics)), strict=True):
        shared = [key for key in theirs if not key.startswith(("lp/", "aux/"))]
        assert {key: mine[key] for key in shared} == {key: theirs[key] for key in shared}
    # a run that did not observe is refused with the way to measure
    refused = CliRunner().invoke(app, ["choose-beta", str(plain.paths.root)])
    assert refused.exit_code == 2 and "--set trainer.queries.mode=observe" in refused.output
