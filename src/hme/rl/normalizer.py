"""Running mean/std normaliser of observations (the authors' normaliser without MPI, docs/authors_code.md
§5.3).

Statistics are accumulated exactly in float64 (count, mean, sum of squared deviations; Chan et al.'s
parallel update), so the result does not depend on how the data was split into calls. The normalised
value is ``clip((x - mean) / std, -clip, clip)`` with ``std = max(eps, sqrt(var))``; before any update
mean is 0 and std is 1.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


class RunningNormalizer:
    """Per-feature running mean/std of ``size``-wide vectors.

    Args:
        size: number of features (last axis of every input).
        eps: lower bound of the standard deviation (authors: 0.01).
        clip: normalised values are clipped to ``[-clip, clip]`` (authors: 5); ``None`` disables clipping.
    """

    def __init__(self, size: int, eps: float = 0.01, clip: float | None = 5.0) -> None:
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ValueError(f"size must be a positive integer, got {size!r}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        if clip is not None and not clip > 0:
            raise ValueError(f"clip must be > 0 or None, got {clip}")
        self.size = size
        self.eps = float(eps)
        self.clip = None if clip is None else float(clip)
        self._count = 0
        self._mean = np.zeros(size, dtype=np.float64)
        self._m2 = np.zeros(size, dtype=np.float64)
        self._refresh()

    # ----------------------------------------------------------------------------------------- stats
    @property
    def count(self) -> int:
        """Number of vectors seen."""
        return self._count

    @property
    def mean(self) -> np.ndarray:
        """float32 (size,) mean used for normalising."""
        return self._mean32

    @property
    def std(self) -> np.ndarray:
        """float32 (size,) standard deviation used for normalising (at least ``eps``)."""
        return self._std32

    def update(self, x: np.ndarray) -> None:
        """Add the vectors of ``x`` (shape (..., size)) to the statistics."""
        x = np.asarray(x)
        if x.ndim < 1 or x.shape[-1] != self.size:
            raise ValueError(f"expected an array of shape (..., {self.size}), got {x.shape}")
        flat = x.reshape(-1, self.size).astype(np.float64, copy=False)
        n = flat.shape[0]
        if n == 0:
            return
        if not np.isfinite(flat).all():
            raise ValueError("normaliser update received NaN or infinite values")
        batch_mean = flat.mean(axis=0)
        batch_m2 = ((flat - batch_mean) ** 2).sum(axis=0)
        total = self._count + n
        delta = batch_mean - self._mean
        self._mean = self._mean + delta * (n / total)
        self._m2 = self._m2 + batch_m2 + delta**2 * (self._count * n / total)
        self._count = total
        self._refresh()

    def _refresh(self) -> None:
        var = self._m2 / self._count if self._count > 0 else np.ones(self.size)
        std = np.maximum(np.sqrt(var), self.eps) if self._count > 0 else np.ones(self.size)
        self._mean32 = self._mean.astype(np.float32)
        self._std32 = std.astype(np.float32)
        self._mean32.setflags(write=False)
        self._std32.setflags(write=False)
        self._torch_cache: dict[torch.device, tuple[torch.Tensor, torch.Tensor]] = {}

    # ------------------------------------------------------------------------------------- normalise
    def normalize(self, x: np.ndarray) -> np.ndarray:
        """float32 normalised copy of ``x`` (shape (..., size))."""
        x = np.asarray(x, dtype=np.float32)
        if x.shape[-1:] != (self.size,):
            raise ValueError(f"expected an array of shape (..., {self.size}), got {x.shape}")
        out = (x - self._mean32) / self._std32
        if self.clip is not None:
            np.clip(out, -self.clip, self.clip, out=out)
        return out

    def normalize_torch(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised ``x`` (a float tensor of shape (..., size)) on its own device."""
        if x.shape[-1:] != (self.size,):
            raise ValueError(f"expected a tensor of shape (..., {self.size}), got {tuple(x.shape)}")
        stats = self._torch_cache.get(x.device)
        if stats is None:
            stats = (
                torch.tensor(self._mean32, device=x.device),
                torch.tensor(self._std32, device=x.device),
            )
            self._torch_cache[x.device] = stats
        out = (x - stats[0]) / stats[1]
        if self.clip is not None:
            out = out.clamp(-self.clip, self.clip)
        return out

    # ------------------------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Exact state (float64 statistics) for checkpoints."""
        return {
            "size": self.size,
            "eps": self.eps,
            "clip": self.clip,
            "count": self._count,
            "mean": self._mean.copy(),
            "m2": self._m2.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict`; the size must match."""
        if int(state["size"]) != self.size:
            raise ValueError(f"normaliser state has size {state['size']}, this normaliser has {self.size}")
        self.eps = float(state["eps"])
        self.clip = None if state["clip"] is None else float(state["clip"])
        self._count = int(state["count"])
        self._mean = np.array(state["mean"], dtype=np.float64)
        self._m2 = np.array(state["m2"], dtype=np.float64)
        self._refresh()


def map_object_statistics(
    state: dict[str, Any], head: int, object_dim: int, n_source: int, n_target: int
) -> dict[str, Any]:
    """A normaliser state of ``head + object_dim * n_source`` features mapped to ``n_target`` objects.

    The ``head`` features keep their statistics; every target object gets the statistics of the source's
    objects pooled (their mean, and the spread of all their values about it), since objects are
    exchangeable. Counts stay the source's (each object was seen once per vector)."""
    expected = head + object_dim * n_source
    if int(state["size"]) != expected:
        raise ValueError(f"normaliser state has size {state['size']}, {n_source} objects need {expected}")
    count = int(state["count"])
    mean = np.asarray(state["mean"], dtype=np.float64)
    m2 = np.asarray(state["m2"], dtype=np.float64)
    object_mean = mean[head:].reshape(n_source, object_dim)
    object_m2 = m2[head:].reshape(n_source, object_dim)
    pooled_mean = object_mean.mean(axis=0)
    # all n_source * count values about the pooled mean, shared back out as n_source equal parts
    pooled_m2 = (object_m2.sum(axis=0) + count * ((object_mean - pooled_mean) ** 2).sum(axis=0)) / n_source
    return {
        **state,
        "size": head + object_dim * n_target,
        "mean": np.concatenate([mean[:head], np.tile(pooled_mean, n_target)]),
        "m2": np.concatenate([m2[:head], np.tile(pooled_m2, n_target)]),
    }
