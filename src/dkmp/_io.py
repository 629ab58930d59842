"""Atomic outputs, and the checks every command makes before it writes.

A crash never leaves half an output behind, and ``force`` replaces only what dkmp wrote:

* Every file or directory is written under a temporary name beside its target and renamed onto
  it when complete; several files of one command are published together (:func:`atomic_files`).
* Temporaries are named ``.<target>.<host>-<pid>.<token>.dkmp-tmp``: the host tag and the
  process id tell a later run whether the writer is still alive, so
  :func:`remove_stale_temporaries` removes those of killed runs and never a live writer's.
* A directory written by :func:`atomic_directory` carries ``.dkmp-manifest.json`` listing
  everything in it.  With ``force`` a directory is replaced only if manifests account for all it
  holds; files added later to such a directory by dkmp (``evaluate``'s metrics in a model
  directory) are listed in a side manifest ``.dkmp-manifest.<name>.json`` next to them.
* :func:`check_outputs` refuses, before any work, an output that is an input, contains one, or
  would replace a file of an input directory (a model's ``model.json``, ...).

Messages name ``force=True``; the command line shows them with ``--force``
(:meth:`dkmp.errors.DkmpError.cli_message`).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import functools
import hashlib
import json
import os
import re
import shutil
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dkmp.errors import InputError, OutputExistsError, OutputRefusedError, OutputWriteError

#: The manifest of a directory written by :func:`atomic_directory`.
MANIFEST = ".dkmp-manifest.json"
#: Side manifests of files dkmp added later to such a directory: ``.dkmp-manifest.<name>.json``.
_SIDE_MANIFEST = re.compile(r"^\.dkmp-manifest\..+\.json$")
MANIFEST_FORMAT = "dkmp-manifest"
#: What a model directory holds (``persist.save_model_dir`` plus ``dkmp train``'s figure); a
#: model directory written before manifests existed is recognised by these names.
MODEL_FILES = ("model.json", "weights.safetensors", "training_curve.json", "training_curve.png")
#: Longest part of the target's name kept in a temporary's name (names are limited to 255 bytes).
_NAME_KEEP = 100

_TEMP = re.compile(
    r"^\.(?P<target>.+)\.(?P<host>[0-9a-f]{8})-(?P<pid>[0-9]{1,10})\.[0-9a-f]{8}"
    r"\.dkmp-(?P<kind>tmp|old)$"
)
#: Temporaries of dkmp before 0.1 named them with mkstemp: no writer to check, so they are only
#: reported.
_LEGACY_TEMP = re.compile(r"^\..+\.[a-z0-9_]{8}\.(tmp|old)$")
#: Temporaries this process is writing now (absolute paths): never stale.
_LIVE: set[str] = set()


@functools.cache
def _host_tag() -> str:
    """Eight hex digits naming this host: a process id only means something on its own host."""
    # Imported here: the socket module takes milliseconds to load, and most runs of most
    # commands (predict) never name a temporary.
    import socket

    return hashlib.sha1(socket.gethostname().encode()).hexdigest()[:8]


def _temporary_name(target: Path, kind: str = "tmp") -> Path:
    name = target.name[:_NAME_KEEP] or "output"
    token = os.urandom(4).hex()  # what secrets.token_hex(4) is
    return target.parent / f".{name}.{_host_tag()}-{os.getpid()}.{token}.dkmp-{kind}"


def _register(path: Path) -> Path:
    _LIVE.add(os.path.abspath(path))
    return path


def _unregister(path: Path) -> None:
    _LIVE.discard(os.path.abspath(path))


def _default_modes(path: Path) -> None:
    """Give ``path`` (and, for a directory, all in it) the permissions a plain open() or mkdir
    would have given: some writers (safetensors) create files private to the owner."""
    mask = os.umask(0)
    os.umask(mask)
    paths = [path] + (list(path.rglob("*")) if path.is_dir() else [])
    for p in paths:
        if not p.is_symlink():
            os.chmod(p, (0o777 if p.is_dir() else 0o666) & ~mask)


def _remove(path: Path) -> None:
    """Remove a file or directory tree, ignoring what is already gone or cannot be removed (a
    cleanup must not hide the error that caused it)."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            path.unlink()


# -- stale temporaries ------------------------------------------------------------------------


def _process_start(pid: int) -> float | None:
    """Start time of process ``pid`` (seconds since the epoch), or None where /proc cannot say."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        ticks = int(stat.rsplit(")", 1)[1].split()[19])  # field 22, starttime
        boot = next(
            int(line.split()[1])
            for line in Path("/proc/stat").read_text().splitlines()
            if line.startswith("btime ")
        )
        return boot + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def _writer_alive(pid: int, mtime: float) -> bool:
    """Whether process ``pid`` of this host may still be writing a temporary last modified at
    ``mtime``.  In doubt, alive: a temporary kept by mistake costs disk, one removed by mistake
    costs a run."""
    if pid == os.getpid():
        return False  # this process's own live temporaries are in _LIVE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OverflowError, ValueError):
        return False  # not a possible process id
    except OSError:
        return True  # e.g. another user's process
    start = _process_start(pid)
    # A process that started after the temporary was last written cannot have written it: the
    # id was reused (containers reuse small ids on every run).
    return start is None or start <= mtime + 1.0


@dataclass
class Sweep:
    """What :func:`remove_stale_temporaries` did in one directory.

    Attributes
    ----------
    removed : list of Path
        Temporaries of dead dkmp processes, removed.
    kept : list of Path
        Temporaries that may be stale but were left alone: another host's, an older dkmp's, or
        one that could not be removed.
    orphaned : list of (Path, Path)
        (moved-aside previous output, its target): a dead writer moved the previous directory
        aside and did not put the new one in place; the user may rename it back.
    """

    removed: list[Path] = field(default_factory=list)
    kept: list[Path] = field(default_factory=list)
    orphaned: list[tuple[Path, Path]] = field(default_factory=list)


def remove_stale_temporaries(directory: str | os.PathLike) -> Sweep:
    """Remove the temporaries that killed dkmp processes left in ``directory``.

    A temporary is stale when its name carries this host's tag and the id of a process that is
    gone (or that started after the temporary was last written).  A live writer's temporaries,
    including this process's own, are never touched.
    """
    sweep = Sweep()
    directory = Path(directory)
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return sweep
    for entry in entries:
        match = _TEMP.match(entry.name)
        path = directory / entry.name
        if match is None:
            if _LEGACY_TEMP.match(entry.name):
                sweep.kept.append(path)
            continue
        if os.path.abspath(path) in _LIVE:
            continue
        if match["host"] != _host_tag():
            sweep.kept.append(path)
            continue
        try:
            mtime = entry.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue  # removed meanwhile
        if _writer_alive(int(match["pid"]), mtime):
            continue
        target = directory / match["target"]
        if match["kind"] == "old" and not os.path.lexists(target):
            # The writer died between moving the previous output aside and putting the new one
            # in place: this is the only copy, so leave it for the user to rename back.
            sweep.orphaned.append((path, target))
            continue
        _remove(path)
        (sweep.kept if os.path.lexists(path) else sweep.removed).append(path)
    return sweep


# -- manifests --------------------------------------------------------------------------------


def _read_manifest(path: Path) -> set[str] | None:
    """The entries a manifest lists (relative POSIX paths, directories ending in '/'), or None
    if it is missing or not a dkmp manifest."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        return None
    entries = data.get("entries")
    if not isinstance(entries, list) or not all(isinstance(e, str) for e in entries):
        return None
    return set(entries)


def _is_model_description(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 20)
        return json.loads(head).get("format") == "dkmp-model"
    except (OSError, ValueError, RecursionError, AttributeError):
        return False


def _main_listing(directory: Path) -> set[str] | None:
    """What wrote ``directory`` says it holds: its main manifest's entries (and the manifest),
    the model files of a model saved before manifests existed, or None."""
    listed = _read_manifest(directory / MANIFEST)
    if listed is not None:
        return listed | {MANIFEST}
    if _is_model_description(directory / "model.json"):
        return set(MODEL_FILES)
    return None


def _covered_here(directory: Path) -> set[str]:
    """Names (relative to ``directory``) that its manifests account for, the manifests too."""
    covered = _main_listing(directory) or set()
    try:
        names = os.listdir(directory)
    except OSError:
        names = []
    for name in names:
        if _SIDE_MANIFEST.match(name):
            listed = _read_manifest(directory / name)
            if listed is not None:
                covered |= listed | {name}
    return covered


def _unlisted(root: Path, limit: int = 4) -> list[str]:
    """Up to ``limit`` entries under ``root`` (relative paths) that no dkmp manifest accounts
    for; empty when dkmp wrote everything in it."""
    covered: set[str] = set()
    found: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        rel = here.relative_to(root).as_posix()
        prefix = "" if rel == "." else rel + "/"
        covered |= {prefix + name for name in _covered_here(here)}
        descend = []
        for name in sorted(dirnames) + sorted(filenames):
            real_dir = name in dirnames and not (here / name).is_symlink()
            key = prefix + name + ("/" if real_dir else "")
            if key not in covered and key.rstrip("/") not in covered:
                found.append(key)
                if len(found) >= limit:
                    return found
            elif real_dir:
                descend.append(name)
        dirnames[:] = descend  # what is already reported need not be walked
    return found


def _write_manifest(directory: Path) -> None:
    """List everything in ``directory`` in its manifest (replacing side manifests, whose
    entries it now lists)."""
    for name in os.listdir(directory):
        if _SIDE_MANIFEST.match(name):
            (directory / name).unlink()
    entries = []
    for dirpath, dirnames, filenames in os.walk(directory):
        here = Path(dirpath)
        rel = here.relative_to(directory).as_posix()
        prefix = "" if rel == "." else rel + "/"
        entries += [prefix + d + "/" for d in dirnames if not (here / d).is_symlink()]
        entries += [prefix + d for d in dirnames if (here / d).is_symlink()]
        entries += [prefix + f for f in filenames if prefix + f != MANIFEST]
    manifest = {"format": MANIFEST_FORMAT, "format_version": 1, "entries": sorted(entries)}
    (directory / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")


def _has_main_manifest(directory: Path) -> bool:
    return _read_manifest(directory / MANIFEST) is not None


# -- checks -----------------------------------------------------------------------------------


def _where(path: Path, option: str | None) -> str:
    return f"{option} {path}" if option else str(path)


def check_writable(path: str | os.PathLike, force: bool, option: str | None = None) -> Path:
    """Return ``path`` as a Path; raise :class:`OutputExistsError` if it exists and ``force`` is
    false."""
    path = Path(path)
    if os.path.lexists(path) and not force:
        raise OutputExistsError(
            f"{_where(path, option)} already exists; pass force=True to overwrite it", path=path
        )
    return path


def _check_directory_target(path: Path, force: bool, option: str | None = None) -> None:
    """The checks of a directory output: absent, or (with ``force``) a directory dkmp wrote."""
    check_writable(path, force, option)
    if not os.path.lexists(path):
        return
    where = _where(path, option)
    if path.is_symlink():
        raise OutputRefusedError(
            f"{where}: is a symbolic link; give the directory it points to, or another path"
        )
    if not path.is_dir():
        raise OutputRefusedError(
            f"{where}: is a file, not a directory dkmp wrote; remove it or write elsewhere"
        )
    remove_stale_temporaries(path)  # a killed `evaluate` may have left one inside
    foreign = _unlisted(path)
    if foreign:
        why = (
            "not listed in its dkmp manifests"
            if _has_main_manifest(path)
            else f"and it has no {MANIFEST}: dkmp did not write it"
        )
        raise OutputRefusedError(
            f"{where}: holds {', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''} "
            f"({why}); "
            "force=True replaces only a directory dkmp wrote entirely: move those away or "
            "write elsewhere"
        )


def _check_file_target(path: Path, force: bool, option: str | None = None) -> None:
    check_writable(path, force, option)
    if path.is_dir():
        raise OutputRefusedError(f"{_where(path, option)}: is a directory; expected a file name")


def _check_parent(path: Path, option: str | None) -> None:
    """The nearest existing ancestor of ``path`` must be a directory this process can write in,
    so that a failure shows before the work rather than after it."""
    ancestor = path.absolute().parent
    while not os.path.lexists(ancestor) and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputRefusedError(f"{_where(path, option)}: {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputRefusedError(
            f"{_where(path, option)}: cannot write in {ancestor} (permission denied)"
        )


@dataclass(frozen=True)
class Output:
    """One output of a command, as :func:`check_outputs` sees it.

    Attributes
    ----------
    option : str
        How the user named it (``"--out"``); used in messages.
    path : Path
    directory : bool
        A directory written (and replaced) as a whole, rather than a file.
    """

    option: str
    path: Path
    directory: bool = False


def _real(path: str | os.PathLike) -> Path:
    return Path(os.path.realpath(path))


def _inside(inner: Path, outer: Path) -> bool:
    return inner != outer and inner.is_relative_to(outer)


def _protected_in(directory: Path, relative: str) -> bool:
    """Whether writing ``relative`` inside the input ``directory`` would replace part of it: a
    model file, what its main manifest lists (what wrote the directory), or, in a directory dkmp
    did not write, anything that exists.  A new file beside them (metrics) is fine."""
    if relative.split("/")[0] in MODEL_FILES + (MANIFEST,):
        return True
    listed = _main_listing(directory)
    if listed is None:
        return os.path.lexists(directory / relative)
    return relative in listed or relative + "/" in listed


def check_outputs(
    outputs: Iterable[Output],
    inputs: Mapping[str, str | os.PathLike | None],
    force: bool,
) -> None:
    """Refuse outputs that would lose data, before any work is done.

    Each output (paths resolved, symbolic links followed) may not be an input, may not be a
    directory containing an input, and may not replace a file of an input directory (its
    ``model.json``, ``weights.safetensors``, what its manifest lists; a new file beside them is
    fine).  Two outputs may not share a path.  An existing output needs ``force``; a directory is
    then replaced only if dkmp wrote everything in it.  The output's directory must exist or be
    creatable.

    Parameters
    ----------
    outputs : iterable of Output
    inputs : mapping of str to path-like or None
        Input paths by the option that named them (``{"--data": "d.h5"}``); None is skipped.
    force : bool

    Raises
    ------
    OutputExistsError
        An output exists and ``force`` is false.
    OutputRefusedError
        Any other rule above; the message names the option and the path.
    """
    seen: dict[Path, Output] = {}
    real_inputs = {opt: (Path(p), _real(p)) for opt, p in inputs.items() if p is not None}
    for out in outputs:
        real = _real(out.path)
        where = _where(out.path, out.option)
        if real in seen:
            raise OutputRefusedError(
                f"{where}: the same path as {seen[real].option}; give each output its own path"
            )
        seen[real] = out
        for opt, (given, real_in) in real_inputs.items():
            if real == real_in:
                raise OutputRefusedError(
                    f"{where}: that is the input {opt} {given}; write elsewhere"
                )
            if _inside(real_in, real):
                raise OutputRefusedError(
                    f"{where}: contains the input {opt} {given}; write elsewhere"
                )
            if _inside(real, real_in) and real_in.is_dir():
                relative = real.relative_to(real_in).as_posix()
                if _protected_in(real_in, relative):
                    raise OutputRefusedError(
                        f"{where}: would replace part of the input {opt} {given}; write elsewhere"
                    )
        if out.directory:
            _check_directory_target(out.path, force, out.option)
        else:
            _check_file_target(out.path, force, out.option)
        _check_parent(out.path, out.option)


def require_input(option: str, path: str | os.PathLike, kind: str = "file") -> Path:
    """Check an input before any work and return it as a Path.

    Parameters
    ----------
    option : str
        The option that named it, for the message.
    path : path-like
    kind : {"file", "readable", "directory"}
        ``file``: a regular file (a dataset: ``/dev/null`` or a directory is refused);
        ``readable``: anything but a directory (``/dev/stdin`` is fine); ``directory``.

    Raises
    ------
    InputError
    """
    path = Path(path)
    where = f"{option} {path}"
    if not path.exists():
        raise InputError(f"{where}: no such {'directory' if kind == 'directory' else 'file'}")
    if kind == "directory":
        if not path.is_dir():
            raise InputError(f"{where}: is not a directory")
        return path
    if path.is_dir():
        raise InputError(f"{where}: is a directory; expected a file")
    if kind == "file" and not path.is_file():
        raise InputError(f"{where}: is not a regular file")
    if not os.access(path, os.R_OK):
        raise InputError(f"{where}: cannot read it (permission denied)")
    return path


# -- writing ----------------------------------------------------------------------------------


def _within(path: str, tmp: Path) -> bool:
    return path == str(tmp) or path.startswith(str(tmp) + os.sep)


def _write_error(target: Path, reason: str, code: int | None) -> OutputWriteError:
    error = OutputWriteError(f"{target}: cannot write it: {reason}")
    error.errno, error.path, error.reason = code, target, reason
    return error


def _write_failure(
    exc: BaseException, pairs: Sequence[tuple[Path, Path]]
) -> OutputWriteError | None:
    """A one-line error naming the target for a failed write (an OSError, a SafetensorError),
    or None for an exception that is not about writing.  ``pairs`` are (temporary, target); the
    target named is the one whose temporary failed, else the first."""
    if isinstance(exc, OutputWriteError):
        # Raised by a nested write into one of our temporaries: name our target instead.
        inner = str(getattr(exc, "path", ""))
        for tmp, target in pairs:
            if _within(inner, tmp):
                return _write_error(target, exc.reason, exc.errno)
        return None
    if isinstance(exc, OutputExistsError | OutputRefusedError):
        return None
    filename = str(getattr(exc, "filename", None) or "")
    target = next((t for tmp, t in pairs if filename and _within(filename, tmp)), pairs[0][1])
    if isinstance(exc, OSError):
        reason = exc.strerror or str(exc)
        ours = ".dkmp-" in filename or any(_within(filename, t) for t, _ in pairs)
        if filename and not ours:
            reason += f" ({filename})"  # about another file than the temporaries
        return _write_error(target, reason, exc.errno)
    if type(exc).__name__ == "SafetensorError":  # not an OSError; its text holds the cause
        text = str(exc)
        if "StorageFull" in text or "No space left" in text:
            return _write_error(target, os.strerror(errno.ENOSPC), errno.ENOSPC)
        return _write_error(target, " ".join(text.split())[:200], None)
    return None


@contextlib.contextmanager
def _named_write_errors(pairs: Sequence[tuple[Path, Path]]) -> Iterator[None]:
    """Turn a failed write inside the block into an :class:`OutputWriteError` naming its
    target."""
    try:
        yield
    except Exception as exc:
        failure = _write_failure(exc, pairs)
        if failure is None:
            raise
        raise failure from exc


def _new_temporary(target: Path, directory: bool) -> Path:
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(target.parent)
    while True:
        tmp = _temporary_name(target)
        try:
            if directory:
                os.mkdir(tmp)  # mode 0o777 less the umask, as a plain mkdir
            else:
                os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return _register(tmp)


def _side_manifest(directory: Path, names: Sequence[str]) -> tuple[Path, str] | None:
    """(path, content) of the side manifest for ``names`` written into a dkmp directory, or
    None if ``directory`` is not one or already lists them."""
    main = _read_manifest(directory / MANIFEST)
    # A temporary inside a dkmp directory (a nested atomic write) is published by its own
    # writer and is never an entry of its own.
    names = [n for n in names if _TEMP.match(n) is None and (main is None or n not in main)]
    if main is None or not names:
        return None
    manifest = {"format": MANIFEST_FORMAT, "format_version": 1, "entries": sorted(names)}
    return directory / f".dkmp-manifest.{names[0]}.json", json.dumps(manifest) + "\n"


def _publish_files(pairs: list[tuple[Path, Path]], force: bool) -> None:
    """Rename each temporary onto its target; if one fails, undo the ones already done."""
    done: list[tuple[Path, Path | None, bool]] = []  # (target, backup, target existed)
    backups: list[Path] = []
    try:
        for tmp, target in pairs:
            existed, backup = os.path.lexists(target), None
            if not force:
                try:
                    os.link(tmp, target)  # fails if the target appeared meanwhile
                except FileExistsError:
                    raise OutputExistsError(
                        f"{target} already exists; pass force=True to overwrite it", path=target
                    ) from None
                except OSError:  # no hard links on this file system
                    check_writable(target, force)
                    os.replace(tmp, target)
                else:
                    os.unlink(tmp)
            else:
                if existed and len(pairs) > 1:
                    # Keep the old version until all are in place, to undo a later failure.
                    backup = _register(_temporary_name(target, "old"))
                    backups.append(backup)
                    try:
                        os.link(target, backup)
                    except OSError:
                        backup = None
                os.replace(tmp, target)
            done.append((target, backup, existed))
    except BaseException:
        for target, backup, existed in reversed(done):
            with contextlib.suppress(OSError):
                if backup is not None:
                    os.replace(backup, target)
                elif not existed:
                    os.unlink(target)
        raise
    finally:
        for backup in backups:
            _unregister(backup)
            _remove(backup)


@contextlib.contextmanager
def atomic_files(paths: Sequence[str | os.PathLike], force: bool = False) -> Iterator[list[Path]]:
    """Yield one temporary path beside each of ``paths``; publish them all together on success.

    On an exception every temporary is removed and no target changes.  Files written into a
    directory that dkmp wrote are listed in a side manifest there, so that replacing that
    directory later (with ``force``) knows them as dkmp's.  Between the renames of two files
    there is no work, only the rename itself: a kill at that instant is the one way to publish
    part of a group.

    Raises
    ------
    OutputExistsError
        A target exists and ``force`` is false.
    OutputRefusedError
        A target is a directory.
    OutputWriteError
        Writing failed (disk full, permissions); the message names the target.
    """
    targets = [Path(p) for p in paths]
    for target in targets:
        _check_file_target(target, force)
    pairs: list[tuple[Path, Path]] = []
    try:
        with _named_write_errors([(t, t) for t in targets]):
            for target in targets:
                pairs.append((_new_temporary(target, directory=False), target))
        with _named_write_errors(pairs):
            yield [tmp for tmp, _ in pairs]
            by_directory: dict[Path, list[str]] = {}
            for target in targets:
                by_directory.setdefault(target.parent, []).append(target.name)
            for directory, names in by_directory.items():
                side = _side_manifest(directory, names)
                if side is not None:
                    tmp = _new_temporary(side[0], directory=False)
                    pairs.append((tmp, side[0]))
                    _write_bytes(tmp, side[1].encode("utf-8"))
            for tmp, _ in pairs:
                _default_modes(tmp)
            _publish_files(pairs, force)
    finally:
        for tmp, _ in pairs:
            _unregister(tmp)
            _remove(tmp)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """Yield a temporary file path beside ``path``; rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left as it was; a failed
    write (disk full) is an :class:`OutputWriteError` naming ``path``.
    """
    with atomic_files([path], force=force) as (tmp,):
        yield tmp


@functools.cache
def _renameat2() -> Any:
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` in one step (Linux ``renameat2(RENAME_EXCHANGE)``); False where the
    system or file system cannot."""
    fn = _renameat2()
    if fn is None:
        return False
    at_cwd, rename_exchange = -100, 2
    if fn(at_cwd, os.fsencode(a), at_cwd, os.fsencode(b), rename_exchange) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(b))


def _publish_directory(tmp: Path, path: Path, force: bool) -> None:
    if not os.path.lexists(path):
        os.rename(tmp, path)  # fails if a non-empty directory appeared meanwhile
        return
    _check_directory_target(path, force)  # again: the run may have taken hours
    if _exchange(tmp, path):
        _remove(tmp)  # now the previous directory
        return
    old = _register(_temporary_name(path, "old"))
    try:
        os.rename(path, old)
        try:
            os.rename(tmp, path)
        except OSError:
            os.rename(old, path)  # put the original back before reporting the failure
            raise
        _remove(old)
    finally:
        _unregister(old)


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """Yield a temporary directory beside ``path``; move it onto ``path`` on success, with a
    manifest listing everything in it.

    An existing ``path`` is replaced (with ``force``) only after the new directory is complete,
    and only if dkmp wrote everything in it; both are checked on entry and again before
    replacing.

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``force`` is false.
    OutputRefusedError
        ``path`` is a file, a symbolic link, or holds files dkmp did not write.
    OutputWriteError
        Writing failed (disk full, permissions); the message names ``path``.
    """
    path = Path(path)
    _check_directory_target(path, force)
    tmp = None
    try:
        with _named_write_errors([(path, path)]):
            tmp = _new_temporary(path, directory=True)
        with _named_write_errors([(tmp, path)]):
            yield tmp
            _write_manifest(tmp)
            _default_modes(tmp)
            _publish_directory(tmp, path, force)
    finally:
        if tmp is not None:
            _unregister(tmp)
            if os.path.lexists(tmp):
                _remove(tmp)


def write_json(path: str | os.PathLike, obj: Any, force: bool = False) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n", force=force)


def write_text(path: str | os.PathLike, text: str, force: bool = False) -> None:
    """Write ``text`` (UTF-8) atomically."""
    with atomic_path(path, force=force) as tmp:
        _write_bytes(tmp, text.encode("utf-8"))


def _write_bytes(path: Path, data: bytes) -> None:
    """The one place small outputs are written (tests inject a full disk here)."""
    with open(path, "wb") as f:
        f.write(data)
