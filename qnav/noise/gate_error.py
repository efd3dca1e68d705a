"""The Nav-Q paper's "quantum gate error": an angle-proportional over-rotation.

A rotation angle ``t`` is executed as ``t + eps * t * delta``, ``delta ~ Uniform(0, 1)``
drawn independently for each gate in each circuit execution. It acts on the angle
batch before any engine sees it, so it is the same on every engine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ._checks import check_number


@dataclass(frozen=True)
class GateError:
    """Angle-proportional over-rotation ``t -> t + eps * t * delta``, ``delta ~ U(0, 1)``.

    ``targets="ansatz"`` perturbs the trainable rotations only (as the authors'
    code does); ``"all"`` perturbs the encoding rotations too.
    """

    eps: float = 0.01
    targets: str = "ansatz"

    TARGETS = ("ansatz", "all")

    def __post_init__(self):
        # Finite: an infinite eps would turn every perturbed angle into inf and the outputs into NaN.
        object.__setattr__(self, "eps", check_number("gate_error", self.eps))
        if self.targets not in self.TARGETS:
            raise ValueError(f"gate_error_targets must be one of {self.TARGETS}, got {self.targets!r}")

    def perturb(self, angles: torch.Tensor, mask: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        """Executed angles for a batch ``[B, G]``; ``mask [G]`` marks the perturbed gates.
        Multiplying by a constant keeps the result differentiable in ``angles``."""
        factor = torch.from_numpy(rng.random(angles.shape)).to(angles.dtype)
        # 1 + eps * delta * mask, in place: the same roundings without three temporaries of the batch's size
        factor.mul_(self.eps).mul_(mask.to(angles.dtype)).add_(1)
        return angles * factor
