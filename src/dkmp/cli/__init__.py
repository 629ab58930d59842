"""The ``dkmp`` command: :func:`main` is its entry point (``[project.scripts]``); the parsers and
handlers are :mod:`dkmp.cli.main` and one module per command.

Nothing heavy is imported here: the SIGINT handler of :mod:`dkmp._interrupt` is in place
before any of dkmp's dependencies is (a Ctrl-C during the imports ends the command like one
later, with status 130 and one line).
"""

from __future__ import annotations

import sys


def _command_of(argv: list[str]) -> str | None:
    """The command ``dkmp ARGV`` names (its first argument that is not an option)."""
    return next((arg for arg in argv if not arg.startswith("-")), None)


def main() -> int:
    """``dkmp``: the command line ``sys.argv``; returns the exit status (for ``sys.exit``)."""
    from dkmp import _interrupt

    _interrupt.install()
    command = _command_of(sys.argv[1:])
    try:
        from dkmp.cli.main import main as run  # all of dkmp's imports, under the handler

        status = run()
    except KeyboardInterrupt as exc:
        return _interrupt.interrupted(command, exc)
    if _interrupt.interrupt_pending():  # it came too late to stop the command (outputs whole)
        return _interrupt.interrupted(command)
    return status
