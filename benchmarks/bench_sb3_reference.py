"""Reference learner: Stable-Baselines3 SAC + HER on Fetch Manipulate, scored by the package's own evaluator.

Why: GANGSTR (SAC, graph networks, multi-criteria HER, planner) should be compared with a trusted,
independent implementation on the same task. This script trains SB3's SAC with its ``HerReplayBuffer``
(``MultiInputPolicy``, an MLP on the flat vector [observation, achieved goal, desired goal], HER 'future'
with ``n_sampled_goal`` 4) on ``hme/FetchManipulate-v0`` through :class:`ConfigurationGoalEnv`, a thin
goal-env wrapper:

* at each reset a goal is drawn from the evaluation classes of N blocks (a class uniformly, then a member
  uniformly, as the evaluation weighs classes), drawn again while the start configuration satisfies it;
* the reward is ``hme.rl.her.configuration_reward(--reward)`` (vectorised ``compute_reward``), the same
  convention as the package's learner; episodes never terminate and are truncated after
  ``--rollout-length`` steps (40, one rollout of our learner);
* the update-to-data ratio ``--utd`` is sampled transitions per env step, ``batch_size * gradient_steps /
  (train_freq * n_envs)`` in SB3's terms; by default that of the ``individual`` tiny preset.

Every ``--eval-every`` env steps the deterministic SB3 policy is scored by
``hme.fetch.evaluation.Evaluator.evaluate_classes`` with an empty semantic graph and goal memory. Protocol
``planner`` (default, the learner's default evaluation): with an empty graph every goal gets one direct
rollout of ``--rollout-length`` steps and succeeds when the configuration at its end equals the goal.
Protocol ``direct``: the goal for ``--rollout-length`` steps with early stop (success = matched at any step,
an easier score). The curve plots ``sr_nontrivial/<class>`` (starts that do not satisfy the goal already).

Defaults match ``hme train --preset individual --scale tiny``: 2 blocks, 81 600 env steps (40 warm-up
episodes of random actions, then 10 epochs of 8 000 env steps), one evaluation per 8 000 env steps,
UTD 3.2, a replay of 200 000 transitions.

Usage::

    python benchmarks/bench_sb3_reference.py --seed 0 --out runs/sb3-reference/seed0 \
        [--n-blocks 2 --env-steps 81600 --eval-every 8000 --reward incremental] [--compare RUN_DIR]
    python benchmarks/bench_sb3_reference.py --out runs/sb3-reference/seed0 --plot-only --compare RUN_DIR

Writes ``metrics.csv``, ``config.json`` and ``curve.png`` into ``--out``. Needs the ``bench`` extra
(``pip install "help-me-explore[bench]"``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import sys
import time
from dataclasses import asdict
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np

if TYPE_CHECKING:
    from stable_baselines3 import SAC

    from hme.fetch.evaluation import Evaluator

SB3_MISSING = 'stable-baselines3 is not installed; run: pip install "help-me-explore[bench]"'
METRIC_PREFIXES = ("sr/", "sr_nontrivial/")
SB3_LOGGED = ("train/ent_coef", "train/critic_loss", "train/actor_loss")


class ConfigurationGoalEnv(gymnasium.Wrapper):
    """Goal env for SB3's HER: evaluation-class goals, float32 observation dict, configuration reward.

    Args:
        env: a single ``FetchManipulateEnv`` (possibly wrapped, e.g. by ``TimeLimit``).
        reward: 'incremental' or 'sparse', through ``hme.rl.her.configuration_reward``.
        seed: seed of the goal draws (re-seeded from the reset seed when one is given).
    """

    def __init__(self, env: gymnasium.Env, reward: str, seed: int = 0) -> None:
        from hme.goals.evaluation import class_names
        from hme.rl.her import configuration_reward

        super().__init__(env)
        self.n_blocks = int(env.unwrapped.n_blocks)
        self.class_names = class_names(self.n_blocks)
        self.reward_fn = configuration_reward(reward)
        self.observation_space = gymnasium.spaces.Dict(
            {
                key: gymnasium.spaces.Box(
                    space.low.astype(np.float32), space.high.astype(np.float32), dtype=np.float32
                )
                for key, space in env.observation_space.spaces.items()
            }
        )
        self._goal_rng = np.random.default_rng([seed, 1])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict]:
        """Reset the world, then draw a goal the start configuration does not satisfy."""
        from hme.goals.evaluation import sample_goals

        if seed is not None:
            self._goal_rng = np.random.default_rng([seed, 1])
        obs, info = self.env.reset(seed=seed, options=options)
        start = np.asarray(obs["achieved_goal"])
        for _ in range(1000):
            name = self.class_names[int(self._goal_rng.integers(len(self.class_names)))]
            goal = sample_goals(self.n_blocks, 1, self._goal_rng, classes=(name,))[name][0]
            if not np.array_equal(goal, start):
                break
        else:
            raise RuntimeError("every drawn goal is satisfied by the start configuration")
        obs = self.env.unwrapped.set_goal(goal)
        info = {**info, "is_success": False}
        return self._cast(obs), info

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """One env step; the reward is recomputed with the chosen configuration reward."""
        obs, _, terminated, truncated, info = self.env.step(action)
        obs = self._cast(obs)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: object) -> np.ndarray:
        """Vectorised reward of (achieved, desired) over any leading batch shape (float32), as HER needs."""
        return np.asarray(self.reward_fn(achieved_goal, desired_goal), dtype=np.float32)

    @staticmethod
    def _cast(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {key: np.asarray(value, dtype=np.float32) for key, value in obs.items()}


def tiny_preset_defaults() -> dict[str, float]:
    """What the ``individual`` tiny preset uses, so that a default run matches it: UTD (transitions per
    env step), warm-up env steps, replay size, env steps of one epoch (one evaluation) and of the run."""
    from hme.config.presets import resolve

    config = resolve("individual", "tiny")
    trainer = config.trainer
    steps_per_cycle = trainer.worlds * trainer.rollouts_per_world * trainer.rollout_length
    warmup = trainer.warmup_episodes * trainer.rollout_length
    epoch = trainer.cycles_per_epoch * steps_per_cycle
    return {
        "utd": trainer.updates_per_cycle * trainer.sac.batch_size / steps_per_cycle,
        "learning_starts": warmup,
        "buffer_size": trainer.replay.capacity_transitions,
        "eval_every": epoch,
        "env_steps": warmup + config.epochs * epoch,
    }


def train_schedule(utd: float, batch_size: int, n_envs: int, train_freq: int | None) -> tuple[int, int]:
    """(train_freq, gradient_steps) with ``batch_size * gradient_steps / (train_freq * n_envs) == utd``."""
    if utd <= 0:
        raise ValueError(f"--utd must be positive, got {utd}")
    ratio = Fraction(str(utd)) * n_envs / batch_size  # gradient steps per SB3 (vector) step
    if train_freq is None:
        ratio = ratio.limit_denominator(100_000)
        return ratio.denominator, ratio.numerator
    gradient_steps = max(1, round(float(ratio * train_freq)))
    return train_freq, gradient_steps


def make_vec_env(args: argparse.Namespace) -> Any:
    """The SB3 training env: ``n_envs`` wrapped goal envs in a ``DummyVecEnv`` (each with a ``Monitor``)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    import hme.envs.registration as registration

    registration.register_envs()

    def factory(index: int) -> Any:
        def build() -> gymnasium.Env:
            env = gymnasium.make(
                registration.FETCH_MANIPULATE_ID,
                n_blocks=args.n_blocks,
                reward_type=args.reward,
                max_episode_steps=args.rollout_length,
            )
            return Monitor(ConfigurationGoalEnv(env, args.reward, seed=args.seed + index))

        return build

    return DummyVecEnv([factory(i) for i in range(args.n_envs)])


def make_evaluator(args: argparse.Namespace) -> Evaluator:
    """The package's class evaluator on its own vector env (one physics thread)."""
    from hme.envs.vector import FetchManipulateVectorEnv
    from hme.fetch.evaluation import EvalSettings, Evaluator

    settings = EvalSettings(
        protocol=args.protocol,
        goals_per_class=20,
        rollout_length=args.rollout_length,
        direct_steps=args.rollout_length,
        max_path_nodes=10,
        stability_window=10,
        max_worlds=256,
        nontrivial_per_class=40,
    )

    def make_env(k: int) -> FetchManipulateVectorEnv:
        return FetchManipulateVectorEnv(k, n_blocks=args.n_blocks, num_threads=1)

    return Evaluator(args.n_blocks, settings, make_env)


def evaluate(model: SAC, evaluator: Evaluator, n_blocks: int, rng: np.random.Generator) -> dict[str, float]:
    """``sr/<class>``, ``sr_nontrivial/<class>`` and their global means of SB3's deterministic policy."""
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.semantic_graph import SemanticGraph
    from hme.fetch.episodes import Profile
    from hme.semantics.layout import layout

    def act(obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        batch = {
            "observation": np.asarray(obs, dtype=np.float32),
            "achieved_goal": np.asarray(achieved, dtype=np.float32),
            "desired_goal": np.asarray(goal, dtype=np.float32),
        }
        actions, _ = model.predict(batch, deterministic=True)
        return np.asarray(actions, dtype=np.float32).reshape(obs.shape[0], 4)

    memory = GoalMemory(layout(n_blocks).dim, np.int8)
    metrics = evaluator.evaluate_classes(act, SemanticGraph(), memory, rng, Profile())
    return {
        key: value
        for key, value in metrics.items()
        if key.startswith(METRIC_PREFIXES) or key in ("global_sr", "global_sr_nontrivial")
    }


def sb3_logged(model: SAC) -> dict[str, float]:
    """SB3's latest ``train/*`` values, the success share of recent training episodes and their return."""
    logger = getattr(model, "_logger", None)  # set by the first ``learn``
    logged = logger.name_to_value if logger is not None else {}
    values: dict[str, float] = {key: float(logged[key]) for key in SB3_LOGGED if key in logged}
    values["updates"] = int(model._n_updates)
    if model.ep_success_buffer:
        values["rollout/success_rate"] = float(np.mean(model.ep_success_buffer))
    if model.ep_info_buffer:
        values["rollout/ep_rew_mean"] = float(np.mean([info["r"] for info in model.ep_info_buffer]))
    return values


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """All rows, columns in order of first appearance (missing cells empty)."""
    columns: list[str] = []
    for row in rows:
        columns += [key for key in row if key not in columns]
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """A ``metrics.csv`` as column -> float array (empty or non-numeric cells are NaN)."""

    def number(text: str) -> float:
        try:
            return float(text)
        except ValueError:
            return math.nan

    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    columns = list(rows[0]) if rows else []
    return {name: np.array([number(row.get(name) or "") for row in rows]) for name in columns}


def compare_label(run_dir: Path) -> str:
    """``<preset> seed <k>`` from the compared run's ``config.json``, else its last two path parts."""
    try:
        config = json.loads((run_dir / "config.json").read_text())
        return f"{config['preset']} seed {config['seed']}"
    except (OSError, ValueError, KeyError):
        return "/".join(run_dir.resolve().parts[-2:])


def plot(out: Path, compare: Path | None, label: str) -> Path:
    """``curve.png``: sr_nontrivial per class vs env steps, SB3 solid, the compared run dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ours = read_csv(out / "metrics.csv")
    other = read_csv(compare / "metrics.csv") if compare is not None else None
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    classes = [name.split("/", 1)[1] for name in ours if name.startswith("sr_nontrivial/")]
    other_prefix = "sr_nontrivial/"
    if other is not None and not any(name.startswith(other_prefix) for name in other):
        other_prefix = "sr/"
        print(f"note: {compare}/metrics.csv has no sr_nontrivial columns; plotting its sr/<class> instead")
    other_label = compare_label(compare) if compare is not None else ""
    for index, name in enumerate(classes):
        colour = f"C{index}"
        ax.plot(
            ours["env_steps"], ours[f"sr_nontrivial/{name}"], "-o", ms=3, color=colour, label=f"SB3 {name}"
        )
        if other is not None and f"{other_prefix}{name}" in other:
            ax.plot(
                other["env_steps"],
                other[f"{other_prefix}{name}"],
                "--s",
                ms=3,
                color=colour,
                label=f"{other_label} {name}" + (" (sr)" if other_prefix == "sr/" else ""),
            )
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate from non-trivial starts")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title(label, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    path = out / "curve.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options; None defaults (budget, evaluation period, UTD, warm-up, replay size) are the
    ``individual`` tiny preset's."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-blocks", type=int, default=2)
    parser.add_argument("--env-steps", type=int, default=None, help="training budget in env steps")
    parser.add_argument("--eval-every", type=int, default=None, help="env steps between evaluations")
    parser.add_argument("--rollout-length", type=int, default=40, help="episode truncation (steps)")
    parser.add_argument("--reward", choices=("incremental", "sparse"), default="incremental")
    parser.add_argument("--protocol", choices=("planner", "direct"), default="planner")
    parser.add_argument("--utd", type=float, default=None, help="sampled transitions per env step")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--train-freq", type=int, default=None, help="SB3 steps between trainings")
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--gamma", type=float, default=0.98)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--tau", type=float, default=0.05)
    parser.add_argument("--ent-coef", default="auto", help="'auto' (SB3) or a fixed value, e.g. 0.2")
    parser.add_argument("--net-arch", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--learning-starts", type=int, default=None, help="random-action env steps first")
    parser.add_argument("--buffer-size", type=int, default=None, help="replay capacity (transitions)")
    parser.add_argument("--n-sampled-goal", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--compare", type=Path, default=None, help="a run dir whose metrics.csv to overlay")
    parser.add_argument("--plot-only", action="store_true", help="only redraw curve.png from --out")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    """Train, evaluate every ``--eval-every`` env steps, write metrics, config and the figure."""
    args = parse_args(argv)
    if args.plot_only:
        config = json.loads((args.out / "config.json").read_text())
        print(f"wrote {plot(args.out, args.compare, config['figure_title'])}")
        return
    try:
        import stable_baselines3
        from stable_baselines3 import SAC, HerReplayBuffer
    except ImportError:
        sys.exit(SB3_MISSING)
    import torch

    import hme

    defaults = tiny_preset_defaults()
    args.env_steps = int(defaults["env_steps"] if args.env_steps is None else args.env_steps)
    args.eval_every = int(defaults["eval_every"] if args.eval_every is None else args.eval_every)
    if args.env_steps < 0 or args.eval_every < 1:
        sys.exit(
            f"error: need --env-steps >= 0 and --eval-every >= 1, got {args.env_steps}, {args.eval_every}"
        )
    utd = defaults["utd"] if args.utd is None else args.utd
    learning_starts = int(
        defaults["learning_starts"] if args.learning_starts is None else args.learning_starts
    )
    buffer_size = int(defaults["buffer_size"] if args.buffer_size is None else args.buffer_size)
    train_freq, gradient_steps = train_schedule(utd, args.batch_size, args.n_envs, args.train_freq)
    actual_utd = args.batch_size * gradient_steps / (train_freq * args.n_envs)
    if not math.isclose(actual_utd, utd):
        print(f"note: --train-freq {train_freq} gives utd {actual_utd:g}, not the requested {utd:g}")
    torch.set_num_threads(args.torch_threads)
    ent_coef: str | float = args.ent_coef if args.ent_coef.startswith("auto") else float(args.ent_coef)

    args.out.mkdir(parents=True, exist_ok=True)
    env = make_vec_env(args)
    evaluator = make_evaluator(args)
    model = SAC(
        "MultiInputPolicy",
        env,
        learning_rate=args.lr,
        buffer_size=buffer_size,
        learning_starts=learning_starts,
        batch_size=args.batch_size,
        tau=args.tau,
        gamma=args.gamma,
        train_freq=(train_freq, "step"),
        gradient_steps=gradient_steps,
        ent_coef=ent_coef,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": args.n_sampled_goal, "goal_selection_strategy": "future"},
        policy_kwargs={"net_arch": list(args.net_arch)},
        seed=args.seed,
        device=args.device,
        verbose=0,
    )
    title = (
        f"SB3 SAC+HER, {args.n_blocks} blocks, {args.reward} reward, utd {actual_utd:g}, seed {args.seed}; "
        f"eval '{args.protocol}' (empty graph), {args.rollout_length} steps"
    )
    config = {
        "command": " ".join([sys.executable, *sys.argv]),
        "args": {key: str(value) if isinstance(value, Path) else value for key, value in vars(args).items()},
        "env_id": "hme/FetchManipulate-v0",
        "goal_distribution": "class uniform, then member uniform (hme.goals.evaluation.sample_goals); "
        "redrawn while the start configuration satisfies it",
        "utd": actual_utd,
        "train_freq_steps": train_freq,
        "gradient_steps": gradient_steps,
        "learning_starts": learning_starts,
        "buffer_size": buffer_size,
        "her": {"n_sampled_goal": args.n_sampled_goal, "goal_selection_strategy": "future"},
        "eval_settings": asdict(evaluator.settings),
        "eval_note": (
            "planner protocol with an empty graph: one direct rollout per goal, success = configuration "
            "at its end equals the goal (the learner's default evaluation)"
            if args.protocol == "planner"
            else "direct protocol: success = goal matched at any step of the rollout (early stop)"
        ),
        "figure_title": title,
        "versions": {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "hme": hme.__version__,
            "python": platform.python_version(),
        },
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "loadavg": os.getloadavg()},
        "sb3_device": str(model.device),
    }
    (args.out / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    print(
        f"SB3 {stable_baselines3.__version__} SAC+HER on {args.n_blocks} blocks: utd {actual_utd:g} "
        f"(batch {args.batch_size} x {gradient_steps} gradient steps every {train_freq * args.n_envs} "
        "env steps), "
        f"learning_starts {learning_starts}, buffer {buffer_size}, eval protocol '{args.protocol}'",
        flush=True,
    )

    eval_rng = np.random.default_rng([args.seed, 2])
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    train_s = eval_s = 0.0
    try:
        while True:
            tick = time.perf_counter()
            scores = evaluate(model, evaluator, args.n_blocks, eval_rng)
            eval_s += time.perf_counter() - tick
            steps = int(model.num_timesteps)
            row: dict[str, Any] = {
                "env_steps": steps,
                "wall_s": time.perf_counter() - start,
                "train_s": train_s,
                "eval_s": eval_s,
                "env_steps_per_s": steps / train_s if train_s > 0 else math.nan,
                **scores,
                **sb3_logged(model),
            }
            rows.append(row)
            write_csv(args.out / "metrics.csv", rows)
            nontrivial = " ".join(
                f"{key.split('/', 1)[1]} {value:.2f}"
                for key, value in scores.items()
                if key.startswith("sr_nontrivial/")
            )
            losses = " ".join(f"{key.split('/', 1)[1]} {row[key]:.3g}" for key in SB3_LOGGED if key in row)
            print(
                f"env_steps {steps:>8d} | {row['env_steps_per_s']:6.1f} steps/s (training) | "
                f"sr_nontrivial {nontrivial} | global {scores['global_sr_nontrivial']:.2f} "
                f"(sr {scores['global_sr']:.2f}) | {losses} | wall {row['wall_s']:.0f}s",
                flush=True,
            )
            if steps >= args.env_steps:
                break
            tick = time.perf_counter()
            target = min((steps // args.eval_every + 1) * args.eval_every, args.env_steps)
            model.learn(total_timesteps=target - steps, reset_num_timesteps=steps == 0, log_interval=None)
            train_s += time.perf_counter() - tick
    finally:
        evaluator.close()
        env.close()
    print(
        f"wrote {args.out / 'metrics.csv'}, {args.out / 'config.json'}, {plot(args.out, args.compare, title)}"
    )


if __name__ == "__main__":
    main()
