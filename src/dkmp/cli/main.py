"""The ``dkmp`` command's parser and its runner.

Every sub-command comes from a module of :mod:`dkmp.cli` (:data:`COMMAND_MODULES`) and checks
all its options, inputs and outputs before it starts working.  Whatever goes wrong is one line
on stderr that names the option or the file (``--debug`` adds the traceback); outputs appear
whole or not at all.  Exit status: :data:`dkmp.cli.args.EXIT_STATUS`.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import os
import sys
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path

from dkmp import _interrupt
from dkmp._io import Output
from dkmp.cli.args import (
    EPILOG,
    EXIT_FAILURE,
    EXIT_USAGE,
    MESSAGE_MAX_CHARS,
    SEED_MAX,
    UsageError,
    add_debug,
    prepare,
)
from dkmp.errors import (
    DkmpError,
)

#: Inputs and outputs of the commands other modules register, for the checks every command
#: makes before it starts: command → ({dest: option} of inputs, {dest: option} of outputs).
OTHER_COMMAND_PATHS: dict[str, tuple[dict[str, str], dict[str, str]]] = {
    "simulate": ({}, {"out": "--out"}),
    # Without --out, split replaces DATA.h5 itself (with --force): its own, atomic, business.
    "split": ({"data": "DATA.h5"}, {"out": "--out"}),
    "import-bag": ({"bag": "BAG", "topics": "--topics", "labels": "--labels"}, {"out": "--out"}),
    # trial checks its --model directories itself (SCENARIO=DIR); teleop appends to its --out.
    "trial": ({}, {"out": "--out"}),
    "gui": ({"model": "--model", "scene": "--scene"}, {"log": "--log"}),
}


#: The outputs among those that are directories, written and replaced as a whole.
OTHER_COMMAND_DIRECTORIES = {("trial", "out")}


#: Seeds of those commands' options, checked against the limit of ``--seed``.
OTHER_COMMAND_SEEDS = {"seed": "--seed", "split_seed": "--split-seed"}


def _check_other_command(args: argparse.Namespace) -> None:
    """The generic checks for a command registered by another module: its seeds within the
    limits, its outputs neither inputs nor existing without ``--force``."""
    for dest, option in OTHER_COMMAND_SEEDS.items():
        value = getattr(args, dest, None)
        if isinstance(value, int) and not 0 <= value <= SEED_MAX:
            raise UsageError(
                f"argument {option}: expected a number from 0 to {SEED_MAX}, got {value}"
            )
    inputs, outputs = OTHER_COMMAND_PATHS.get(args.command, ({}, {}))
    given = [
        Output(opt, Path(getattr(args, d)), (args.command, d) in OTHER_COMMAND_DIRECTORIES)
        for d, opt in outputs.items()
        if getattr(args, d)
    ]
    if given:
        paths = {opt: getattr(args, d, None) for d, opt in inputs.items()}
        prepare(args, {k: Path(v) for k, v in paths.items() if v is not None}, given)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (and exit status 2, as argparse's)."""

    commands: dict[str, argparse.ArgumentParser]  # the sub-commands' parsers, by name

    def error(self, message: str) -> None:  # type: ignore[override]
        message = " ".join(message.split())[:MESSAGE_MAX_CHARS]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


#: The modules that register the commands, in the order of ``dkmp --help``, with the
#: commands each adds.  Each imports what its commands need only when they run (rosbags, MuJoCo,
#: viser, ...).
COMMAND_MODULES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("dkmp.cli.train", ("train",)),
    ("dkmp.cli.evaluate", ("evaluate",)),
    ("dkmp.cli.predict", ("predict",)),
    ("dkmp.cli.demo", ("demo",)),
    ("dkmp.cli.reproduce", ("reproduce",)),
    ("dkmp.cli.simulate", ("simulate",)),  # the optional extra dkmp[sim]
    ("dkmp.cli.import_bag", ("import-bag",)),
    ("dkmp.cli.data", ("split",)),
    ("dkmp.cli.study", ("study",)),
    ("dkmp.cli.execute", ("execute",)),
    ("dkmp.cli.trial", ("trial", "teleop")),
    ("dkmp.cli.gui", ("gui",)),
    ("dkmp.cli.cameras", ("cameras",)),
)


_OPTIONAL_COMMAND_MODULES = ("dkmp.cli.simulate",)


def _register_commands(sub: argparse._SubParsersAction, command: str | None) -> bool:
    """Add the commands of :data:`COMMAND_MODULES` to ``sub``: all, or with ``command`` only
    the module of ``command``.  False if ``command`` names none of them (a
    typo, or the command of an extra that is not installed)."""
    found = command is None
    for module, commands in COMMAND_MODULES:
        if command is not None and command not in commands:
            continue
        try:
            register = importlib.import_module(module).register
        except ImportError:
            if module not in _OPTIONAL_COMMAND_MODULES:
                raise
            continue
        register(sub)
        found = True
    return found


def chosen_command(argv: Sequence[str]) -> str | None:
    """The command ``dkmp ARGV`` runs, when parsing it needs that command's parser only: the
    first argument, after nothing but ``--debug`` (or an abbreviation argparse accepts).  None
    when it may need all (``--help``, an error that lists the commands, anything unusual)."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg
        if not (len(arg) > 2 and "--debug".startswith(arg)):
            return None
    return None


#: The commands that check their own outputs (the others get the generic check of
#: :func:`_check_other_command`).
_OWN_COMMANDS = ("train", "evaluate", "predict", "demo", "reproduce")


def build_parser(command: str | None = None) -> _Parser:
    """The ``dkmp`` parser with every command, or enough to parse a command line of
    ``command`` (see :func:`chosen_command`): then only that command's parser is built and only
    the module that registers it imported (``dkmp predict`` starts faster).
    """
    parser = _Parser(
        prog="dkmp",
        description="Domain knowledge-informed movement primitives for gallbladder retraction.",
        epilog=EPILOG,
    )
    add_debug(parser, top=True)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    if not _register_commands(sub, command):
        return build_parser()  # the command is not there: argparse's error lists all
    for p in sub.choices.values():
        add_debug(p)
        p.epilog = p.epilog or EPILOG
    parser.commands = sub.choices
    return parser


def _one_line(text: str) -> str:
    text = " ".join(text.split())
    return text if len(text) <= MESSAGE_MAX_CHARS else text[: MESSAGE_MAX_CHARS - 3] + "..."


def _os_error_message(exc: OSError) -> str:
    """An OSError as '<file>: <reason>' (Python's own text names the file last, if at all)."""
    if exc.filename is None:
        return str(exc)
    text = f"{exc.filename}: {exc.strerror or exc}"
    return text + (f" (and {exc.filename2})" if exc.filename2 else "")


def _error_message(exc: Exception) -> str:
    if isinstance(exc, DkmpError):
        return exc.cli_message()
    if isinstance(exc, OSError):
        return _os_error_message(exc)
    if isinstance(exc, MemoryError):
        return "out of memory: the inputs ask for more than this machine has"
    return (
        f"unexpected {type(exc).__name__}: {exc} (a bug in dkmp; rerun with --debug to see the "
        "traceback, and please report it)"
    )


def _show_warning(command: str, message, category, filename, lineno, file=None, line=None):
    """Warnings as one line each, like errors (not Python's two-line form with source)."""
    print(f"dkmp {command}: warning: {_one_line(str(message))}", file=sys.stderr)


def _silence_stdout() -> None:
    """After the reader of our stdout went away (``| head``): send what is left nowhere, so
    that the interpreter's last flush does not fail again."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` stands for an interrupt: a KeyboardInterrupt among its causes (a library
    that turned one into its own error), or one that came and could not be raised yet."""
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return True
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return _interrupt.interrupt_pending()


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``dkmp ARGV``; return the exit status (argparse's own errors and ``--help`` raise
    SystemExit with status 2 and 0).

    The ``dkmp`` command is :func:`dkmp.cli.main`, which runs this one under its own SIGINT
    handler (an interrupt anywhere, the imports included, reaches the ``except
    KeyboardInterrupt`` here or there); called from Python, this one leaves SIGINT alone.
    """
    parser = build_parser(chosen_command(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    command = args.command
    with warnings.catch_warnings():
        warnings.showwarning = functools.partial(_show_warning, command)
        try:
            if command not in _OWN_COMMANDS:
                _check_other_command(args)
            status = int(args.func(args) or 0)
            sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
            return status
        except UsageError as exc:
            parser.commands[command].error(str(exc))
        except BrokenPipeError:
            _silence_stdout()
            return EXIT_FAILURE
        except KeyboardInterrupt as exc:
            return _interrupt.interrupted(command, exc)
        except Exception as exc:
            if _caused_by_interrupt(exc):
                return _interrupt.interrupted(command)
            if getattr(args, "debug", False):
                traceback.print_exception(exc)
            print(f"dkmp {command}: error: {_one_line(_error_message(exc))}", file=sys.stderr)
            return EXIT_FAILURE
    return EXIT_FAILURE  # not reached: sub.error exits


if __name__ == "__main__":  # python -m dkmp.cli.main: as the dkmp command
    from dkmp.cli import main as console

    sys.exit(console())
