"""IBM device snapshots: the calibrated ``FakeBackendV2`` classes of ``qiskit_ibm_runtime.fake_provider``.

A snapshot is what backend ``device`` simulates: the device's basis gates,
coupling map, gate errors and durations, T1/T2 and readout errors, as
recorded by IBM and shipped offline with qiskit-ibm-runtime. (Named
"snapshot" here so it cannot be confused with a PennyLane device such as
``default.mixed``.)
"""

from __future__ import annotations

import functools

import numpy as np

DEFAULT_SNAPSHOT = "FakeManilaV2"


@functools.cache
def snapshot_names() -> tuple[str, ...]:
    """Names of the device snapshots available offline."""
    from qiskit_ibm_runtime import fake_provider  # slow import (~2 s): only for ``device``
    from qiskit_ibm_runtime.fake_provider.fake_backend import FakeBackendV2

    return tuple(
        sorted(
            name
            for name, obj in vars(fake_provider).items()
            if isinstance(obj, type) and issubclass(obj, FakeBackendV2) and obj is not FakeBackendV2
        )
    )


def check_snapshot(name) -> str:
    """``name`` if it names a snapshot, else ``ValueError`` listing the valid ones."""
    try:
        names = snapshot_names()
    except ImportError as err:
        raise ValueError(f"backend 'device' needs qiskit-ibm-runtime, which is not installed ({err})") from None
    if not isinstance(name, str) or name not in names:
        raise ValueError(f"unknown device {name!r}; valid: {', '.join(names)}")
    return name


def load_snapshot(name: str):
    """A fresh ``FakeBackendV2`` instance of snapshot ``name``."""
    from qiskit_ibm_runtime import fake_provider

    return getattr(fake_provider, check_snapshot(name))()


def device_noise_model(snapshot, parts: tuple[str, ...]):
    """Qiskit Aer's noise model of ``snapshot`` with the chosen parts of :data:`qnav.noise.DEVICE_NOISE`.

    ``NoiseModel.from_backend`` with its three flags: ``gate_error`` (each gate's
    depolarizing part, the reported error less what relaxation explains),
    ``thermal_relaxation`` (T1/T2 relaxation for each gate's duration) and
    ``readout_error`` (each qubit's assignment error).
    """
    from qiskit_aer.noise import NoiseModel

    return NoiseModel.from_backend(
        snapshot,
        gate_error="gate" in parts,
        readout_error="readout" in parts,
        thermal_relaxation="thermal" in parts,
    )


def device_readout(snapshot) -> dict[int, np.ndarray]:
    """Per physical qubit, the snapshot's readout matrix ``M[prepared, read]`` (as ``from_backend`` builds it)."""
    from qiskit_aer.noise.device import basic_device_readout_errors

    return {
        qubits[0]: np.asarray(error.probabilities, dtype=np.float64)
        for qubits, error in basic_device_readout_errors(None, target=snapshot.target)
    }


def device_gate_errors(snapshot, parts: tuple[str, ...], qubits) -> list:
    """``(gate name, qubits, QuantumError)`` of ``snapshot`` restricted to gates on ``qubits``: the
    same errors ``device_noise_model`` attaches (both come from ``basic_device_gate_errors``)."""
    from qiskit_aer.noise.device import basic_device_gate_errors

    if "gate" not in parts and "thermal" not in parts:
        return []
    keep = set(qubits)
    errors = basic_device_gate_errors(
        None, gate_error="gate" in parts, thermal_relaxation="thermal" in parts, target=snapshot.target
    )
    return [(name, q, error) for name, q, error in errors if set(q) <= keep]


__all__ = [
    "DEFAULT_SNAPSHOT",
    "check_snapshot",
    "device_gate_errors",
    "device_noise_model",
    "device_readout",
    "load_snapshot",
    "snapshot_names",
]
