"""Signs that a run's critic has broken down, read from each epoch's mean losses (docs/learner.md, "When the
critic diverges").

Two signs, each reported once per run:

* **above the bound**: the epoch's mean Q exceeds :func:`hme.rl.sac.largest_return`, a return no reward
  sequence allows (the runaway case);
* **a critic-loss jump**: the epoch's mean critic loss exceeds ``LOSS_JUMP`` times the median of the
  run's earlier epochs (after ``MIN_EPOCHS`` of them), which also catches a breakdown whose Q stays under
  the bound. In the recorded runs that learn, no epoch's loss is above 3.1x that median; in the four that
  broke down, the jump was 12.8x to millions.

The watch only reads the losses: it draws no random numbers and adds no metric. Its history is part of
the trainer's checkpoint, so a resumed run keeps the median of all its epochs.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

LOSS_JUMP = 10.0
"""An epoch's critic loss this many times the median of the earlier epochs' is a breakdown."""

MIN_EPOCHS = 10
"""Earlier epochs needed before the loss jump is tested (the first epochs' losses still settle)."""


class CriticWatch:
    """Checks each epoch's ``q/mean`` and ``loss/critic``; returns the warnings to log, each at most once."""

    def __init__(self) -> None:
        self.losses: list[float] = []
        self.warned: set[str] = set()

    def check(
        self, epoch: int, losses: Mapping[str, float], bound: Callable[[], tuple[float, str]]
    ) -> list[str]:
        """The warnings of ``epoch``. ``bound()`` gives the largest possible return and the words that
        explain it; it is called only when the bound can still be reported."""
        warnings: list[str] = []
        q_mean = losses.get("q/mean")
        if q_mean is not None and "bound" not in self.warned:
            largest, why = bound()
            if q_mean > largest:
                self.warned.add("bound")
                warnings.append(
                    f"epoch {epoch}: the critic diverges: mean Q {q_mean:.1f} is above {largest:.1f}, the "
                    f"largest return possible ({why}); see docs/learner.md, 'When the critic diverges'"
                )
        loss = losses.get("loss/critic")
        if loss is not None and not np.isfinite(loss):
            if "loss" not in self.warned:
                self.warned.add("loss")
                warnings.append(
                    f"epoch {epoch}: the critic breaks down: its loss is {loss}; see docs/learner.md, "
                    "'When the critic diverges'"
                )
        elif loss is not None:
            if "loss" not in self.warned and len(self.losses) >= MIN_EPOCHS:
                usual = float(np.median(self.losses))
                if loss > LOSS_JUMP * usual:
                    self.warned.add("loss")
                    warnings.append(
                        f"epoch {epoch}: the critic breaks down: its loss {loss:.3g} is "
                        f"{loss / usual:.0f}x the median {usual:.3g} of the {len(self.losses)} epochs "
                        f"before (above {LOSS_JUMP:g}x; the recorded runs that learn stay at or under "
                        "3.1x); see docs/learner.md, 'When the critic diverges'"
                    )
            self.losses.append(float(loss))
        return warnings

    def state_dict(self) -> dict[str, Any]:
        return {"losses": list(self.losses), "warned": sorted(self.warned)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.losses = [float(value) for value in state["losses"]]
        self.warned = set(state["warned"])
