"""IBM device snapshots: the calibrated ``FakeBackendV2`` classes of ``qiskit_ibm_runtime.fake_provider``.

A snapshot is what backend ``device`` simulates: the device's basis gates,
coupling map, gate errors and durations, T1/T2 and readout errors, as
recorded by IBM and shipped offline with qiskit-ibm-runtime. (Named
"snapshot" here so it cannot be confused with a PennyLane device such as
``default.mixed``.)
"""

from __future__ import annotations

import copy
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


def device_properties(snapshot):
    """The snapshot's ``BackendProperties``, the calibration record IBM's runtime builds its local
    simulation from, or None for a backend that has none (a bare ``BackendV2``): then the target."""
    properties = getattr(snapshot, "properties", None)
    return properties() if callable(properties) else None


def device_noise_model(snapshot, parts: tuple[str, ...], qubits=None):
    """The noise model qiskit-ibm-runtime's local testing mode simulates ``snapshot`` with, restricted
    to the chosen parts of :data:`qnav.noise.DEVICE_NOISE` (what ``SamplerV2(mode=snapshot)`` runs),
    and to the gates on ``qubits`` if given.

    ``FakeBackendV2._get_noise_model_from_backend_v2`` (qiskit-ibm-runtime 0.45) builds it from the
    snapshot's ``BackendProperties`` with three flags: ``readout_error`` (each qubit's asymmetric
    assignment matrix, :func:`device_readout`), ``gate_error`` (each gate's depolarizing part, the
    reported error less what relaxation explains) and ``thermal_relaxation`` (T1/T2 relaxation for
    each gate's duration, at temperature 0), the gate parts from :func:`device_gate_errors`. It also
    adds relaxation on ``delay`` instructions (a ``RelaxationNoisePass``); qnav's circuits are never
    scheduled and hold no delays (:class:`qnav.backends.transpiled.Compiled` refuses one), so that
    pass has nothing to act on and is left out.
    """
    from qiskit_aer.noise import NoiseModel

    configuration = getattr(snapshot, "configuration", None)
    model = NoiseModel(basis_gates=configuration().basis_gates) if callable(configuration) else NoiseModel()
    if "readout" in parts:
        from qiskit_aer.noise import ReadoutError

        for q, matrix in sorted(device_readout(snapshot).items()):
            model.add_readout_error(ReadoutError(matrix), [q])
    for name, on, error in device_gate_errors(snapshot, parts, qubits):
        model.add_quantum_error(error, name, on)
    return model


def device_readout(snapshot) -> dict[int, np.ndarray]:
    """Per physical qubit, the snapshot's readout matrix ``M[prepared, read]`` as the runtime's local
    testing mode applies it: ``basic_device_readout_errors(properties)``, asymmetric
    (``[[1 - prob_meas1_prep0, prob_meas1_prep0], [prob_meas0_prep1, 1 - prob_meas0_prep1]]``).

    A qubit the properties give no readout for takes the target's ``measure`` error (symmetric: the
    target keeps only the mean of the two flips), as does every qubit of a backend without properties.
    """
    from qiskit_aer.noise.device import basic_device_readout_errors

    def table(errors):
        return {qubits[0]: np.asarray(error.probabilities, dtype=np.float64) for qubits, error in errors}

    out = table(basic_device_readout_errors(None, target=snapshot.target))
    properties = device_properties(snapshot)
    if properties is not None:
        out.update(table(basic_device_readout_errors(properties)))
    return out


def device_gate_errors(snapshot, parts: tuple[str, ...], qubits=None) -> list:
    """``(gate name, qubits, QuantumError)`` of ``snapshot``'s gates (only those on ``qubits``, if
    given), as the runtime's local testing mode builds them: ``basic_device_gate_errors(properties,
    gate_error=, thermal_relaxation=, temperature=0)``; from the target for a backend without
    properties (the two agree to 1e-15 on every fake snapshot checked, tests/test_device_noise.py).

    Temperature 0 (the runtime's default) makes the excited-state population that Aer derives from a
    qubit's frequency, ``1 / (1 + exp(h f / (k_B T)))``, zero: relaxation decays towards ``|0>``.
    """
    import warnings

    from qiskit_aer.noise.device import basic_device_gate_errors

    if "gate" not in parts and "thermal" not in parts:
        return []
    flags = {"gate_error": "gate" in parts, "thermal_relaxation": "thermal" in parts}
    keep = None if qubits is None else set(qubits)
    properties = device_properties(snapshot)
    if properties is not None and keep is not None:
        # Only the gates on the wanted qubits: building every error of a 133-qubit device takes ~25 s.
        properties = copy.copy(properties)
        properties.gates = [g for g in properties.gates if set(g.qubits) <= keep]
    with warnings.catch_warnings():
        # as the runtime does: Aer warns about every unphysical T2 it truncates to 2 T1
        warnings.filterwarnings("ignore", module="qiskit_aer.noise.device.models")
        if properties is not None:
            errors = basic_device_gate_errors(properties, temperature=0, **flags)
        else:
            errors = basic_device_gate_errors(None, target=snapshot.target, **flags)
    return [(name, tuple(q), error) for name, q, error in errors if keep is None or set(q) <= keep]


__all__ = [
    "DEFAULT_SNAPSHOT",
    "check_snapshot",
    "device_gate_errors",
    "device_noise_model",
    "device_properties",
    "device_readout",
    "load_snapshot",
    "snapshot_names",
]
