"""The project's own exceptions.

Every error a user can cause with bad input is a :class:`DkmpError`; the command line prints its
message on one line and exits non-zero instead of showing a traceback.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path


class DkmpError(Exception):
    """Base class of all errors raised on purpose by dkmp."""

    def cli_message(self) -> str:
        """The message as the command line shows it: one line, and the Python argument
        ``force=True`` named as the option ``--force``."""
        return " ".join(str(self).split()).replace("force=True", "--force")


class InputError(DkmpError, ValueError):
    """An argument has the wrong shape, type or value; the message names it."""


class DatasetError(DkmpError, ValueError):
    """A dataset file is missing, malformed, or a demonstration in it is invalid."""


class DemonstrationIndexError(DatasetError):
    """A demonstration asked for by index that the file does not hold (``n_demos`` it does
    hold, ``index`` the first one asked for beyond them): callers that took the index from an
    option name it (``--demo``)."""

    def __init__(self, message: str, n_demos: int, index: int) -> None:
        super().__init__(message)
        self.n_demos, self.index = n_demos, index


class ModelFileError(DkmpError):
    """A saved model directory is missing, truncated, foreign or of an unknown version."""


class OutputExistsError(DkmpError):
    """An output already exists and ``force`` was not given.

    Attributes
    ----------
    path : path-like or None
        The output.
    """

    def __init__(self, message: str, path=None) -> None:
        super().__init__(message)
        self.path = path


class OutputRefusedError(DkmpError):
    """An output would lose data whatever ``force`` says: it is an input, contains one, would
    replace part of an input directory, or is a directory holding files dkmp did not write."""


class OutputWriteError(DkmpError, OSError):
    """Writing an output failed (disk full, permissions); nothing is left at the output.

    Attributes
    ----------
    path : path-like
        The output the message names.
    reason : str
        What went wrong (``"No space left on device"``).
    errno : int or None
        The cause's error number (``errno.ENOSPC``).
    """

    path = None
    reason = ""


class ConvergenceWarning(UserWarning):
    """An iterative fit (EM) stopped at its iteration limit before meeting its tolerance."""


def name_option(exc: DkmpError, option: str, path: Path) -> None:
    """Make ``exc``'s message start with the option (and the file) it is about."""
    message = str(exc)
    if message.startswith(option):
        return
    exc.args = (
        f"{option} {message}" if message.startswith(str(path)) else f"{option} {path}: {message}",
    )


@contextlib.contextmanager
def about(option: str, path: Path) -> Iterator[None]:
    """Errors raised in the block are about the input ``option`` names."""
    try:
        yield
    except DkmpError as exc:
        name_option(exc, option, path)
        raise
