"""Ctrl-C at any moment of the ``dkmp`` command ends it with status 130 and the one line
``dkmp COMMAND: interrupted`` (the command's entry point, :func:`dkmp.cli.main`, installs the
handler here).

This module imports nothing but modules built into the interpreter, and ``dkmp``'s and
``dkmp.cli``'s ``__init__`` import nothing heavy: the SIGINT handler is in place a few
milliseconds after the interpreter starts, before numpy or any of dkmp's dependencies is
imported.

Python's own handler raises KeyboardInterrupt wherever the main thread is, and from some places
it never reaches dkmp's handler (the ``except KeyboardInterrupt`` of :func:`dkmp.cli.main.main`):

* the imports of ``dkmp.cli.main`` itself, before ``main`` runs: a traceback, and the interpreter
  ends by SIGINT;
* an import of an extension module.  Cython compiles into every module with typed memoryviews
  (h5py's, scipy's) a bare ``try: ... except: pass`` around registering its types with
  ``collections.abc.Sequence``, which runs Python code (``ABCMeta.__subclasscheck__``): an
  interrupt there is swallowed and the command runs to its end, exit status 0.  Elsewhere in
  such an import it turns into an ImportError (Cython's string table); once, 1.2 s into
  ``dkmp demo`` (torch's import), the process aborted ("terminate called after throwing an
  instance of 'pybind11::error_already_set'");
* ``__del__`` methods and weakref callbacks, where it is printed as "Exception ignored" and
  lost (importlib's own module locks have such callbacks);
* the construction of a multiprocessing pool, after it started some of its workers and before
  the ``with`` block that terminates them on an error owns the pool: the workers live on, find
  their parent's pipe closed or its semaphores gone, and print a traceback each.

So the handler here raises KeyboardInterrupt at once only outside imports, ``__del__`` and a
pool's construction.  Inside, it keeps the interrupt pending and raises it at the next line of
the first frame below them: the line after the outermost import statement, the first line in
the ``with ctx.Pool(...) as pool:`` block (Python's tracing turned on for that frame alone,
for as long as the import still takes; a second or two).  A second Ctrl-C while one is pending
raises at once, wherever.  An interrupt lost all the same (an ``except:`` at run time) is
raised again: its exception, freed before it reached dkmp's handler, makes it pending at the
line that follows.

Spawned worker processes import the console script's module too: this module does nothing
when imported.
"""

from __future__ import annotations

import _signal  # `signal` without its enums: that module imports enum and functools (~10 ms)
import _thread
import sys

EXIT_INTERRUPTED = 130  # Ctrl-C, as a shell reports SIGINT


class _State:
    installed = False  # our handler is the process's (only in the dkmp command, never in-process)
    main_thread = 0
    pending = False  # an interrupt waits to be raised
    armed = None  # the frame whose next line raises it
    tracer = None  # the trace function there was before (a debugger's), put back after
    handled = False  # dkmp has reported the interrupt
    unraisable_hook = None  # sys.unraisablehook before ours


_state = _State()


class Interrupted(KeyboardInterrupt):
    """The KeyboardInterrupt raised by this module's handler; if it is freed before dkmp
    reported it (swallowed by an ``except:``), the interrupt is pending again."""

    def __del__(self) -> None:
        if _state.installed and not _state.handled and not sys.is_finalizing():
            _make_pending(sys._getframe(1))


#: (end of the file name, function) of the code that constructs a multiprocessing pool.
_POOL_CONSTRUCTION = {
    ("multiprocessing/context.py", "Pool"),
    ("multiprocessing/pool.py", "__init__"),
}


def _unsafe(frame) -> bool:
    """Whether a KeyboardInterrupt raised in ``frame`` may never reach dkmp's handler, or
    reach it only after leaving a mess: it runs for an import (importlib's frames and what they
    run), a ``__del__`` or the construction of a multiprocessing pool."""
    code = frame.f_code
    if code.co_filename.startswith("<frozen importlib") or code.co_name == "__del__":
        return True
    name = code.co_filename.replace("\\", "/")
    return any(name.endswith(end) and code.co_name == f for end, f in _POOL_CONSTRUCTION)


def _resume_frame(frame):
    """The first frame below all the places of :func:`_unsafe` that ``frame`` runs within
    (``frame`` itself if none); None if the whole stack is theirs."""
    resume = frame
    while frame is not None:
        if _unsafe(frame):
            resume = frame.f_back
        frame = frame.f_back
    return resume


def _make_pending(frame) -> None:
    """Raise the interrupt at the next line that the main thread runs in the first frame below
    the places of :func:`_unsafe` that ``frame`` is in (``frame`` itself if none)."""
    if _thread.get_ident() != _state.main_thread:  # freed by another thread
        _thread.interrupt_main()  # as a signal: this module's handler, in the main thread
        return
    _state.pending = True
    if isinstance(sys.exc_info()[1], KeyboardInterrupt):
        return  # another one is on its way to dkmp's handler (or will make this pending)
    resume = _resume_frame(frame)
    if resume is None:
        return  # nothing of dkmp's left to run: main() sees it pending
    if _state.armed is None:
        _state.tracer = sys.gettrace()
    _state.armed = resume
    resume.f_trace = _raise_pending
    if sys.gettrace() is None:
        sys.settrace(_trace_calls)


def _trace_calls(frame, event, arg):
    """The thread's trace function while an interrupt is pending: no tracing of other frames
    (a debugger's trace function, if there was one, is left to trace them)."""
    return None


def _raise_pending(frame, event, arg):
    """The trace function of the frame that raises the pending interrupt: at its next line (or
    where it returns, or an exception leaves it)."""
    if not _state.pending or _state.handled:
        return None
    _disarm()
    _state.pending = False
    raise Interrupted


def _disarm() -> None:
    if _state.armed is not None:
        _state.armed.f_trace = None
        _state.armed = None
        sys.settrace(_state.tracer)
        _state.tracer = None


def _on_sigint(signum: int, frame) -> None:
    if _state.handled:
        raise KeyboardInterrupt  # after dkmp reported one: as Python's own handler
    if not _state.pending and any(_unsafe(f) for f in _stack(frame)):
        _make_pending(frame)
        return
    _disarm()  # a second Ctrl-C while one is pending raises at once
    _state.pending = False
    raise Interrupted


def _stack(frame):
    while frame is not None:
        yield frame
        frame = frame.f_back


def _on_unraisable(unraisable) -> None:
    """An interrupt raised where Python can only print it ("Exception ignored in ..."): made
    pending instead, silently."""
    if isinstance(unraisable.exc_value, Interrupted) and not _state.handled:
        _make_pending(sys._getframe(1))
        return
    (_state.unraisable_hook or sys.__unraisablehook__)(unraisable)


def install() -> None:
    """Make this module's handler the process's handler of SIGINT (from the main thread)."""
    _state.main_thread = _thread.get_ident()
    _state.installed = True
    _state.unraisable_hook = sys.unraisablehook
    sys.unraisablehook = _on_unraisable
    _signal.signal(_signal.SIGINT, _on_sigint)


def interrupt_pending() -> bool:
    """Whether an interrupt has come and not been reported (it may have been turned into
    another exception, or the command ended before it could be raised)."""
    return _state.pending


class Terminated(KeyboardInterrupt):
    """A stop signal (SIGTERM, SIGHUP) raised in the main thread like Ctrl-C, so that every
    ``finally`` and the executor's hold run; the command then ends with its own status
    (128 + the signal's number, as a shell reports it)."""

    def __init__(self, signum: int, name: str) -> None:
        super().__init__(name)
        self.signum, self.name = int(signum), name


def raise_terminated(signum: int, frame: object) -> None:
    """A signal handler: raise :class:`Terminated` (install with ``signal.signal``)."""
    names = {15: "SIGTERM", 1: "SIGHUP"}
    raise Terminated(signum, names.get(signum, f"signal {signum}"))


def interrupted(command: str | None, exc: BaseException | None = None) -> int:
    """Report an interrupt of ``dkmp COMMAND``: the one line on stderr; the exit status
    (130, or 128 + the signal's number for a :class:`Terminated`)."""
    _state.handled = True
    _state.pending = False
    _disarm()
    who = f"dkmp {command}" if command else "dkmp"
    if isinstance(exc, Terminated):
        print(f"{who}: terminated by {exc.name}", file=sys.stderr)
        exec("")
        return 128 + exc.signum
    print(f"{who}: interrupted", file=sys.stderr)
    # CPython notes "an unhandled KeyboardInterrupt" whenever one leaves code run from a
    # string (exec/eval: every dataclass's generated methods, namedtuple), even if it is caught
    # further up, and clears the note at the start of the next such run.  `python -m` (not the
    # console script, whose SystemExit goes through Py_Exit) ends the process by SIGINT when the
    # note is there, whatever the exit status; this run of an empty string clears it.
    exec("")
    return EXIT_INTERRUPTED
