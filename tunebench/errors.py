"""The one exception family the CLI turns into a one-line message and exit code 2, and the
warnings it prints as one ``warning:`` line."""


class TunebenchError(ValueError):
    """Bad input: a malformed file, an unknown name, an impossible value."""


class TuneError(TunebenchError):
    """Bad tuning input: an unknown name, an impossible budget, an incompatible study."""


class TunebenchWarning(UserWarning):
    """Something the user should know, but that does not stop the run."""
