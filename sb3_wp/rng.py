"""The algorithm's random sources: its generator, saved and restored with the model like a torch module, and the
noise table that seed-based candidates are rebuilt from."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th


class TorchRNG:
    """
    A CPU ``torch.Generator`` with a ``state_dict`` interface, so that SB3's save/load restores its
    exact state and a resumed run draws the same perturbations as an uninterrupted one.

    :param seed: seed; None draws one from the OS
    """

    def __init__(self, seed: int | None = None) -> None:
        self.generator = th.Generator(device="cpu")
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(seed)

    def draw_seed(self) -> int:
        """:return: a seed in ``[0, 2**63 - 1)`` from the generator, e.g. that of an update's seed-based candidates"""
        return int(th.randint(0, 2**63 - 1, (), generator=self.generator))

    def state_dict(self) -> dict[str, Any]:
        return {"state": self.generator.get_state()}

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True) -> None:
        self.generator.set_state(state_dict["state"])


class NoiseTable:
    """
    A fixed block of standard-normal noise from which seed-based candidates take their perturbations, as in
    Salimans et al. 2017, "Evolution Strategies as a Scalable Alternative to Reinforcement Learning": row ``k``
    of an update is the window of ``n_params`` numbers at the ``k``-th offset drawn from the update's seed.

    A worker that holds the table rebuilds any candidate from the update's seed and the candidate's index,
    and the driver's weighted sum over the rows is one pass over windows of the table, with no draws.

    :param size: numbers in the table (float32); at least the number of policy parameters
    :param seed: seed of the table's numbers (the same table on every process that builds it)
    """

    def __init__(self, size: int = 1 << 24, seed: int = 0) -> None:
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise ValueError(f"size must be an integer >= 1, got {size!r}")
        self.noise = np.random.default_rng(seed).standard_normal(int(size), dtype=np.float32)
        self.noise.flags.writeable = False

    @classmethod
    def from_array(cls, noise: np.ndarray) -> NoiseTable:
        """:param noise: a table's numbers (e.g. the driver's, from Ray's object store), used without a copy"""
        table = cls.__new__(cls)
        table.noise = noise
        return table

    def __len__(self) -> int:
        return len(self.noise)

    def offsets(self, seed: int, n_rows: int, n_params: int) -> np.ndarray:
        """
        :param seed: the update's seed, the key of a counter-based (Philox) stream
        :param n_rows: rows to place
        :param n_params: length of a row
        :return: the rows' offsets into the table, shape ``(n_rows,)``
        """
        if n_params > len(self):
            raise ValueError(f"a noise table of {len(self)} numbers has no rows of {n_params}: give a larger size")
        return np.random.Generator(np.random.Philox(key=seed)).integers(0, len(self) - n_params + 1, n_rows)

    def rows(self, offsets: np.ndarray, n_params: int) -> th.Tensor:
        """:return: the windows at ``offsets``, float64 tensor of shape ``(len(offsets), n_params)``"""
        windows = np.lib.stride_tricks.sliding_window_view(self.noise, n_params)
        return th.from_numpy(windows[offsets].astype(np.float64))

    def weighted_sum(
        self, coefficients: np.ndarray, offsets: np.ndarray, n_params: int, unit_rows: bool = False
    ) -> th.Tensor:
        """
        ``Σ_k c_k row_k`` (or ``Σ_k c_k row_k / |row_k|``) in one pass over the windows, one at a time (rows whose
        coefficient is 0 skipped).

        :param coefficients: ``c``, shape ``(len(offsets),)``
        :param offsets: the rows' offsets
        :param n_params: length of a row
        :param unit_rows: whether each row is divided by its Euclidean length (taken in float64)
        :return: float64 tensor of shape ``(n_params,)``
        """
        total = np.zeros(n_params)
        for coefficient, offset in zip(np.asarray(coefficients, dtype=np.float64), offsets):
            if coefficient == 0:
                continue
            row = self.noise[offset : offset + n_params].astype(np.float64)
            # einsum, not BLAS's dot: beside torch's threads, a thousand small BLAS calls measured 5-10x slower.
            total += (coefficient / math.sqrt(np.einsum("i,i->", row, row)) if unit_rows else coefficient) * row
        return th.from_numpy(total)
