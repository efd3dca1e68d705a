"""Readout-error mitigation for ``<Z_j>`` outputs.

A readout error flips a measured bit: ``p01 = P(read 1 | prepared 0)``,
``p10 = P(read 0 | prepared 1)``. When the flips act on each qubit independently
(tensored readout error, the model of ``qiskit_aer``'s device noise and of
mthree's calibration), the measured marginal of qubit ``j`` depends only on
qubit ``j``'s flips, and
``<Z_j>_measured = (1 - p01 - p10) <Z_j> + (p10 - p01)``. Its inverse
``<Z_j> = (<Z_j>_measured - (p10 - p01)) / (1 - p01 - p10)`` is therefore EXACT
for ``<Z_j>`` (with shots: unbiased, the shot noise scaled by ``1 / (1 - p01 - p10)``).
It equals what mthree (M3) returns for these marginals with the same per-qubit
calibrations (the tensored inverse, tested); M3's subspace solve pays off for
many-qubit bitstring distributions, which qnav never needs, so it is not called here.

Where the flip probabilities come from (``source``):

- ``"device"``: the readout error the backend models (a device snapshot's calibrated
  readout errors for the physical qubits each executed circuit is measured on, then any
  ``readout_error`` modifier), from the engine's ``readout_matrices``;
- ``"calibrate"``: two calibration circuits per qubit layout (all qubits in ``|0>``, and
  all flipped to ``|1>`` by ``RX(pi)``) run once on the backend itself, with its shots
  and noise, counted in ``backend.stats``: ``p01 = (1 - <Z_j>_0) / 2``,
  ``p10 = (1 + <Z_j>_1) / 2``. Preparation errors (the ``RX(pi)`` gate's noise) are
  folded into the calibration, as in every calibration-circuit method. The calibration
  is part of a training checkpoint (:meth:`ReadoutMitigation.state_dict`), so a resumed
  run corrects with the same flips and draws the same shots as an unbroken one;
- ``(p01, p10)`` numbers or per-qubit sequences, or an object with ``p01`` and ``p10``
  attributes (a readout-error noise model).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch

from ..circuit import Gate

SOURCES = ("auto", "device", "calibrate")


def _model_readout(backend) -> bool:
    """The backend models readout error: a device snapshot's (with its ``readout`` part) or a ``readout_error``."""
    noise = getattr(backend.engine, "noise", None)
    if getattr(noise, "readout", None) is not None:
        return True
    return getattr(noise, "device", None) is not None and "readout" in getattr(noise, "device_noise", ("readout",))


class PrepCircuit:
    """Calibration circuit description: ``RX(a_j)`` on every wire (``a = 0`` or ``pi``)."""

    def __init__(self, n_qubits: int):
        self.n_qubits = n_qubits
        self.gates = tuple(Gate("RX", (j,), "encoding", j, ("pad", j)) for j in range(n_qubits))
        self.rotations = self.gates
        self.num_angles = n_qubits

    def angle_mask(self, role: str) -> torch.Tensor:
        return torch.full((self.n_qubits,), role == "all")


def _flip_array(name: str, value, n: int) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy() if np.ndim(value) == 0 else None
    if arr is None:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (n,):
            raise ValueError(f"readout {name} must be a number or {n} numbers (one per qubit), got {value!r}")
    if not np.all((arr >= 0) & (arr <= 1)):
        raise ValueError(f"readout {name} must be probabilities in [0, 1], got {value!r}")
    return arr


class ReadoutMitigation:
    """Per-qubit inverse of tensored readout error on every executed circuit's ``<Z_j>``."""

    name = "readout"

    def __init__(self, source="auto"):
        if isinstance(source, str):
            if source not in SOURCES:
                raise ValueError(f"unknown readout source {source!r}; valid: {', '.join(SOURCES)}, or (p01, p10)")
        elif hasattr(source, "p01") and hasattr(source, "p10"):
            source = (source.p01, source.p10)
        elif not (isinstance(source, (tuple, list)) and len(source) == 2):
            raise ValueError(f"readout source must be one of {SOURCES}, (p01, p10) or a readout model, got {source!r}")
        self.source = source
        self._cache: dict = {}

    # -- calibration -------------------------------------------------------------------
    def resolve(self, backend) -> str | tuple:
        """The concrete source for ``backend``: ``auto`` picks the device snapshot where there is one."""
        if self.source != "auto":
            return self.source
        if _model_readout(backend) and hasattr(backend.engine, "readout_matrices"):
            return "device"
        model = getattr(getattr(backend.engine, "noise", None), "readout", None)  # a readout_error modifier
        if model is not None:  # an engine that cannot say its readout matrices still knows this model's flips
            return (model.p01, model.p10)
        return "calibrate"

    def has_readout_error(self, backend) -> bool:
        if _model_readout(backend):
            return True
        return isinstance(self.source, tuple | list)

    def flips(self, backend, circuit) -> tuple[np.ndarray, np.ndarray]:
        """``(p01, p10)`` per wire of ``circuit`` as executed on ``backend``."""
        source = self.resolve(backend)
        n = circuit.n_qubits
        if isinstance(source, tuple | list):
            return _flip_array("p01", source[0], n), _flip_array("p10", source[1], n)
        engine = backend.engine
        layout = tuple(engine.layout(circuit)) if hasattr(engine, "layout") else tuple(range(n))
        key = (source, layout)
        if key not in self._cache:
            self._cache[key] = (
                self._device(engine, circuit) if source == "device" else self._calibrate(backend, n, layout)
            )
        return self._cache[key]

    @staticmethod
    def _device(engine, circuit) -> tuple[np.ndarray, np.ndarray]:
        if not hasattr(engine, "readout_matrices"):
            raise ValueError(f"readout source 'device' needs an engine that models readout, not {engine.name!r}")
        eye = np.eye(2)
        tables = [eye if m is None else np.asarray(m) for m in engine.readout_matrices(circuit)]  # [prepared, read]
        return np.array([t[0, 1] for t in tables]), np.array([t[1, 0] for t in tables])

    def _calibrate(self, backend, n: int, layout) -> tuple[np.ndarray, np.ndarray]:
        prep = PrepCircuit(n)
        engine = backend.engine
        if hasattr(engine, "layout") and tuple(engine.layout(prep)) != layout:
            raise ValueError(
                f"calibration circuits land on qubits {tuple(engine.layout(prep))}, not the circuit's {layout}; "
                "use readout source 'device'"
            )
        angles = torch.tensor([[0.0] * n, [math.pi] * n], dtype=torch.float64)
        z = backend.base_execute(prep, angles).numpy()
        backend.mitigation_stats["calibration_circuits"] += 2
        backend.mitigation_stats["calibration_shots"] += 2 * (backend.shots or 0)
        p01, p10 = np.clip((1 - z[0]) / 2, 0, 1), np.clip((1 + z[1]) / 2, 0, 1)
        return p01, p10

    # -- checkpointing ------------------------------------------------------------------
    def state_dict(self) -> dict:
        """The calibrations made so far (plain lists: a ``weights_only`` checkpoint holds them).

        ``"calibrate"`` draws shots from the backend's generator once per qubit layout; a resumed
        run that recalibrated would draw at another point of that stream and measure other flips
        than the unbroken run, so the calibration travels with the checkpoint. (``"device"`` and
        given flips are deterministic; they are stored too, which is harmless.)"""
        cache = self._cache.items()
        return {"calibrations": [[src, list(lay), p01.tolist(), p10.tolist()] for (src, lay), (p01, p10) in cache]}

    def load_state_dict(self, state: dict) -> None:
        self._cache = {
            (source, tuple(layout)): (np.asarray(p01, dtype=np.float64), np.asarray(p10, dtype=np.float64))
            for source, layout, p01, p10 in state["calibrations"]
        }

    # -- correction --------------------------------------------------------------------
    def correct(self, backend, circuit, z: torch.Tensor) -> torch.Tensor:
        p01, p10 = self.flips(backend, circuit)
        gain = 1 - p01 - p10
        if np.any(gain <= 0):
            raise ValueError(f"readout error p01 + p10 >= 1 cannot be inverted (p01={p01}, p10={p10})")
        offset = torch.as_tensor(p10 - p01, dtype=z.dtype)
        return (z - offset) / torch.as_tensor(gain, dtype=z.dtype)

    def check_backend(self, backend) -> None:
        if not self.has_readout_error(backend):
            warnings.warn(
                f"readout mitigation on {backend.describe()}, which has no readout error: harmless (the calibration "
                "finds flip probabilities of 0 up to shot and preparation noise) but it costs 2 calibration circuits",
                UserWarning,
                stacklevel=4,
            )

    def __repr__(self) -> str:
        return f"ReadoutMitigation(source={self.source!r})"


__all__ = ["ReadoutMitigation", "SOURCES"]
