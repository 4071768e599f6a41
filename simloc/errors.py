"""Errors a user can cause. The CLI prints their message and exits with status 2."""


class SimlocError(Exception):
    """A problem with the user's input or environment, with a message that says what to do."""


class GLUnavailableError(SimlocError):
    """No headless OpenGL platform could be created."""


class ParameterError(SimlocError, ValueError):
    """A parameter value (a sensor parameter, a scene or trajectory setting) outside what is accepted."""
