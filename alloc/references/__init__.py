"""A family of periodic references, chosen by the scenario key ``reference.kind``.

Every kind is one file with a :class:`~.base.Reference` subclass registered under its kind
name (:func:`~.base.register_reference`).  Its Python ``evaluate`` (position and the first
four derivatives, analytic) is the source of truth; for the compiled loop it hands the
kernel a parameter vector of the one compiled form, a Fourier series (:mod:`.kernel`), and
a test checks the two against each other.
"""

from .base import REFERENCE_KINDS, Reference, get_reference_kind, register_reference
from .circle import CircleReference
from .fourier import FourierReference

__all__ = ["Reference", "CircleReference", "FourierReference", "REFERENCE_KINDS",
           "register_reference", "get_reference_kind"]
