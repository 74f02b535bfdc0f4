"""The Fetch trainer end to end: presets, runs, determinism, resume, evaluation options, checkpoints.

Runs are tiny (2 blocks, 2 worlds, short rollouts, a handful of updates) but real: MuJoCo worlds, torch
networks, real run directories.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fetch_settings import SMALL_FETCH, comparable_rows
from hme.config.presets import resolve
from hme.config.run import ConfigError
from hme.train.run_dir import read_metrics
from hme.train.runner import evaluate_run, resume_config, run

SMALL = SMALL_FETCH


def _config(preset: str, epochs: int, extra: tuple[str, ...] = ()):
    return resolve(preset, "tiny", [*SMALL, *extra], seed=3, epochs=epochs)


_comparable = comparable_rows


def test_presets_resolve_at_every_scale() -> None:
    paper = resolve("individual", "paper")
    assert paper.trainer.n_blocks == 5 and paper.trainer.worlds == 24
    assert paper.trainer.sac.batch_size == 24 * 256 and paper.trainer.planner == "graph"
    authors = resolve("individual-authors-code", "paper")
    assert authors.trainer.planner == "direct" and authors.trainer.rollout_length == 200
    assert authors.trainer.network.kind == "relation" and authors.trainer.sac.gamma == 0.98
    tiny = resolve("individual-authors-code", "tiny")
    assert tiny.trainer.n_blocks == 2 and tiny.trainer.sac.gamma == 0.98 and tiny.trainer.network.hidden == 64
    small = resolve("hme-50", "small")
    assert small.trainer.n_blocks == 3 and small.trainer.queries.window_episodes == 200
    # A scale sets sizes only: every algorithmic field keeps the default of the paper scale.
    from hme.fetch.presets import _SCALE_SIZES, AUTHORS_CODE_DEVIATIONS

    size_fields = {"n_blocks", "worlds", "cycles_per_epoch", "updates_per_cycle", "network", "sac", "replay"}
    for sizes in _SCALE_SIZES.values():
        assert set(sizes) <= size_fields
        assert set(sizes["network"]) == {"hidden"} and set(sizes["sac"]) == {"batch_size"}
    small_authors = resolve("individual-authors-code", "small")
    for field, (_, authors_value, _) in AUTHORS_CODE_DEVIATIONS.items():
        section, _, key = field.partition(".")
        if field in ("worlds", "sac.batch_size"):
            continue  # sizes
        value = (
            getattr(getattr(small_authors.trainer, section), key)
            if key
            else getattr(small_authors.trainer, section)
        )
        assert value == authors_value, field
    with pytest.raises(ConfigError, match="no 'small' scale"):
        resolve("maze-four-rooms-p10", "small")


def _field(trainer, field: str):
    section, _, key = field.partition(".")
    return getattr(getattr(trainer, section), key) if key else getattr(trainer, section)


@pytest.mark.parametrize("scale", ["tiny", "small", "paper"])
def test_learning_departures_are_the_default_of_every_scale(scale: str) -> None:
    """``individual`` and the presets built on it carry every departure; ``individual-paper-text`` the paper's
    values; the two differ in nothing else."""
    from hme.config.run import config_differences
    from hme.fetch.presets import LEARNING_DEPARTURES

    paper_text = resolve("individual-paper-text", scale)
    for preset in ("individual", "hme-50", "social", "acl-lp"):
        config = resolve(preset, scale)
        for field, (paper_value, value, _) in LEARNING_DEPARTURES.items():
            assert _field(config.trainer, field) == value, (preset, field)
            assert _field(paper_text.trainer, field) == paper_value, field
    changed = config_differences(paper_text, resolve("individual", scale))
    differences = {line.split(":")[0] for line in changed}
    assert differences == {"preset", *(f"trainer.{field}" for field in LEARNING_DEPARTURES)}


def test_bad_trainer_key_fails_before_running() -> None:
    with pytest.raises(ConfigError, match="rollout_lenght"):
        resolve("individual", "tiny", ["trainer.rollout_lenght=3"])
    with pytest.raises(ConfigError, match="planner"):
        resolve("individual", "tiny", ["trainer.planner=teleport"])


@pytest.mark.parametrize("preset", ["individual", "individual-authors-code"])
def test_resumed_run_equals_uninterrupted_run(preset: str, tmp_path: Path) -> None:
    """2 epochs in one go == 1 epoch + resume + 1 epoch (every column but timing), so checkpoints hold the
    whole state (weights, optimisers, normaliser, replay, goal memory, graph, worlds, RNGs)."""
    whole = run(_config(preset, 2), tmp_path / "whole", progress=False)
    assert whole.finished
    split_dir = tmp_path / "split"
    run(_config(preset, 1), split_dir, progress=False)
    resumed = run(resume_config(split_dir, epochs=2), split_dir, resume=True, progress=False)
    assert resumed.finished
    rows_whole = read_metrics(whole.paths.metrics)
    rows_split = read_metrics(split_dir / "metrics.csv")
    assert [row["epoch"] for row in rows_split] == [0, 1, 2]
    assert _comparable(rows_split) == _comparable(rows_whole)
    last = rows_whole[-1]
    for column in ("episodes", "env_steps", "updates", "global_sr", "known_goals", "graph_edges", "sr/C1"):
        assert column in last
    for phase in ("physics", "inference", "updates", "bookkeeping"):
        assert last[f"profile/{phase}"] >= 0.0
    assert last["updates"] % 3 == 0 and last["updates"] >= 2 * 2 * 3  # 3 per cycle, warm-up cycles too
    assert last["episodes"] >= 2 * 2 * 2  # at least one episode per world and cycle (warm-up included)


def test_same_seed_same_metrics_other_seed_differs(tmp_path: Path) -> None:
    a = read_metrics(run(_config("individual", 1), tmp_path / "a", progress=False).paths.metrics)
    b = read_metrics(run(_config("individual", 1), tmp_path / "b", progress=False).paths.metrics)
    assert _comparable(a) == _comparable(b)
    other = resolve("individual", "tiny", SMALL, seed=4, epochs=1)
    c = read_metrics(run(other, tmp_path / "c", progress=False).paths.metrics)
    assert _comparable(c) != _comparable(a)


def test_eval_options_and_oracle_coverage(tmp_path: Path) -> None:
    result = run(_config("individual", 1, ("checkpoint_every=1",)), tmp_path / "run", progress=False)
    periodic = evaluate_run(result.paths.root, checkpoint="epoch_1")  # no replay in periodic checkpoints
    assert periodic["epoch"] == 1 and "global_sr" in periodic["metrics"]
    oracle = evaluate_run(result.paths.root, {"goals": "oracle"})["metrics"]
    assert oracle["oracle/size"] == 4  # the 2-block oracle space
    assert 0 <= oracle["oracle/known"] <= oracle["known_goals"]
    assert oracle["oracle/coverage"] == pytest.approx(oracle["oracle/known"] / 4)
    assert (tmp_path / "run" / "evals").is_dir()
    with pytest.raises(ValueError, match="goals must be one of"):
        evaluate_run(result.paths.root, {"goals": "everything"})
    with pytest.raises(ValueError, match="unknown evaluation option"):
        evaluate_run(result.paths.root, {"steps": 3})


def _evaluation_columns(metrics: dict[str, float]) -> dict[str, object]:
    return _comparable([{k: v for k, v in metrics.items() if not k.startswith("profile/")}])[0]


def test_hme_eval_reproduces_the_runs_own_rows(tmp_path: Path) -> None:
    """``evaluate_run`` of the epoch-k checkpoint gives the epoch-k row (the same starts and goals); a seed
    draws other ones, reproducibly."""
    result = run(_config("individual", 2, ("checkpoint_every=1",)), tmp_path / "run", progress=False)
    rows = read_metrics(result.paths.metrics)
    for checkpoint, epoch in (("epoch_1", 1), ("latest", 2)):
        evaluation = evaluate_run(result.paths.root, checkpoint=checkpoint)
        assert evaluation["epoch"] == epoch
        metrics = _evaluation_columns(evaluation["metrics"])
        row = _comparable([rows[epoch]])[0]
        assert metrics == {key: row[key] for key in metrics}, f"{checkpoint} differs from row {epoch}"
    fresh = evaluate_run(result.paths.root, seed=5)
    assert fresh["options"] == {"seed": 5}
    assert _evaluation_columns(fresh["metrics"]) == _evaluation_columns(
        evaluate_run(result.paths.root, seed=5)["metrics"]
    )
    with pytest.raises(ValueError, match="set from the checkpoint"):
        evaluate_run(result.paths.root, {"epoch": 1})
    # a checkpoint written before evaluations stopped keeping a stream of their own still loads
    import torch

    old = torch.load(result.paths.latest, weights_only=False)
    old["trainer"]["rngs"]["eval_rng"] = np.random.default_rng(0).bit_generator.state
    torch.save(old, result.paths.checkpoints / "epoch_9.pt")
    legacy = evaluate_run(result.paths.root, checkpoint="epoch_9")
    assert _evaluation_columns(legacy["metrics"]) == _evaluation_columns(
        evaluate_run(result.paths.root)["metrics"]
    )


def test_goal_memory_holds_only_stable_reached_configurations(tmp_path: Path) -> None:
    """Every known goal is a valid resting configuration, and the graph's nodes include them."""
    import torch

    from hme.semantics.configuration import pack_configurations, valid_configurations

    result = run(_config("individual", 1), tmp_path / "run", progress=False)
    state = torch.load(result.paths.latest, weights_only=False)["trainer"]
    goals = np.asarray(state["memory"]["goals"])
    assert goals.shape[0] >= 1
    assert valid_configurations(goals).all()
    nodes = set(state["graph"]["nodes"])
    assert set(pack_configurations(goals).tolist()) <= nodes
    replay = state["replay"]
    assert replay["achieved"].dtype == np.int8 and replay["obs"].dtype == np.float32


def test_physics_threads_do_not_change_results(tmp_path: Path) -> None:
    """The 2-core option the trainer uses (physics on 2 threads, sequential learner) stays deterministic."""
    one = run(_config("individual", 1, ("trainer.physics_threads=1",)), tmp_path / "one", progress=False)
    two = run(_config("individual", 1, ("trainer.physics_threads=2",)), tmp_path / "two", progress=False)
    assert _comparable(read_metrics(one.paths.metrics)) == _comparable(read_metrics(two.paths.metrics))


def test_api_loads_acts_evaluates_and_renders(tmp_path: Path) -> None:
    from hme.api import load_run, render_run
    from hme.envs.render import RenderingUnavailableError

    result = run(_config("individual", 1), tmp_path / "run", progress=False)
    with load_run(result.paths.root) as agent:
        assert agent.epoch == 1
        obs = np.zeros((3, 40), dtype=np.float32)
        goals = -np.ones((3, 5), dtype=np.float32)
        actions = agent.act(obs, goals, goals)
        assert actions.shape == (3, 4) and np.all(np.abs(actions) <= 1)
        np.testing.assert_array_equal(actions, agent.act(obs, goals, goals))  # deterministic by default
        assert set(agent.evaluate()) >= {"global_sr", "sr/C1", "sr/S2", "known_goals"}
    try:
        video = render_run(result.paths.root, tmp_path / "agent.gif", width=64, height=64)
    except RenderingUnavailableError as exc:
        pytest.skip(f"no headless OpenGL: {exc}")
    import imageio.v2 as imageio

    frames = imageio.mimread(video)
    # one goal per 2-block class (C1, S2), at least one 12-step rollout each, one frame per step
    assert len(frames) >= 2 * 12 and len(frames) % 12 == 0
    assert frames[0].shape[:2] == (64, 64)


def test_episode_runner_follows_paths_and_stops_at_the_first_failure() -> None:
    """Worlds pursue the planned path's first sub-goal; a failed sub-goal ends the episode, so with a still
    arm (blocks never move) every rollout of a far-apart start aims at the path's first step, never beyond."""
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.semantic_graph import SemanticGraph
    from hme.envs.vector import FetchManipulateVectorEnv
    from hme.fetch.episodes import EpisodeRunner, PlannerSettings, Profile
    from hme.semantics.configuration import pack_configurations

    far, close, stack = (
        np.array(c, dtype=np.int8) for c in ([-1, -1, -1, 1, 1], [1, -1, -1, 1, 1], [1, 1, -1, -1, 1])
    )
    far_key, close_key, stack_key = pack_configurations(np.stack([far, close, stack])).tolist()
    graph = SemanticGraph()
    graph.add_nodes([far_key, close_key, stack_key])
    graph.add_edges([far_key, close_key], [close_key, stack_key])
    memory = GoalMemory(5)
    memory.add_reached([stack_key], stack[None])
    env = FetchManipulateVectorEnv(6, n_blocks=2, num_threads=1)
    still = lambda obs, achieved, goal: np.zeros((obs.shape[0], 4), dtype=np.float32)  # noqa: E731
    for mode, first_subgoal in (("graph", close_key), ("direct", stack_key)):
        runner = EpisodeRunner(env, 10, 5, PlannerSettings(mode, 0.0, 5, 10), "always")
        batches: list = []
        counts = runner.collect(3, still, memory, graph, np.random.default_rng(0), batches.append, Profile())
        seen = [batch.codes() for batch in batches]
        assert counts.rollouts == 18 and counts.env_steps == 180
        assert counts.episodes == 18  # every rollout fails, so every rollout starts an episode
        for starts, goals, ends in seen:
            np.testing.assert_array_equal(starts, ends)  # the arm is still: nothing moves
            expected = np.where(starts == far_key, first_subgoal, stack_key)
            np.testing.assert_array_equal(goals, expected)
    env.close()


def test_nontrivial_evaluation_starts_never_satisfy_their_goal() -> None:
    """C1 (2 blocks close) is satisfied by about 8 % of coplanar starts: the paper's sr/C1 counts those
    for a still arm, sr_nontrivial/C1 draws them again and scores a still arm 0."""
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.semantic_graph import SemanticGraph
    from hme.envs.vector import FetchManipulateVectorEnv
    from hme.fetch.episodes import Profile
    from hme.fetch.evaluation import EvalSettings, Evaluator
    from hme.goals.evaluation import sample_goals
    from hme.semantics.configuration import pack_configurations

    def still(obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return np.zeros((obs.shape[0], 4), dtype=np.float32)

    settings = EvalSettings("planner", 20, 12, 12, 3, 5, 256, nontrivial_per_class=40)
    evaluator = Evaluator(2, settings, lambda k: FetchManipulateVectorEnv(k, n_blocks=2, num_threads=1))
    try:
        goals = sample_goals(2, 120, np.random.default_rng(0), classes=["C1"])["C1"]
        args = (still, SemanticGraph(), np.random.default_rng(1), Profile())
        success, starts, _ = evaluator.pursue(goals, *args)
        assert 0 < success.sum() < 40  # some starts are already close: a still arm "succeeds"
        success, starts, _ = evaluator.pursue(goals, *args, nontrivial=True)
        assert not success.any()
        assert (starts != pack_configurations(goals, check=False)).all()
        metrics = evaluator.evaluate_classes(
            still, SemanticGraph(), GoalMemory(5, np.int8), np.random.default_rng(2), Profile()
        )
        assert metrics["sr_nontrivial/C1"] == metrics["global_sr_nontrivial"] == 0.0
    finally:
        evaluator.close()
