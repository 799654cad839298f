"""The one exception tree of thicklayer.

Every error a user can meet is a :class:`ThickLayerError`. Its message is one
line that names the file (or layer) and says what to do; the command line
prints it as is and exits non-zero (``--debug`` shows the traceback).
"""

from __future__ import annotations


class ThickLayerError(Exception):
    """Root of every thicklayer error.

    Parameters
    ----------
    message : str
        What went wrong, naming the file, line, field or layer.
    hint : str, optional
        What to try instead; appended to the message.
    """

    def __init__(self, message: str, hint: str | None = None):
        self.message = message
        self.hint = hint
        super().__init__(message if not hint else f"{message} (hint: {hint})")


class InputError(ThickLayerError, ValueError):
    """A cloud file or a parameter cannot be used as given."""


class ContourError(ThickLayerError, ValueError):
    """Slicing could not produce a usable contour."""


class LoftError(ThickLayerError, RuntimeError):
    """The CAD kernel could not make (or made a wrong) slab."""


class ExportError(ThickLayerError, RuntimeError):
    """An output file could not be written or read back."""


class PartCheckError(LoftError):
    """A part was built but fails a check against its cloud (``strict``: it leaves out a share of
    the cloud, or its bodies or handles are not the cloud's)."""


class RegistrationError(ThickLayerError, ValueError):
    """Dowel holes cannot be placed or cut as asked."""
