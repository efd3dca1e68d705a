"""Learnability analysis: Fisher information, effective dimension, gradient statistics.

- :mod:`.fisher`: the critic's Fisher information over an input distribution, as a regression model
  (all parameters; the Nav-Q paper's table) or of the circuit's outcome distribution (Abbas et al.).
- :mod:`.effective_dimension`: Abbas et al.'s (normalised) effective dimension and Fisher spectrum.
- :mod:`.gradient_variance`: variance of the value gradient over random parameters and inputs.
"""

from .effective_dimension import (
    EffectiveDimension,
    FisherSamples,
    effective_dimension,
    effective_dimension_from_eigenvalues,
    fisher_samples,
)
from .fisher import KINDS, fisher_dimension, fisher_factors, fisher_information, outcome_jacobian, sample_weights
from .jacobians import flat_parameters, sample_parameters, value_jacobian
from .simulator import Simulator, outcome_probabilities

__all__ = [
    "KINDS",
    "Simulator",
    "EffectiveDimension",
    "FisherSamples",
    "effective_dimension",
    "effective_dimension_from_eigenvalues",
    "fisher_dimension",
    "fisher_factors",
    "fisher_information",
    "fisher_samples",
    "flat_parameters",
    "outcome_jacobian",
    "outcome_probabilities",
    "sample_parameters",
    "sample_weights",
    "value_jacobian",
]
