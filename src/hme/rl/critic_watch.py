"""Signs that a run's critic has broken down, read from each epoch's mean losses (docs/learner.md, "When the
critic diverges").

Two signs, each reported once per run:

* **above the bound**: the epoch's mean Q exceeds :func:`hme.rl.sac.largest_return`, a return no reward
  sequence allows (the runaway case);
* **a critic-loss jump**: the epoch's mean critic loss exceeds ``LOSS_JUMP`` times the median of the
  run's earlier epochs (after ``MIN_EPOCHS`` of them), which also catches a breakdown whose Q stays under
  the bound. In the recorded runs that learn, no epoch's loss is above 3.9x that median; in the nine that
  broke down, the first epoch above 6x was 6.7x to 56x that median.

The watch only reads the losses: it draws no random numbers and adds no metric. Its history is part of
the trainer's checkpoint, so a resumed run keeps the median of all its epochs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

LOSS_JUMP = 6.0
"""An epoch's critic loss this many times the median of the earlier epochs' is a breakdown (1.5x the largest
ratio of a recorded run that learns, 3.9x; at 10x, a 3-block run whose loss rose from a median of 16.5 to 162,
its coplanar success collapsing, passed unreported)."""

MIN_EPOCHS = 5
"""Earlier epochs needed before the loss jump is tested (the first epochs' losses still settle; a 3-block run
from a 2-block policy broke down at its 7th epoch, which 10 would have missed)."""


class CriticWatch:
    """Checks each epoch's ``q/mean`` and ``loss/critic``; returns the warnings to log, each at most once."""

    def __init__(self) -> None:
        self.losses: list[float] = []
        self.warned: set[str] = set()

    def check(self, epoch: int, losses: Mapping[str, float], largest_return: float, why: str) -> list[str]:
        """The warnings of ``epoch``; ``largest_return`` is the bound on Q and ``why`` the words that
        explain it."""
        warnings: list[str] = []
        q_mean = losses.get("q/mean")
        if q_mean is not None and q_mean > largest_return and "bound" not in self.warned:
            self.warned.add("bound")
            warnings.append(
                f"epoch {epoch}: the critic diverges: mean Q {q_mean:.1f} is above {largest_return:.1f}, "
                f"the largest return possible ({why}); see docs/learner.md, 'When the critic diverges'"
            )
        loss = losses.get("loss/critic")
        if loss is None:
            return warnings
        if "loss" not in self.warned and (jump := self._loss_jump(loss)) is not None:
            self.warned.add("loss")
            warnings.append(
                f"epoch {epoch}: the critic breaks down: {jump}; see docs/learner.md, 'When the critic "
                "diverges'"
            )
        if np.isfinite(loss):
            self.losses.append(float(loss))
        return warnings

    def _loss_jump(self, loss: float) -> str | None:
        """What is wrong with this epoch's critic loss, or None."""
        if not np.isfinite(loss):
            return f"its loss is {loss}"
        if len(self.losses) < MIN_EPOCHS:
            return None
        usual = float(np.median(self.losses))
        if loss <= LOSS_JUMP * usual:
            return None
        return (
            f"its loss {loss:.3g} is {loss / usual:.0f}x the median {usual:.3g} of the {len(self.losses)} "
            f"epochs before (above {LOSS_JUMP:g}x; the recorded runs that learn stay at or under 3.9x)"
        )

    def state_dict(self) -> dict[str, Any]:
        return {"losses": list(self.losses), "warned": sorted(self.warned)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.losses = [float(value) for value in state["losses"]]
        self.warned = set(state["warned"])
