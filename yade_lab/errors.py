"""Errors the lab raises for bad input and failed runs.

Every input error names the file, the key and the rule that was broken, so a user
can fix the input without reading a traceback.
"""


class LabError(Exception):
    """Base class of every error the lab raises on purpose."""


class LabInputError(LabError, ValueError):
    """Bad input: a material card, case file, measured CSV or parameter table.

    file: path of the offending file (or a description such as '<command line>').
    key: the key, column or field that is wrong.
    rule: the rule it breaks, in words a user understands.
    """

    def __init__(self, file, key, rule):
        self.file = str(file)
        self.key = str(key)
        self.rule = str(rule)
        super().__init__(f"{self.file}: key '{self.key}': {self.rule}")


class RunFailed(LabError, RuntimeError):
    """A simulation stopped for a named physical or numerical cause."""

    def __init__(self, cause, message):
        self.cause = str(cause)
        super().__init__(f"{cause}: {message}")
