"""The one exception type for problems a user can fix (bad input, missing packages)."""


class UserError(Exception):
    """Bad input or environment that the user can fix: reported in one line, exit code 2."""
