"""Error mitigation inside the training loop: readout correction and zero-noise extrapolation.

``qnav.mitigation.mitigate(backend, "readout+zne", zne_scales=(1, 3, 5))`` returns a
backend whose every execution (forward and every gradient circuit) is mitigated.
"""

from .folding import FoldedCircuit
from .mitigated import MITIGATIONS, MitigatedBackend, mitigate, parse_mitigation
from .readout import ReadoutMitigation
from .zne import DEFAULT_SCALES, ZNE, extrapolation_weights

__all__ = [
    "DEFAULT_SCALES",
    "MITIGATIONS",
    "ZNE",
    "FoldedCircuit",
    "MitigatedBackend",
    "ReadoutMitigation",
    "extrapolation_weights",
    "mitigate",
    "parse_mitigation",
]
