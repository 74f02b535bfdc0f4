"""The experiment runner: one run directory, one trainer, the epoch loop, metrics, checkpoints, resume.

``run(config, out_dir)`` evaluates once before training (epoch 0) and then, for each epoch:
``trainer.train_epoch(epoch)`` -> ``trainer.evaluate({"epoch": epoch})`` -> one fsynced ``metrics.csv`` row ->
``checkpoints/latest.pt`` (and ``epoch_<k>.pt`` every ``checkpoint_every`` epochs) -> ``status.json``.
A run killed at any moment resumes from its latest checkpoint; rows written after that checkpoint
are dropped and recomputed, so the resumed run's rows equal an uninterrupted run's.
"""

from __future__ import annotations

import logging
import random
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hme.config.run import (
    ConfigError,
    RunConfig,
    build_config,
    config_differences,
    from_json_dict,
    to_json_dict,
)
from hme.partners.registry import partner_problem
from hme.train.init_from import InitSource, load_init_source
from hme.train.run_dir import (
    CheckpointError,
    MetricsFile,
    RunDirError,
    RunPaths,
    build_checkpoint,
    load_checkpoint,
    read_config_json,
    resume_config,
    run_logging,
    save_checkpoint,
    write_json,
)
from hme.train.trainer import (
    EVAL_CONTEXT_OPTIONS,
    PROFILE_PREFIX,
    REQUIRED_TRAIN_KEYS,
    Trainer,
    TrainerContext,
    check_metrics,
    get_trainer,
)

if TYPE_CHECKING:
    from rich.console import Console

#: Metrics shown on the progress line and the epoch log line when the trainer reports them, under their
#: metrics.csv names, with what each is (the legend logged when training starts; docs/metrics.md).
PROGRESS_KEYS: tuple[tuple[str, str], ...] = (
    (
        "global_sr",
        "success rate over every evaluation goal, the paper's SR (Fetch: a goal already true at the "
        "start counts as reached, so an untrained 2-block agent scores about 0.075)",
    ),
    ("global_sr_nontrivial", "Fetch: success rate over goals not already true at the start (skill)"),
    ("known_goals", "goals in the agent's memory"),
    ("coverage", "maze: share of the cells known"),
    ("social_fraction", "share of the episodes so far that were social"),
    ("human_answers", "--partner human: queries the person answered so far"),
    ("fallback_answers", "--partner human: queries the simulated partner answered in the person's place"),
)


@dataclass(frozen=True)
class RunResult:
    """What :func:`run` leaves behind: the directory, the last epoch done and its metrics row."""

    paths: RunPaths
    epoch: int
    last_row: dict[str, float]
    finished: bool


def seed_global_rngs(seed: int, device: str) -> None:
    """Seed Python's, numpy's and torch's global RNGs from the run seed; one torch thread on the CPU.

    Trainers use their own Generators; this only makes stray uses of the global RNGs reproducible.
    """
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    if device == "cpu":
        torch.set_num_threads(1)
    else:
        torch.cuda.manual_seed_all(seed)


def _global_rng_state() -> dict[str, Any]:
    import torch

    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def _restore_global_rng_state(state: Mapping[str, Any]) -> None:
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])


def check_device(device: str) -> None:
    """Fail with :class:`ConfigError` when ``device`` is ``cuda`` and no GPU is visible."""
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(
                "device 'cuda' requested but torch.cuda.is_available() is False; use --device cpu"
            )


def build_trainer(config: RunConfig, context: TrainerContext) -> Trainer:
    """Construct the trainer registered for ``config.kind`` and check that it fits the protocol."""
    trainer = get_trainer(config.kind).factory(config, context)
    missing = [
        name
        for name in ("train_epoch", "evaluate", "state_dict", "load_state_dict", "close")
        if not callable(getattr(trainer, name, None))
    ]
    latest_only = getattr(trainer, "latest_only_state", None)
    if missing or not isinstance(latest_only, frozenset):
        trainer_close = getattr(trainer, "close", None)
        if callable(trainer_close):
            trainer_close()
        problems = [f"missing method(s) {', '.join(missing)}"] if missing else []
        if not isinstance(latest_only, frozenset):
            problems.append("latest_only_state is not a frozenset")
        raise TypeError(
            f"trainer of kind {config.kind!r} does not follow the Trainer protocol: {'; '.join(problems)}"
        )
    return trainer


def run(
    config: RunConfig,
    out_dir: Path,
    *,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    console: Console | None = None,
) -> RunResult:
    """Run (or resume) the experiment ``config`` in ``out_dir`` until ``config.epochs`` epochs are done.

    Args:
        config: the resolved configuration (e.g. from :func:`hme.config.presets.resolve`).
        out_dir: the run directory. A fresh run refuses an existing non-empty directory.
        resume: continue the run in ``out_dir`` from its latest checkpoint (or extend it to
            ``config.epochs``). ``config`` must equal the stored one except ``epochs``, unless ``force``.
        force: resume even though the config differs (the new config replaces ``config.json``).
            A refused resume (changed config, corrupt checkpoint, fewer epochs than done) writes nothing.
        progress: show a rich progress line.
        console: the rich console for log lines and the progress line (default: a new stderr console
            when ``progress`` is on; without progress and console, the log goes only to ``log.txt``).
    """
    paths = RunPaths(Path(out_dir))
    check_device(config.device)
    problem = partner_problem(config)
    if problem is not None:
        raise ConfigError(problem)
    if progress and console is None:
        from rich.console import Console

        console = Console(stderr=True)
    # every check (config, checkpoint, budget, --init-from source) passes before anything is written
    if resume:
        plan = _check_resume(paths, config, force)
        _write_resumed_config(paths, config, plan)
    else:
        plan = _RunStart(None, load_init_source(config), [])
        _prepare_fresh(paths, config)
    with run_logging(paths, console) as logger:
        if plan.changes:
            logger.warning("resuming with a changed config (--force): %s", "; ".join(plan.changes))
        return _run_logged(config, paths, resume, logger, progress, console, plan)


def _prepare_fresh(paths: RunPaths, config: RunConfig) -> None:
    if paths.root.exists() and (not paths.root.is_dir() or any(paths.root.iterdir())):
        raise RunDirError(
            f"{paths.root} already exists and is not empty; resume it with `hme train --resume {paths.root}` "
            "or choose another --out"
        )
    paths.checkpoints.mkdir(parents=True, exist_ok=True)
    write_json(paths.config, to_json_dict(config))


@dataclass(frozen=True)
class _RunStart:
    """What the checks before a run found: the checkpoint to resume from (None: start at epoch 0), the
    ``--init-from`` source of a run without a checkpoint, the config changes ``--force`` accepted."""

    checkpoint: dict[str, Any] | None
    source: InitSource | None
    changes: list[str]
    stored: RunConfig | None = None


def _check_resume(paths: RunPaths, config: RunConfig, force: bool) -> _RunStart:
    """Every check of a resume, reading only: the stored config, the checkpoint, the budget."""
    if not paths.config.is_file():
        raise RunDirError(f"cannot resume {paths.root}: it is not a run directory (no config.json)")
    stored = from_json_dict(read_config_json(paths.root))
    changes = config_differences(stored, config)
    if changes and not force:
        raise ConfigError(
            f"cannot resume {paths.root} with a different config (pass --force to accept):\n  "
            + "\n  ".join(changes)
        )
    checkpoint = _latest_for_resume(paths, MetricsFile(paths.metrics))
    if checkpoint is not None and int(checkpoint["epoch"]) > config.epochs:
        done = int(checkpoint["epoch"])
        keep = (
            f", or leave --epochs out to keep its budget of {stored.epochs}" if stored.epochs >= done else ""
        )
        raise ConfigError(
            f"cannot resume {paths.root} with --epochs {config.epochs}: it has already done {done} epochs; "
            f"give --epochs {done} or more{keep}"
        )
    source = load_init_source(config) if checkpoint is None else None  # killed before its first checkpoint
    return _RunStart(checkpoint, source, changes, stored)


def _write_resumed_config(paths: RunPaths, config: RunConfig, plan: _RunStart) -> None:
    """After :func:`_check_resume` passed: the new budget (or the forced changes) into ``config.json``."""
    paths.checkpoints.mkdir(parents=True, exist_ok=True)
    if plan.stored is None or to_json_dict(plan.stored) != to_json_dict(config):
        write_json(paths.config, to_json_dict(config))


def _run_logged(
    config: RunConfig,
    paths: RunPaths,
    resume: bool,
    logger: logging.Logger,
    progress: bool,
    console: Console | None,
    plan: _RunStart,
) -> RunResult:
    from torch.utils.tensorboard import SummaryWriter

    seed_global_rngs(config.seed, config.device)
    metrics = MetricsFile(paths.metrics)
    checkpoint, source = plan.checkpoint, plan.source
    start_epoch = -1 if checkpoint is None else int(checkpoint["epoch"])
    tables = (
        ("metrics", metrics),
        ("discoveries", MetricsFile(paths.discoveries)),
        ("proposals", MetricsFile(paths.proposals)),
    )
    for name, table in tables:
        dropped = table.truncate_after(start_epoch)
        if dropped:
            logger.info(
                "dropped %d %s row(s) written after the checkpoint of epoch %d", dropped, name, start_epoch
            )
    writer = SummaryWriter(
        log_dir=str(paths.tensorboard), purge_step=max(start_epoch + 1, 0) if resume else None
    )
    try:
        context = TrainerContext(paths, logger.getChild(config.kind), config.device, writer)
        trainer = build_trainer(config, context)
    except BaseException:
        writer.close()
        raise
    loop = _EpochLoop(config, paths, trainer, metrics, writer, logger)
    try:
        if checkpoint is None:
            logger.info(
                "starting %s (scale %s, seed %d) in %s", config.preset, config.scale, config.seed, paths.root
            )
            if source is not None:
                loop.counters.update(trainer.init_from(source))  # type: ignore[attr-defined]
                logger.info("initialised from %s (epoch %d)", source.root, source.epoch)
            loop.start()
        else:
            logger.info("resuming %s from epoch %d in %s", config.preset, start_epoch, paths.root)
            loop.restore(checkpoint)
        loop.run(progress, console)
        return RunResult(paths, loop.epoch, loop.last_row, loop.epoch >= config.epochs)
    except KeyboardInterrupt:
        logger.warning(
            "interrupted in epoch %d; continue with `hme train --resume %s`", loop.epoch + 1, paths.root
        )
        raise
    except Exception:
        logger.exception("run failed in epoch %d", loop.epoch + 1)
        raise
    finally:
        trainer.close()
        writer.close()


def _latest_for_resume(paths: RunPaths, metrics: MetricsFile) -> dict[str, Any] | None:
    """The latest checkpoint, or None for a run killed before its first checkpoint."""
    if paths.latest.is_file():
        return load_checkpoint(paths.latest)
    periodic = sorted(paths.checkpoints.glob("epoch_*.pt"))
    later_rows = [row for row in metrics.read_raw() if int(row["epoch"]) > 0]
    if periodic or later_rows:
        raise CheckpointError(
            f"cannot resume {paths.root}: {paths.latest} is missing although the run has progressed "
            f"({len(later_rows)} metrics row(s) after epoch 0); restart it in a new directory"
        )
    return None


class _EpochLoop:
    """The epoch loop of one run, with the runner's resumable state (epoch, counters, wall time)."""

    def __init__(
        self,
        config: RunConfig,
        paths: RunPaths,
        trainer: Trainer,
        metrics: MetricsFile,
        writer: Any,
        logger: logging.Logger,
    ) -> None:
        self.config, self.paths, self.trainer = config, paths, trainer
        self.metrics, self.writer, self.logger = metrics, writer, logger
        self.epoch = 0
        self.counters: dict[str, float] = dict.fromkeys(REQUIRED_TRAIN_KEYS, 0)
        self.wall_before = 0.0
        self.session_start = time.perf_counter()
        self.last_row: dict[str, float] = {}
        self.cycle: tuple[int, int, str] | None = None  # (done, total, unit) of the running epoch
        self._started: tuple[float, int] | None = None  # (time, epoch) when this session's training began
        self._explained: set[str] = set()  # progress fields the log has said the meaning of

    def wall_s(self) -> float:
        return self.wall_before + (time.perf_counter() - self.session_start)

    def start(self) -> None:
        """Epoch 0: evaluate the untrained agent (when configured) and checkpoint."""
        evaluation = {}
        if self.config.eval_at_start:
            evaluation = check_metrics(self.trainer.evaluate({"epoch": 0}), "evaluate()")
        self._record(0, {}, evaluation)

    def restore(self, checkpoint: Mapping[str, Any]) -> None:
        """Continue from a checkpoint written by :meth:`_checkpoint`."""
        self.trainer.load_state_dict(checkpoint["trainer"])
        runner = checkpoint["runner"]
        self.epoch = int(checkpoint["epoch"])
        self.counters = dict(runner["counters"])
        self.wall_before = float(runner["wall_s"])
        self.last_row = dict(runner.get("last_row", {}))
        self.session_start = time.perf_counter()
        _restore_global_rng_state(runner["rng"])

    def run(self, progress: bool, console: Console | None) -> None:
        if self.epoch >= self.config.epochs:
            self.logger.info(
                "nothing to do: %d of %d epochs done; pass --epochs N (more than %d) to extend the run",
                self.epoch,
                self.config.epochs,
                self.epoch,
            )
            return
        self._started = (time.perf_counter(), self.epoch)
        self._log_legend()
        if not progress:
            self._train_until_done(None)
            return
        from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

        columns = (TextColumn("epoch"), MofNCompleteColumn(), BarColumn(), TextColumn("{task.description}"))
        with _progress_class()(*columns, TimeElapsedColumn(), console=console, transient=False) as bar:
            task = bar.add_task(self._progress_text(), total=self.config.epochs, completed=self.epoch)
            bar.metrics_text = self._metrics_text()

            def show() -> None:
                bar.metrics_text = self._metrics_text()
                completed = self.epoch + self._cycle_fraction()
                bar.update(task, completed=completed, description=self._progress_text())

            def on_cycle(done: int, total: int, unit: str) -> None:
                self.cycle = (done, total, unit)
                show()

            hooked = hasattr(self.trainer, "on_cycle")  # optional (Trainer protocol): cycles of an epoch
            if hooked:
                self.trainer.on_cycle = on_cycle  # type: ignore[attr-defined]
            try:
                self._train_until_done(show)
            finally:
                if hooked:
                    self.trainer.on_cycle = None  # type: ignore[attr-defined]

    def _train_until_done(self, on_epoch: Any) -> None:
        while self.epoch < self.config.epochs:
            epoch = self.epoch + 1
            train = check_metrics(self.trainer.train_epoch(epoch), "train_epoch()")
            missing = [key for key in REQUIRED_TRAIN_KEYS if key not in train]
            if missing:
                raise ValueError(f"train_epoch() must return the cumulative counters {', '.join(missing)}")
            evaluation = check_metrics(self.trainer.evaluate({"epoch": epoch}), "evaluate()")
            both = sorted(set(train) & set(evaluation))
            if both:
                raise ValueError(
                    f"train_epoch() and evaluate() both returned {', '.join(both)}; keys must differ"
                )
            self._record(epoch, train, evaluation)
            self._log_legend()
            if on_epoch is not None:
                on_epoch()

    def _record(self, epoch: int, train: dict[str, float], evaluation: dict[str, float]) -> None:
        self.epoch = epoch
        self.counters.update({key: train[key] for key in REQUIRED_TRAIN_KEYS if key in train})
        row: dict[str, float] = {
            "epoch": epoch,
            **self.counters,
            "wall_s": self.wall_s(),
            **train,
            **evaluation,
        }
        self.metrics.append(row)
        for key, value in row.items():
            if key != "epoch":
                self.writer.add_scalar(key, value, global_step=epoch)
        self.writer.flush()
        self.last_row = row
        self.cycle = None
        eta = self._eta() if epoch < self.config.epochs else None
        self.logger.info("%s%s", _summary(row), "" if eta is None else f" eta={eta}")
        self._checkpoint()

    def _checkpoint(self) -> None:
        runner = {
            "counters": dict(self.counters),
            "wall_s": self.wall_s(),
            "rng": _global_rng_state(),
            "last_row": dict(self.last_row),
        }
        state = self.trainer.state_dict()
        config = to_json_dict(self.config)
        save_checkpoint(
            self.paths.latest, build_checkpoint(epoch=self.epoch, config=config, runner=runner, trainer=state)
        )
        every = self.config.checkpoint_every
        if every and self.epoch > 0 and self.epoch % every == 0:
            periodic = build_checkpoint(
                epoch=self.epoch,
                config=config,
                runner=runner,
                trainer=state,
                drop=self.trainer.latest_only_state,
            )
            save_checkpoint(self.paths.periodic(self.epoch), periodic)
        write_json(
            self.paths.status,
            {
                "epoch": self.epoch,
                "epochs": self.config.epochs,
                "finished": self.epoch >= self.config.epochs,
                "wall_s": runner["wall_s"],
                "preset": self.config.preset,
                "seed": self.config.seed,
            },
        )

    def _log_legend(self) -> None:
        """Say what the progress line's fields are: once per session all that the rows have, then each
        field that appears later (the training columns, such as ``social_fraction`` or a human partner's
        counts, join the evaluation's after the first epoch)."""
        new = [(key, meaning) for key, meaning in PROGRESS_KEYS if key in self.last_row]
        new = [(key, meaning) for key, meaning in new if key not in self._explained]
        if not new:
            return
        first = not self._explained
        self._explained.update(key for key, _ in new)
        fields = [f"{key}: {meaning}" for key, meaning in new]
        if first:
            fields[:0] = [
                "epoch done/budget",
                "cycle k/n of the running epoch",
                "ETA: time left for the budget at this session's pace",
                "episodes so far",
            ]
        self.logger.info("%s: %s", "progress fields" if first else "progress fields added", "; ".join(fields))

    def _cycle_fraction(self) -> float:
        """The share of the running epoch's cycles done (0 outside an epoch and during a warm-up)."""
        if self.cycle is None or self.cycle[2] != "cycles":
            return 0.0
        done, total, _ = self.cycle
        return done / total if total > 0 else 0.0

    def _eta(self) -> str | None:
        """Time left for the budget at the pace of this session's epochs (None before any progress)."""
        if self._started is None:
            return None
        start_time, start_epoch = self._started
        fraction = self._cycle_fraction()
        done = self.epoch - start_epoch + fraction
        left = self.config.epochs - self.epoch - fraction
        if done <= 0:
            return None
        return _duration((time.perf_counter() - start_time) / done * max(left, 0.0))

    def _progress_text(self) -> str:
        """Beside the epoch bar: the cycle of the running epoch and the ETA of the budget."""
        parts = []
        if self.cycle is not None:
            done, total, unit = self.cycle
            parts.append(f"{'cycle' if unit == 'cycles' else unit} {done}/{total}")
        if self.epoch < self.config.epochs:
            parts.append(f"ETA {self._eta() or '?'}")
        return "  ".join(parts)

    def _metrics_text(self) -> str:
        """Under the bar: the episodes and :data:`PROGRESS_KEYS` of the last row, by their column names."""
        row = self.last_row
        parts = [f"episodes {int(row.get('episodes', 0))}"]
        parts += [f"{key} {_short(row[key])}" for key, _ in PROGRESS_KEYS if key in row]
        return "  ".join(parts)


def _progress_class() -> type:
    """A rich Progress that shows a line of metrics under its bar (wrapped, never cut)."""
    from rich.progress import Progress
    from rich.text import Text

    class MetricsProgress(Progress):
        metrics_text = ""

        def get_renderables(self) -> Any:
            yield self.make_tasks_table(self.tasks)
            if self.metrics_text:
                yield Text(self.metrics_text, overflow="fold")

    return MetricsProgress


def _short(value: float) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def _duration(seconds: float) -> str:
    """``45s``, ``3m05s`` or ``2h07m``."""
    whole = round(seconds)
    if whole >= 3600:
        return f"{whole // 3600}h{whole % 3600 // 60:02d}m"
    if whole >= 60:
        return f"{whole // 60}m{whole % 60:02d}s"
    return f"{whole}s"


def _summary(row: Mapping[str, float]) -> str:
    keys = ["epoch", *REQUIRED_TRAIN_KEYS] + [key for key, _ in PROGRESS_KEYS] + ["wall_s"]
    return " ".join(f"{key}={_short(row[key])}" for key in keys if key in row)


def evaluate_run(
    run_dir: Path,
    options: Mapping[str, Any] | None = None,
    *,
    checkpoint: str = "latest",
    device: str | None = None,
    seed: int | None = None,
    console: Console | None = None,
) -> dict[str, Any]:
    """Load a checkpoint of ``run_dir``, call the trainer's ``evaluate(options)``, and save the result.

    The trainer gets the checkpoint's epoch, so by default the evaluation draws the starts and goals of the
    run's own evaluation after that epoch and reproduces its ``metrics.csv`` row (options aside). ``seed``
    draws other ones (:func:`hme.train.trainer.evaluation_rng`). The result (checkpoint, epoch, options,
    metrics) is written to ``evals/<checkpoint>[-options].json`` in the run directory and returned, with
    ``path``: that file. A checkpoint name that is not ``latest`` or ``epoch_<k>``, or that the run does not
    have, is a :class:`RunDirError` listing the run's checkpoints.
    """
    options = dict(options or {})
    reserved = sorted(set(options) & set(EVAL_CONTEXT_OPTIONS))
    if reserved:
        raise ValueError(
            f"evaluation option(s) {', '.join(reserved)} are set from the checkpoint; use --checkpoint "
            "epoch_<k> to choose the epoch and --seed to draw other starts and goals"
        )
    if seed is not None:
        options["seed"] = seed
    paths = RunPaths(Path(run_dir))
    config = from_json_dict(read_config_json(paths.root))
    if device is not None:
        config = build_config({**to_json_dict(config), "device": device})
    check_device(config.device)
    path = paths.checkpoint(checkpoint)
    if not path.is_file():
        raise RunDirError(f"{paths.root} has no checkpoint {path.stem} ({paths.checkpoint_list()})")
    with run_logging(paths, console) as logger:
        try:
            state = load_checkpoint(path)
        except CheckpointError as exc:
            if exc.__cause__ is not None:  # torch's full text, for the log only
                logger.error(
                    "torch.load(%s) failed: %s: %s", path, type(exc.__cause__).__name__, exc.__cause__
                )
            raise
        seed_global_rngs(config.seed, config.device)
        trainer = build_trainer(
            config, TrainerContext(paths, logger.getChild(config.kind), config.device, None)
        )
        try:
            trainer.load_state_dict(state["trainer"])
            metrics = check_metrics(trainer.evaluate({**options, "epoch": int(state["epoch"])}), "evaluate()")
        finally:
            trainer.close()
        result = {
            "checkpoint": path.stem,
            "epoch": int(state["epoch"]),
            "options": options,
            "metrics": metrics,
        }
        suffix = "".join(f"-{key}={value}" for key, value in sorted(options.items()))
        name = re.sub(r"[^A-Za-z0-9_.=-]+", "_", f"{path.stem}{suffix}")
        written = paths.root / "evals" / f"{name}.json"
        write_json(written, result)
        logger.info("evaluated %s (epoch %d) with options %s", path.stem, result["epoch"], result["options"])
        return {**result, "path": str(written)}


def row_differences(run_dir: Path, epoch: int, metrics: Mapping[str, Any]) -> list[str] | None:
    """How ``metrics`` (an evaluation of the epoch-``epoch`` checkpoint) differ from the run's own
    ``metrics.csv`` row of that epoch: ``key: evaluated (row value)`` per differing metric, [] when every
    metric is equal (NaN equals NaN), None when the run has no row for that epoch. Timings
    (``profile/*``, wall seconds) are not compared: no two passes take the same time."""
    from hme.train.run_dir import read_metrics

    found = [row for row in read_metrics(Path(run_dir)) if row.get("epoch") == epoch]
    if not found:
        return None
    row = found[-1]
    differences = []
    for key, value in metrics.items():
        if key.startswith(PROFILE_PREFIX):
            continue
        stored = row.get(key)
        if stored is None:
            differences.append(f"{key}: {value!r} (no such column)")
        elif not (float(value) == stored or (np.isnan(float(value)) and np.isnan(stored))):
            differences.append(f"{key}: {value!r} (row {stored!r})")
    return differences


__all__ = [
    "PROGRESS_KEYS",
    "RunResult",
    "build_trainer",
    "check_device",
    "evaluate_run",
    "resume_config",
    "row_differences",
    "run",
    "seed_global_rngs",
]
