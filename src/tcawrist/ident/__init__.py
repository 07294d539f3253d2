"""System identification of the TCA wrist from open-loop logs (simulation-error method).

See :func:`tcawrist.ident.fit.identify` and docs/identification.md.
"""

from tcawrist.ident.data import IdentificationError
from tcawrist.ident.fit import FitOptions, IdentResult, identify
from tcawrist.ident.parameters import PARAMETERS

__all__ = ["identify", "FitOptions", "IdentResult", "IdentificationError", "PARAMETERS"]
