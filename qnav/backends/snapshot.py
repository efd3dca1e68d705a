"""IBM device snapshots: the calibrated ``FakeBackendV2`` classes of ``qiskit_ibm_runtime.fake_provider``.

A snapshot is what backend ``device`` simulates: the device's basis gates,
coupling map, gate errors and durations, T1/T2 and readout errors, as
recorded by IBM and shipped offline with qiskit-ibm-runtime. (Named
"snapshot" here so it cannot be confused with a PennyLane device such as
``default.mixed``.)
"""

from __future__ import annotations

import functools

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


__all__ = ["DEFAULT_SNAPSHOT", "check_snapshot", "load_snapshot", "snapshot_names"]
