"""Errors a user can cause. The `fusionloc` command prints their message and exits with status 2;
any other exception is a bug and shows its traceback."""


class FusionlocError(Exception):
    """A problem with the user's input, files or environment, with a message that says what to do."""


class ConfigError(FusionlocError, ValueError):
    """An option or configuration value outside what is accepted."""


class TrainingDivergedError(FusionlocError, FloatingPointError):
    """The training loss became NaN or infinite."""
