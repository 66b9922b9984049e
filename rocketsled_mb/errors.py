"""Errors raised for bad input: one readable line naming the field, the value and what was expected."""


class InputError(ValueError):
    """Bad user input (scenario field, CLI option, data file).

    The message always names the field, the offending value and what was expected, so the CLI can
    print it as one line without a traceback.
    """

    def __init__(self, field: str, value, expected: str):
        self.field = field
        self.value = value
        self.expected = expected
        super().__init__(f"{field}: got {value!r}, expected {expected}")


class SimulationError(RuntimeError):
    """A run that diverged or left its valid domain (time, element and quantity named)."""
