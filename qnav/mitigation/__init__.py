"""Error mitigation inside the training loop: readout correction and zero-noise extrapolation.

``qnav.mitigation.mitigate(backend, "readout+zne", zne_scales=(1, 3, 5))`` returns a
backend whose every execution (forward and every gradient circuit) is mitigated.
"""

from .folding import FoldedCircuit
from .mitigated import MITIGATION_CHOICES, MITIGATIONS, MitigatedBackend, mitigate, parse_mitigation
from .readout import ReadoutMitigation
from .zne import DEFAULT_SCALES, ZNE, extrapolation_weights, parse_scales

__all__ = [
    "DEFAULT_SCALES",
    "MITIGATION_CHOICES",
    "MITIGATIONS",
    "ZNE",
    "FoldedCircuit",
    "MitigatedBackend",
    "ReadoutMitigation",
    "extrapolation_weights",
    "mitigate",
    "parse_scales",
    "parse_mitigation",
]
