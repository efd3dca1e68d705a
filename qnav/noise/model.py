"""What an engine must simulate: the noise models a backend carries, composed.

:class:`Noise` is data: the registry builds it from ``make_backend``'s base
model and modifiers, and every engine reads the same object. Gate error is not
part of it: it perturbs the angle batch before any engine sees it
(:class:`qnav.noise.GateError`, held by the backend).
"""

from __future__ import annotations

from dataclasses import dataclass

from .depolarizing import Depolarizing


@dataclass(frozen=True)
class Noise:
    """The channel noise of one backend.

    ``depolarizing``: after every gate; ``device``: the name of an IBM device
    snapshot whose calibrated noise applies (the circuit then runs transpiled
    to that snapshot's basis gates and qubits).
    """

    depolarizing: Depolarizing | None = None
    device: str | None = None

    @property
    def noisy(self) -> bool:
        """The state is mixed: no statevector (and no adjoint gradient) exists."""
        return self.depolarizing is not None or self.device is not None
