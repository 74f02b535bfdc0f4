"""Every random consumer of a Fetch run has its own stream (hme.seeding)."""

from __future__ import annotations

import numpy as np

from fetch_settings import SMALL_HME
from hme.config.presets import resolve
from hme.fetch.trainer import FetchTrainer
from hme.seeding import FetchStream, MazeStream, maze_streams, stream_rng
from hme.train.trainer import EVAL_STREAM, TrainerContext


def test_the_streams_of_a_social_fetch_run_are_all_different() -> None:
    config = resolve("hme-50", "tiny", [*SMALL_HME, "trainer.starts.held=0.5"], seed=4)
    import logging

    trainer = FetchTrainer(config, TrainerContext(None, logging.getLogger("test"), "cpu"))
    try:
        generators = {
            "collect": trainer.collect_rng,
            "her": trainer.her_rng,
            "random actions": trainer.action_rng,
            "social": trainer.social.rng,
            "partner": trainer.social.partner.rng,
            "starts": trainer.starts.rng,
            "probe": stream_rng(4, FetchStream.ACTION_GAP_PROBE),
            "evaluation": stream_rng(4, FetchStream.EVALUATION),
        }
        first = {name: int(rng.integers(2**62)) for name, rng in generators.items()}
        assert len(set(first.values())) == len(first), first  # no two consumers share a stream
    finally:
        trainer.close()
    assert EVAL_STREAM == FetchStream.EVALUATION
    assert len({int(s) for s in FetchStream}) == len(FetchStream)


def test_maze_streams_are_the_children_the_maze_trainer_always_used() -> None:
    children = np.random.SeedSequence(7).spawn(6)
    streams = maze_streams(7)
    for stream in MazeStream:
        assert np.array_equal(streams[stream].generate_state(4), children[stream].generate_state(4))
