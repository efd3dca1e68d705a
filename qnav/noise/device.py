"""The ``device`` base's own settings: which IBM device snapshot, and which parts of its noise.

For ``device``, the snapshot's noise comes in three parts (:data:`DEVICE_NOISE`), any subset of which
applies: ``"gate"`` (each gate's depolarizing error), ``"thermal"`` (relaxation for each gate's duration
with each qubit's T1, T2) and ``"readout"`` (each qubit's two measured assignment errors), as
qiskit-ibm-runtime's local testing mode builds them from the snapshot's properties
(:mod:`qnav.backends.snapshot`). The device name itself is checked by the engine that runs it
(:func:`qnav.backends.make_backend`): offline snapshots, or on engine ``runtime`` IBM backend names.
"""

from __future__ import annotations

from .part import Option

DEVICE_NOISE = ("gate", "readout", "thermal")

OPTIONS = (
    Option("device", "device snapshot for --backend device", kind=str),
    Option(
        "device_noise",
        "parts of the device snapshot's noise (--backend device)",
        kind=str,
        default="gate,readout,thermal",
    ),
)
SUMMARY = (
    "`device` base: the IBM device snapshot (`FakeManilaV2` by default) and which parts of its noise apply, "
    "any of `gate`, `readout`, `thermal` (all by default)"
)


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


__all__ = ["DEVICE_NOISE", "OPTIONS", "check_device_noise"]
