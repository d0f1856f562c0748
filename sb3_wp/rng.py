"""The algorithm's random source, saved and restored with the model like a torch module."""

from __future__ import annotations

from typing import Any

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

    def state_dict(self) -> dict[str, Any]:
        return {"state": self.generator.get_state()}

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True) -> None:
        self.generator.set_state(state_dict["state"])
