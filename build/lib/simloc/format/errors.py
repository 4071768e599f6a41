"""The error every reader of the dataset format raises: a file is missing, unreadable or malformed."""

from simloc.errors import SimlocError


class DatasetFormatError(SimlocError, ValueError):
    """A dataset file is missing, unreadable or malformed. The message names the file."""
