"""The named random streams of a run: every generator derives from the run seed and one stream.

A Fetch run's numpy generators are ``default_rng(SeedSequence([run_seed, stream]))`` with a stream of
:class:`FetchStream`; evaluations add the epoch (``[run_seed, EVALUATION, epoch, ...]``,
:func:`hme.train.trainer.evaluation_rng`). Each stream has one consumer, so adding draws to one part of
the system never shifts another's. A maze run spawns its generators from ``SeedSequence(run_seed)``
(:class:`MazeStream` names the children). Network initialisation uses torch generators seeded from the
run seed plus fixed offsets (hme.fetch.trainer.build_agent), the vector envs ``seed + k`` per world.
"""

from __future__ import annotations

from enum import IntEnum, unique

import numpy as np


@unique
class FetchStream(IntEnum):
    """Streams of a Fetch run (``SeedSequence([run_seed, stream])``)."""

    COLLECT = 1
    """Resets, goal draws and planner draws of training episodes."""
    HER = 2
    """Replay sampling and relabelling (stratified draws included)."""
    EVALUATION = 3
    """Evaluation starts and goals, with the epoch (and ``hme eval --seed``) appended."""
    RANDOM_ACTIONS = 4
    """Actions of the random warm-up."""
    ACTION_GAP_PROBE = 5
    """The fixed probe batch of ``q/action_gap``, drawn once."""
    PARTNER = 6
    """The simulated social partner's choices of frontier and beyond goals."""
    SNAPSHOT = 8
    """The overlapped loop's collector: its torch generator's action noise."""
    STARTS = 9
    """The training start distribution (held blocks, pre-built stacks)."""
    SOCIAL = 10
    """Social decisions (query draws), baseline goal sources (ACL-LP, ACL-VDS, Go-Explore) and
    exploration. Runs recorded before this stream existed drew these from stream 5, shared with the
    probe."""
    RANDOM_STEPS = 11
    """Which training steps act uniformly at random and their actions (``trainer.random_eps``)."""


@unique
class MazeStream(IntEnum):
    """Children of ``SeedSequence(run_seed).spawn(6)`` in a maze run."""

    EPISODES = 0
    """Chain modes, goals and planner draws."""
    HER = 1
    """Replay sampling."""
    UNUSED = 2
    """Kept so that the others keep their seeds: evaluations use :func:`hme.train.trainer.evaluation_rng`."""
    PARTNER = 3
    """The maze partner's choices."""
    ENV = 4
    """Re-seeding the training envs each epoch."""
    NETWORKS = 5
    """Two words that seed the networks' initialisation and the agent's torch generator."""


def stream_rng(seed: int, stream: FetchStream) -> np.random.Generator:
    """The numpy generator of ``stream`` of the run with seed ``seed``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(stream)]))


def stream_state(seed: int, stream: FetchStream, words: int = 2) -> np.ndarray:
    """``words`` uint32 words of ``stream``'s entropy (to seed a torch generator)."""
    return np.random.SeedSequence([int(seed), int(stream)]).generate_state(words, dtype=np.uint32)


def maze_streams(seed: int) -> dict[MazeStream, np.random.SeedSequence]:
    """The seed sequences of a maze run's streams, by name."""
    children = np.random.SeedSequence(int(seed)).spawn(len(MazeStream))
    return {stream: children[stream] for stream in MazeStream}


__all__ = ["FetchStream", "MazeStream", "maze_streams", "stream_rng", "stream_state"]
