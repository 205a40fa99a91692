"""The package's error types.

Every user-facing failure is an :class:`InputError`: a one-line message that names the
file, field or topic at fault, so the command line can print it and exit 2, and a node can
refuse a parameter change with it as the reason.
"""


class InputError(ValueError):
    """Bad input the user can fix (a params file, a CSV, a bag, a parameter value).

    The message is one line and names what is wrong and where, e.g.
    ``config/cantilever.yaml: object.stiffness: must be > 0, got -3``.
    """


class SynthesisError(RuntimeError):
    """A controller synthesis that failed, timed out or gave an unusable controller."""


def one_line(exc: BaseException) -> str:
    """The first line of an exception's message (InputError messages are one line)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
