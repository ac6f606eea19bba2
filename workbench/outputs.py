"""Writing command outputs whole or not at all.

* :func:`atomic_path`: the one way the workbench replaces a single file: a temporary name in the target's
  folder for the caller to write, flushed to disk (``fsync``) and renamed over the target; the new file
  gets the mode a plain ``open()`` would give it (``0o666`` less the umask), or the mode of the file it
  replaces. :func:`write_atomic` writes bytes that way with no checks (the server's frequent writes);
  :func:`atomic_write_bytes` / :func:`atomic_write_text` validate the path first and report a failure
  as :class:`~workbench.errors.InputError` (command outputs).
* :func:`check_output_file`: validates a single-file output path before any work is done.
* :func:`output_folder`: a folder of several files (``segment --out``, ``phantom subject --out``, ...).
  The destination is validated when the object is made (before the command's work), the files are
  written into a temporary sibling folder ``.OUT.tmp-PID-XXXX`` and, once every expected file is there,
  the folder is swapped into place.

The swap: when ``OUT`` already exists it is exchanged with the new folder in one atomic
``renameat2(RENAME_EXCHANGE)`` call (Linux), so ``OUT`` always names either the whole previous result or
the whole new one; the previous result then sits in the temporary folder until it is removed. Where the
exchange is not available (other systems, some file systems) the previous result is first renamed to
the hidden sibling ``.OUT.old-PID`` and the new folder renamed to ``OUT``; if the process dies between
the two renames, the next run that writes ``OUT`` moves ``.OUT.old-PID`` back before it starts.

A folder counts as a previous result of a command when it holds the manifest ``.workbench-outputs.json``
(written last, listing the files and the command) and nothing but the files it lists. Anything else in an
existing ``OUT`` is a user's file: the folder is refused unless ``force`` is given. Temporary and
``.old`` folders left by killed runs (whose process is gone) are removed, or restored, on the next run.

Test hook: with the environment variable ``WORKBENCH_TEST_KILL_AT=N`` the process ends with
``os._exit(KILL_EXIT_CODE)`` right after its N-th durable step (each file completed, the manifest, each
rename of the swap, the removal of the old result). ``WORKBENCH_TEST_KILL_LOG=PATH`` appends one line
per step to PATH (so a test can count the steps of a complete run). ``WORKBENCH_TEST_NO_EXCHANGE=1``
forces the rename-to-``.old`` path.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Collection, Iterable, Iterator
from pathlib import Path
from types import TracebackType

from workbench.errors import InputError, WorkbenchError
from workbench.types import StrPath

__all__ = ["KILL_EXIT_CODE", "MANIFEST", "OutputFolder", "atomic_path", "atomic_write_bytes", "atomic_write_text",
           "check_output_file", "kill_point", "output_folder", "write_atomic"]

#: Name of the manifest a command writes last into its output folder.
MANIFEST = ".workbench-outputs.json"
MANIFEST_FORMAT = "workbench.outputs"
#: Exit status of a process ended by the ``WORKBENCH_TEST_KILL_AT`` hook (as if killed by SIGKILL).
KILL_EXIT_CODE = 137

_KILL_ENV = "WORKBENCH_TEST_KILL_AT"
_KILL_LOG_ENV = "WORKBENCH_TEST_KILL_LOG"
_NO_EXCHANGE_ENV = "WORKBENCH_TEST_NO_EXCHANGE"
_steps = 0


def kill_point(what: str) -> None:
    """Marks one durable step (``what`` names it); the test hook may end the process right here."""
    global _steps
    log = os.environ.get(_KILL_LOG_ENV)
    at = os.environ.get(_KILL_ENV)
    if not log and not at:
        return
    _steps += 1
    if log:
        with open(log, "a", encoding="utf-8") as fh:
            fh.write(f"{_steps} {what}\n")
    if at and at.strip().isdigit() and _steps == int(at):
        os._exit(KILL_EXIT_CODE)


def _file_mode(existing: Path | None) -> int:
    if existing is not None:
        with contextlib.suppress(OSError):
            return existing.stat().st_mode & 0o7777
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _problem(exc: OSError) -> str:
    return exc.strerror or str(exc)


def probe_writable(folder: Path, what: str, source: Path) -> None:
    """Raises :class:`InputError` unless a file can really be created in ``folder`` (a trial file is
    made and removed: permission bits alone say nothing for root or on read-only file systems)."""
    try:
        fd, trial = tempfile.mkstemp(prefix=".workbench-write-test-", dir=folder)
    except OSError as exc:
        raise InputError(f"cannot write {what}: {folder} is not writable ({_problem(exc)})", source) from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(trial)


def check_output_file(path: StrPath, what: str = "output") -> Path:
    """Validates ``path`` as a file to write (before the work starts); returns it as an absolute path.

    Raises :class:`InputError` when it names a folder, its folder does not exist or is not a folder, or
    the folder (or an existing file there) is not writable.
    """
    p = Path(path).expanduser().absolute()
    if p.is_dir():
        raise InputError(f"the {what} names a folder; give a file name", p)
    parent = p.parent
    if not parent.exists():
        raise InputError(f"the folder of the {what} does not exist", parent)
    if not parent.is_dir():
        raise InputError(f"the folder of the {what} is not a folder", parent)
    probe_writable(parent, f"the {what}", p)
    return p


@contextlib.contextmanager
def atomic_path(path: StrPath) -> Iterator[Path]:
    """Yields a temporary path in the folder of ``path`` for the block to write the file at; when the
    block completes, that file is flushed to disk, given the mode a plain ``open()`` would give it (or
    the mode of the file it replaces), renamed over ``path``, and the folder flushed.

    The temporary name ends with the suffix of ``path`` (both suffixes of a ``.gz`` name), so writers
    that choose the format by suffix, or add one (``numpy.savez``), write the right file. If the block
    raises, the temporary file is removed and ``path`` is left as it was. Nothing is checked beforehand
    and an :class:`OSError` reaches the caller as it is (see :func:`atomic_write_bytes` for the checked
    form); the folder must exist.
    """
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    suffix = "".join(p.suffixes[-2:]) if p.name.lower().endswith(".gz") else p.suffix
    mode = _file_mode(p if p.exists() else None)
    fd, name = tempfile.mkstemp(prefix=f".{p.name}.", suffix=f".tmp{suffix}", dir=folder)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.chmod(tmp, mode)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(folder)


def write_atomic(path: StrPath, data: bytes) -> Path:
    """Writes ``data`` to ``path`` whole or not at all (:func:`atomic_path`), creating its folder.

    No writability probe and no error translation: for callers that write often to a folder they
    manage themselves (the server's session files and autosave logs); an :class:`OSError` propagates.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p) as tmp:
        tmp.write_bytes(data)
    return p


def atomic_write_bytes(path: StrPath, data: bytes) -> Path:
    """Writes ``data`` to ``path`` atomically (temporary file in the same folder, fsync, rename).

    Validates the path first (:func:`check_output_file`). Raises :class:`InputError` naming the path
    when it cannot be written; an existing file is then left as it was and no temporary file remains.
    """
    p = check_output_file(path)
    try:
        with atomic_path(p) as tmp:
            tmp.write_bytes(data)
    except OSError as exc:
        raise InputError(f"cannot write ({_problem(exc)})", p) from None
    kill_point(f"file {p.name}")
    return p


def atomic_write_text(path: StrPath, text: str, encoding: str = "utf-8") -> Path:
    """:func:`atomic_write_bytes` of ``text`` encoded with ``encoding``."""
    return atomic_write_bytes(path, text.encode(encoding))


# --- output folders ----------------------------------------------------------------------------------
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swaps the names ``a`` and ``b`` (Linux renameat2); False when not supported here."""
    if os.environ.get(_NO_EXCHANGE_ENV):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def read_manifest(folder: Path) -> dict | None:
    """The manifest of a previous run in ``folder`` (a dict with ``command`` and ``files``), else None."""
    try:
        doc = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if (not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT
            or not isinstance(doc.get("files"), list) or not all(isinstance(f, str) for f in doc["files"])):
        return None
    return doc


def clean_stale(out: Path) -> list[Path]:
    """Removes temporary folders of earlier runs writing ``out`` whose process has ended, and moves a
    previous result left as ``.OUT.old-PID`` back to ``out`` when ``out`` is missing. Returns the paths
    removed or restored."""
    parent = out.parent
    done: list[Path] = []
    if not parent.is_dir():
        return done
    pat = re.compile(rf"^\.{re.escape(out.name)}\.(tmp|old)-(?:(\d+)-)?.*$")
    try:
        siblings = sorted(parent.iterdir())
    except OSError:
        return done
    for p in siblings:
        m = pat.match(p.name)
        if m is None or not p.is_dir() or p.is_symlink():
            continue
        pid = m.group(2)
        if pid is not None and _pid_alive(int(pid)):
            continue
        if m.group(1) == "old" and not out.exists() and read_manifest(p) is not None:
            with contextlib.suppress(OSError):
                os.replace(p, out)
                done.append(out)
                continue
        shutil.rmtree(p, ignore_errors=True)
        done.append(p)
    return done


class OutputFolder:
    """An output folder written whole or not at all; see the module docstring and :func:`output_folder`.

    Use ``with folder as f:`` and inside it ``f.file(name)`` for each path to write, then
    ``f.written(name)`` once that file is complete. ``f.path`` is the temporary folder.
    """

    def __init__(self, out: StrPath, names: Iterable[str], force: bool = False, *, command: str = "",
                 previous: Callable[[Path], Collection[str] | None] | None = None) -> None:
        self.out = Path(out).expanduser().absolute()
        if self.out.is_symlink() and self.out.is_dir():
            self.out = self.out.resolve()  # replace the folder the link points to, and keep the link
        self.names = [str(n) for n in names]
        if not self.names or any(not n or "/" in n or n.startswith(".") for n in self.names):
            raise ValueError(f"output names must be plain file or folder names, got {self.names!r}")
        self.force = force
        self.command = command
        self._previous = previous
        self.path: Path | None = None
        self.validate()

    # validation, before any work
    def validate(self) -> None:
        """Raises :class:`InputError` when ``out`` cannot receive this command's outputs."""
        out = self.out
        if out.is_symlink() and not out.exists():
            raise InputError("the output is a broken symbolic link", out)
        if out.exists() and not out.is_dir():
            raise InputError("the output exists and is not a folder", out)
        base = out.parent
        while not base.exists():
            base = base.parent
        if not base.is_dir():
            raise InputError(f"{base} is not a folder", out)
        probe_writable(base, "the output folder", out)
        if out.is_dir():
            probe_writable(out, "the output folder", out)
            foreign = self._foreign_entries()
            if foreign and not self.force:
                shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
                raise InputError(f"the output folder holds files this command did not write ({shown}); "
                                 "refusing to replace it (use --force, or choose another folder)", out)

    def _foreign_entries(self) -> list[str]:
        entries = sorted(p.name for p in self.out.iterdir())
        if not entries:
            return []
        manifest = read_manifest(self.out)
        if manifest is not None:
            if self.command and manifest.get("command") not in (None, self.command):
                return [f"{MANIFEST} of `workbench {manifest.get('command')}`"]
            known = {*manifest["files"], MANIFEST}
        elif self._previous is not None and (prev := self._previous(self.out)) is not None:
            known = set(prev)
        else:
            known = set()
        return [e for e in entries if e not in known]

    # writing
    def __enter__(self) -> OutputFolder:
        self.validate()  # again: the folder may have changed while the command worked
        clean_stale(self.out)
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.tmp-{os.getpid()}-", dir=self.out.parent))
        except OSError as exc:
            raise InputError(f"cannot write next to the output folder ({_problem(exc)})", self.out) from None
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        self.path = tmp
        return self

    def expect(self, name: str) -> None:
        """Adds ``name`` to the outputs this run writes (for names known only once the work is done)."""
        if not name or "/" in name or name.startswith("."):
            raise ValueError(f"output names must be plain file or folder names, got {name!r}")
        if name not in self.names:
            self.names.append(name)

    def file(self, name: str) -> Path:
        """Path in the temporary folder of the output ``name`` (or of a file ``name/...`` inside it)."""
        if self.path is None:
            raise RuntimeError("OutputFolder.file() outside its with block")
        if name.split("/", 1)[0] not in self.names:
            raise ValueError(f"{name!r} is not one of the declared outputs {self.names}")
        return self.path / name

    def written(self, name: str) -> None:
        """Marks the output ``name`` complete."""
        kill_point(f"wrote {name}")

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        tmp = self.path
        self.path = None
        if tmp is None:
            return
        if exc_type is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            return
        try:
            self._commit(tmp)
        except BaseException as err:
            shutil.rmtree(tmp, ignore_errors=True)
            if isinstance(err, OSError):
                raise InputError(f"cannot replace the output folder ({_problem(err)})", self.out) from None
            raise

    def _commit(self, tmp: Path) -> None:
        missing = [n for n in self.names if not (tmp / n).exists()]
        if missing:
            raise WorkbenchError(f"{self.out}: outputs {', '.join(missing)} were not written; nothing replaced")
        doc = {"format": MANIFEST_FORMAT, "version": 1, "command": self.command, "files": self.names}
        atomic_write_text(tmp / MANIFEST, json.dumps(doc, indent=1) + "\n")
        _fsync_dir(tmp)
        out = self.out
        if out.exists():
            with contextlib.suppress(OSError):
                os.chmod(tmp, out.stat().st_mode & 0o7777)
            if _exchange(tmp, out):
                kill_point("exchanged")
                _fsync_dir(out.parent)
                shutil.rmtree(tmp, ignore_errors=True)  # now the previous result
                kill_point("removed previous")
                return
            old = out.parent / f".{out.name}.old-{os.getpid()}"
            if old.exists():
                shutil.rmtree(old)
            os.rename(out, old)
            kill_point("moved previous aside")
            try:
                os.rename(tmp, out)
            except BaseException:
                os.rename(old, out)
                raise
            kill_point("renamed new")
            _fsync_dir(out.parent)
            shutil.rmtree(old, ignore_errors=True)
            kill_point("removed previous")
            return
        os.rename(tmp, out)
        _fsync_dir(out.parent)
        kill_point("renamed new")


def output_folder(out: StrPath, expected_names: Iterable[str], force: bool = False, *, command: str = "",
                  previous: Callable[[Path], Collection[str] | None] | None = None) -> OutputFolder:
    """Validates ``out`` now and returns the context manager that writes it whole (see :class:`OutputFolder`).

    expected_names: the top-level files (or folders) this run writes into ``out``; each must exist when
    the ``with`` block ends, or nothing is replaced. force: replace a folder holding other files too.
    command: the command's name, recorded in the manifest (a folder another command wrote is refused).
    previous: for folders of older versions without a manifest: returns the names a previous run of this
    command wrote there (or None when the folder is not such a result).
    """
    return OutputFolder(out, expected_names, force, command=command, previous=previous)
