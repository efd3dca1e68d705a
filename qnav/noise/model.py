"""What an engine must simulate: the noise models a backend carries, composed.

:class:`Noise` is data: the registry builds it from ``make_backend``'s base
model and modifiers, and every engine reads the same object. Gate error is not
part of it: it perturbs the angle batch before any engine sees it
(:class:`qnav.noise.GateError`, held by the backend).

Order of composition, on the qubits of every gate: the gate, then depolarizing,
then thermal relaxation, then amplitude damping, then phase damping; readout
error acts on the outcome probabilities at the end. For ``device``, the
snapshot's noise comes in three parts (:data:`DEVICE_NOISE`), any subset of which
applies: ``"gate"`` (each gate's depolarizing error), ``"thermal"`` (relaxation
for each gate's duration with each qubit's T1, T2) and ``"readout"`` (each
qubit's two measured assignment errors), as qiskit-ibm-runtime's local testing
mode builds them from the snapshot's properties (:mod:`qnav.backends.snapshot`);
a ``readout_error`` modifier then flips bits after the device's own readout.
"""

from __future__ import annotations

from dataclasses import dataclass

from .depolarizing import Depolarizing
from .readout import ReadoutError
from .relaxation import AmplitudeDamping, PhaseDamping, ThermalRelaxation

DEVICE_NOISE = ("gate", "readout", "thermal")


def check_device_noise(parts) -> tuple[str, ...]:
    """``parts`` (a string "gate,readout" or an iterable) as a sorted tuple of :data:`DEVICE_NOISE` names."""
    if isinstance(parts, str):
        parts = [p.strip() for p in parts.split(",") if p.strip()]
    try:
        parts = tuple(parts)
    except TypeError:
        raise ValueError(f"device_noise must be a subset of {DEVICE_NOISE}, got {parts!r}") from None
    bad = [p for p in parts if p not in DEVICE_NOISE]
    if bad:
        raise ValueError(f"device_noise part {bad[0]!r} is not one of {', '.join(DEVICE_NOISE)}")
    return tuple(p for p in DEVICE_NOISE if p in parts)


@dataclass(frozen=True)
class Noise:
    """The noise of one backend, besides gate error.

    ``device``: the name of an IBM device snapshot whose calibrated noise applies
    (``device_noise``: which parts); the circuit then runs transpiled to that
    snapshot's basis gates and qubits.
    """

    depolarizing: Depolarizing | None = None
    thermal: ThermalRelaxation | None = None
    amplitude_damping: AmplitudeDamping | None = None
    phase_damping: PhaseDamping | None = None
    readout: ReadoutError | None = None
    device: str | None = None
    device_noise: tuple[str, ...] = DEVICE_NOISE

    @property
    def channels(self) -> tuple:
        """The per-gate channels, in the order they follow each gate."""
        return tuple(
            c for c in (self.depolarizing, self.thermal, self.amplitude_damping, self.phase_damping) if c is not None
        )

    @property
    def relaxation(self) -> tuple:
        """The per-gate channels other than depolarizing (they do not commute with the gates)."""
        return tuple(c for c in (self.thermal, self.amplitude_damping, self.phase_damping) if c is not None)

    @property
    def noisy(self) -> bool:
        """The state is mixed and simulated as a density matrix (no statevector, so no adjoint).

        Readout error alone keeps the state pure (it acts on the measured bits); a
        device snapshot always runs as a density matrix.
        """
        return bool(self.channels) or self.device is not None
