"""Exceptions raised by tinympc.

Every error about user input is a :class:`ValueError` subclass whose message
names the offending argument (``argument`` attribute) and what is wrong.
"""


class DataError(ValueError):
    """Invalid problem data: a wrong shape, a NaN, an indefinite weight, ...

    Attributes
    ----------
    argument : str
        Name of the argument that is wrong (``"Q"``, ``"x_min"``, ``"x0"``, ...).
    """

    def __init__(self, argument, message):
        self.argument = argument
        super().__init__(f"{argument}: {message}")


class SettingsError(DataError):
    """Invalid solver setting (unknown name, or a value out of range)."""


class NotMPCStructuredError(ValueError):
    """A quadratic program that does not have the structure of an MPC problem.

    Attributes
    ----------
    rule : str
        Short name of the structural rule that failed (for example
        ``"no-dynamics"`` or ``"cost-coupling"``).
    variables : ndarray of int or None
        The QP variables the message names (for ``"unassigned-variable"``: every variable
        that belongs to no stage), so that an adapter can name them in its own terms.
    template : str or None
        The message with ``{variables}`` where they are named.
    """

    def __init__(self, rule, message, variables=None, template=None):
        self.rule = rule
        self.variables = variables
        self.template = template
        super().__init__(f"not MPC-structured ({rule}): {message}")
