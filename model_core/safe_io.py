"""Files the user owns are never lost: outputs checked up front, written atomically, inputs never outputs.

- `check_output_location(path)`: before any work, the output must not be a directory, must not
  sit under a file, and its nearest existing folder must be writable.
- `refuse_overwriting_inputs(inputs, outputs)`: an output that is an input (the same path, or
  the same file through a symlink or hardlink: same st_dev and st_ino) is refused.
- `atomic_outputs(paths)`: one transaction for all of a run's outputs. Every output is written
  to a temporary file beside its target (a unique name of the project's own pattern, see
  `TEMP_PATTERN`), flushed and fsynced; then, with SIGINT/SIGTERM/SIGHUP deferred, every old
  file is moved aside, every new one renamed in, and only then are the old ones removed. Any
  failure (a full disk, a file-size limit, an immutable file, a rename across devices, an
  exception or a signal) restores every old file and removes the new ones, so the targets are
  all replaced or none is. A journal beside the first target lets a later run roll back a swap
  that a kill -9 or a power cut cut short; later runs also remove temporary files of runs that
  are gone (only names of `TEMP_PATTERN` whose process no longer exists, owned by this user).
  New files get the mode the umask gives; a replaced file keeps its mode.
- `open_npz(path, what)`: an .npz input opened without pickles, with a message that says what
  the file really is when it is not an .npz archive.
"""
from __future__ import annotations

import errno
import json
import os
import pickle
import re
import secrets
import signal
import stat as stat_mod
import threading
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from .limits import InputError


class OutputError(InputError):
    """An output cannot be written where asked; nothing the user had was changed."""


def _nearest_existing(path: Path) -> Path:
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return probe


def check_output_location(path: str | Path, flag: str = "--out") -> None:
    """Raise OutputError unless `path` can be created or replaced as a file (folders may be made)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{flag} {path} is a directory; give a file name inside it, e.g. {path / 'reactor.bvh'}")
    parent = path.parent if str(path.parent) else Path(".")
    existing = _nearest_existing(parent.absolute())
    if not existing.is_dir():
        raise OutputError(f"{flag} {path} cannot be created: {existing} is a file, not a folder; "
                          "choose an output inside a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} {path} cannot be written: the folder {existing} is not writable; "
                          "choose another location")


def same_file(a: str | Path, b: str | Path) -> bool:
    """True when both paths name one file (same path, a symlink or a hardlink to it)."""
    try:
        sa, sb = os.stat(a), os.stat(b)
    except OSError:  # a path that does not exist yet is no existing file
        return Path(a).absolute() == Path(b).absolute()
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def refuse_overwriting_inputs(inputs: dict[str, str | Path | None], outputs: Sequence[str | Path],
                              flag: str = "--out") -> None:
    """Raise OutputError when an output would replace an input file; `inputs` maps flag -> path."""
    for out in outputs:
        for what, source in inputs.items():
            if source is not None and same_file(out, source):
                raise OutputError(f"{flag} {out} is the {what} file {source} (the same file); the input "
                                  "would be overwritten: choose another output name")


def _write_failure(path: str, exc: OSError, kept: str = "any earlier file there is untouched") -> OutputError:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        why = "the disk is full"
    elif exc.errno == errno.EFBIG:
        why = "the file would exceed the allowed file size"
    elif exc.errno == errno.EXDEV:
        why = "it cannot be renamed into place (another file system)"
    elif exc.errno in (errno.EPERM, errno.EACCES):
        why = f"it cannot be replaced ({exc.strerror or 'permission denied'})"
    else:
        why = exc.strerror or str(exc)
    fix = "free some space or choose another --out" if "full" in why or "size" in why else "choose another --out"
    return OutputError(f"could not write {path}: {why}; {fix} ({kept})")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# ---- temporary names -----------------------------------------------------------------------------
# .<target name>.<pid>-<12 hex>.remos-<part|old|journal>: new file, the old file moved aside, the
# journal of a swap. Only names of this pattern are ever removed by a later run.
TEMP_PATTERN = re.compile(r"^\..{0,100}\.(?P<tx>(?P<pid>[0-9]{1,10})-[0-9a-f]{12})\.remos-(?P<kind>part|old|journal)$")
def _rename(source, target) -> None:
    os.replace(source, target)   # looked up at each call, so a test can make any one of them fail
_committed: list[Path] = []   # outputs this process has replaced (for a true interrupt message)


def _temp_name(target: Path, token: str, kind: str) -> Path:
    return target.with_name(f".{target.name[:100]}.{os.getpid()}-{token}.remos-{kind}")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True   # someone else's process (or an unknowable one): not ours to judge
    return True


def committed_outputs() -> list[Path]:
    """The outputs this process has replaced so far (in order)."""
    return list(_committed)


def _same_inode(path: str, ident) -> bool:
    try:
        st = os.lstat(path)
    except OSError:
        return False
    return ident is not None and [st.st_dev, st.st_ino] == list(ident)


def _roll_back_journal(journal: Path) -> bool:
    """Undo a swap that was cut short: old files back in place, new files that were renamed in
    removed (only where the file at the target is still the one this swap put there). False
    (the journal and its files kept) where something could not be put back."""
    try:
        entries = json.loads(journal.read_text(encoding="utf-8"))["entries"]
    except (OSError, ValueError, KeyError, TypeError):
        return False   # unreadable: leave everything as it is
    complete = True
    for entry in entries:
        try:
            target, part, old, ident = entry["target"], entry["part"], entry.get("old"), entry.get("part_id")
            at_target_is_new = _same_inode(target, ident)
            if old and os.path.lexists(old):
                if at_target_is_new or not os.path.lexists(target):
                    os.replace(old, target)
                else:
                    complete = False   # someone put another file there since: keep both
            elif not old and at_target_is_new and not os.path.lexists(part):
                os.unlink(target)
        except (OSError, KeyError, TypeError):
            complete = False
    if complete:
        journal.unlink(missing_ok=True)
    return complete


def clean_stale_temporaries(folder: str | Path) -> list[Path]:
    """Roll back and remove what runs that are gone left in `folder` (names of TEMP_PATTERN only,
    owned by this user, whose process no longer exists); returns what was removed."""
    folder = Path(folder)
    try:
        names = sorted(os.listdir(folder))
    except OSError:
        return []
    stale: list[tuple[str, str, Path]] = []
    uid = os.getuid() if hasattr(os, "getuid") else None
    for name in names:
        match = TEMP_PATTERN.match(name)
        if match is None or _alive(int(match["pid"])):
            continue
        path = folder / name
        try:
            st = os.lstat(path)
        except OSError:
            continue
        if not stat_mod.S_ISREG(st.st_mode) or (uid is not None and st.st_uid != uid):
            continue
        stale.append((match["kind"], match["tx"], path))
    keep = set()
    for kind, tx, path in stale:   # journals first: they may put old files back
        if kind == "journal" and not _roll_back_journal(path):
            keep.add(tx)
    removed = []
    for kind, tx, path in stale:
        if kind != "journal" and tx not in keep and path.exists():
            try:
                path.unlink()
                removed.append(path)
            except OSError:
                pass
    return removed


# ---- signals -------------------------------------------------------------------------------------
_DEFERRED = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s is not None)


class Interrupted(KeyboardInterrupt):
    """SIGINT, SIGTERM or SIGHUP arrived while outputs were being written; `signum` says which."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


@contextmanager
def _signals(defer: bool) -> Iterator[list]:
    """Within the block, SIGINT/SIGTERM/SIGHUP raise Interrupted (defer=False) or are held until
    the block ends (defer=True, then raised); off the main thread nothing changes."""
    arrived: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield arrived
        return

    def handler(signum, _frame):
        if defer:
            arrived.append(signum)
        else:
            raise Interrupted(signum)

    previous = {}
    try:
        for sig in _DEFERRED:
            previous[sig] = signal.signal(sig, handler)
        yield arrived
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
    if arrived:
        raise Interrupted(arrived[0])


class _Output:
    """A temp output file: writes pass through, an OSError is remembered (torch and numpy wrap it),
    and once the transaction gave up, every call is a no-op (a writer left behind cannot fail)."""

    def __init__(self, handle):
        self._handle, self.error, self.abandoned = handle, None, False

    def write(self, data) -> int:
        """Write bytes; OSErrors are remembered and re-raised."""
        if self.abandoned:
            return len(data)
        try:
            return self._handle.write(data)
        except OSError as exc:
            self.error = self.error or exc
            raise

    def flush(self) -> None:
        """Flush (no-op once abandoned)."""
        if not self.abandoned:
            try:
                self._handle.flush()
            except OSError as exc:
                self.error = self.error or exc
                raise

    def __getattr__(self, name):
        if self.__dict__.get("abandoned"):
            return lambda *a, **k: 0
        return getattr(self._handle, name)


def _disarm_zip_writers(exc: BaseException, outs: list) -> None:
    """A zip writer (np.savez) that failed on one of `outs` stays alive in the traceback and would
    write its end record from `__del__` after the file is gone: detach it from the file."""
    tb = exc.__traceback__
    while tb is not None:
        for value in list(tb.tb_frame.f_locals.values()):
            if isinstance(value, zipfile.ZipFile) and any(value.fp is out for out in outs):
                value.fp = None
        tb = tb.tb_next


def _create(path: Path, mode_of: Path | None):
    """A new temp file at `path` (O_EXCL), mode from the umask, or `mode_of`'s mode if it exists."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
    try:
        if mode_of is not None:
            try:
                keep = stat_mod.S_IMODE(os.stat(mode_of).st_mode)
            except OSError:
                keep = None
            if keep is not None:
                os.fchmod(fd, keep)
        return os.fdopen(fd, "wb")
    except BaseException:
        os.close(fd)
        raise


def _swap(items: list[dict], journal: Path) -> None:
    """Move the old files aside, rename the new ones in (journalled); on failure undo and raise."""
    done: list[tuple[str, dict]] = []
    try:
        journal_text = json.dumps({"entries": [
            {"target": str(i["target"]), "part": str(i["part"]), "old": str(i["old"]) if i["old"] else None,
             "part_id": i["part_id"]} for i in items]})
        with open(journal, "x", encoding="utf-8") as handle:
            handle.write(journal_text)
            handle.flush()
            os.fsync(handle.fileno())
        for item in items:
            if item["old"] is not None:
                _rename(item["target"], item["old"])
                done.append(("aside", item))
        for item in items:
            _rename(item["part"], item["target"])
            done.append(("in", item))
        for folder in {i["target"].parent for i in items}:
            _fsync_dir(folder)
    except BaseException:
        problems = []
        for step, item in reversed(done):
            try:
                if step == "in":
                    _rename(item["target"], item["part"])
                else:
                    _rename(item["old"], item["target"])
            except OSError as exc:
                problems.append(f"{item['target']} is at {item['old'] if step == 'aside' else item['part']} "
                                f"({exc.strerror})")
        if problems:
            raise OutputError("could not put every earlier file back: " + "; ".join(problems)
                              + "; move it back by hand") from None
        journal.unlink(missing_ok=True)
        raise
    journal.unlink(missing_ok=True)   # the commit point: from here on the new files stand


@contextmanager
def atomic_outputs(paths: Sequence[str | Path]) -> Iterator[list]:
    """Yield one open binary temp file per path; replace all targets together when the block ends.

    An exception or a signal in the block (or while flushing or renaming) removes every temp
    file and leaves every target as it was; OSErrors become an OutputError saying what happened.
    """
    paths = [Path(p) for p in paths]
    token = secrets.token_hex(6)
    items: list[dict] = []
    named = str(paths[0]) + (f" (and {len(paths) - 1} more)" if len(paths) > 1 else "")
    kept = "every earlier file there is untouched" if len(paths) > 1 else "any earlier file there is untouched"
    done = False
    try:
        with _signals(defer=False):
            try:
                for folder in dict.fromkeys(p.parent for p in paths):
                    folder.mkdir(parents=True, exist_ok=True)
                    clean_stale_temporaries(folder)
                for path in paths:
                    exists = os.path.lexists(path)
                    part = _temp_name(path, token, "part")
                    handle = _create(part, path if exists else None)
                    st = os.fstat(handle.fileno())
                    items.append({"target": path, "part": part, "handle": handle, "out": _Output(handle),
                                  "old": _temp_name(path, token, "old") if exists else None,
                                  "part_id": [st.st_dev, st.st_ino]})
                yield [i["out"] for i in items]
                for item in items:
                    item["out"].flush()
                    os.fsync(item["handle"].fileno())
                    item["handle"].close()
            except OSError as exc:
                _disarm_zip_writers(exc, [i["out"] for i in items])
                raise _write_failure(named, exc, kept) from None
            except BaseException as exc:
                _disarm_zip_writers(exc, [i["out"] for i in items])
                recorded = next((i["out"].error for i in items if i["out"].error is not None), None)
                if recorded is not None and not isinstance(exc, KeyboardInterrupt):
                    raise _write_failure(named, recorded, kept) from None   # torch/numpy wrapped it
                raise
        with _signals(defer=True):
            try:
                _swap(items, _temp_name(paths[0], token, "journal"))
            except OSError as exc:
                raise _write_failure(named, exc, kept) from None
            done = True
            _committed.extend(paths)
            for item in items:
                if item["old"] is not None:
                    try:
                        os.unlink(item["old"])
                    except OSError:
                        pass
    finally:
        if not done:
            for item in items:
                item["out"].abandoned = True
                try:
                    item["handle"].close()
                except OSError:
                    pass
                try:
                    item["part"].unlink()
                except FileNotFoundError:
                    pass



def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write one text file (UTF-8) atomically."""
    with atomic_outputs([path]) as (handle,):
        handle.write(text.encode("utf-8"))
    return Path(path)


def _looks_like(path: Path) -> str:
    try:
        with open(path, "rb") as handle:
            head = handle.read(512)
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if not head:
        return "is empty"
    if head.startswith(b"\x93NUMPY"):
        return "is a single .npy array, not an .npz archive"
    if head.startswith(b"PK"):
        return "is a damaged zip archive"
    if b"\0" not in head:
        return "is a text file, not an .npz archive"
    return "is not an .npz archive"


def archive_bytes(path: str | Path) -> int:
    """The uncompressed size an archive's central directory declares for all its members (nothing
    decompressed); zipfile never inflates a member past its declared size."""
    with zipfile.ZipFile(path) as archive:
        return int(sum(info.file_size for info in archive.infolist()))


def npz_array_bytes(path: str | Path) -> dict[str, tuple[tuple[int, ...], int]]:
    """{member: (shape, bytes)} from each .npy header of an .npz (a few hundred bytes inflated each)."""
    out = {}
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            with archive.open(info) as member:
                version = np.lib.format.read_magic(member)
                reader = {(1, 0): np.lib.format.read_array_header_1_0,
                          (2, 0): np.lib.format.read_array_header_2_0}.get(version)
                if reader is None:
                    raise ValueError(f"member {info.filename} has .npy format version {version}")
                shape, _fortran, dtype = reader(member, max_header_size=10_000)
            out[name] = (tuple(shape), int(np.prod(shape, dtype=np.float64)) * dtype.itemsize)
    return out


def open_npz(path: str | Path, what: str, limits=None):
    """np.load of an .npz input (no pickles), or an InputError naming what the file really is; the
    sizes its headers declare are checked against `limits` (max_input_mb) before anything is inflated."""
    from .limits import DEFAULT_LIMITS, GIB

    limits = limits or DEFAULT_LIMITS
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise InputError(f"{what} file {path} {_looks_like(path)}; write it with numpy.savez "
                         "(positions, fps, skeleton)")
    cap = limits.max_input_mb * 2 ** 20
    try:
        declared = archive_bytes(path)
        arrays = npz_array_bytes(path)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{what} file {path} is not a readable .npz clip: {type(exc).__name__}: {exc}") from None
    biggest = max(declared, sum(b for _s, b in arrays.values()))
    if biggest > cap:
        shapes = ", ".join(f"{k} {list(s)}" for k, (s, _b) in arrays.items())
        raise InputError(f"{what} file {path} declares {biggest / GIB:.3g} GiB of arrays ({shapes}) "
                         f"({path.stat().st_size / 2 ** 20:.3g} MB on disk), over the {limits.max_input_mb:g} MB "
                         "input limit; cut the clip, or raise limits.max_input_mb")
    try:
        return np.load(path, allow_pickle=False)
    except Exception as exc:  # a zip whose members are not .npy arrays
        raise InputError(f"{what} file {path} is not a readable .npz clip: {type(exc).__name__}: {exc}") from None


class WeightsFileError(Exception):
    """A torch file could not be loaded weights-only; `kind` is 'not_zip', 'pickled', 'unreadable' or
    'too_large' (its declared contents are over the limit, nothing inflated)."""

    def __init__(self, kind: str, detail: str = ""):
        self.kind, self.detail = kind, detail
        super().__init__(f"{kind}: {detail}" if detail else kind)


def load_weights_only(path: Path) -> object:
    """`torch.load(weights_only=True)` of a torch zip file on the CPU; WeightsFileError otherwise, so
    every caller refuses pickled code the same way and words the message for its own file."""
    import torch

    from .limits import DEFAULT_LIMITS

    if not zipfile.is_zipfile(path):
        raise WeightsFileError("not_zip")
    try:
        declared = archive_bytes(path)
    except (OSError, zipfile.BadZipFile, ValueError) as exc:
        raise WeightsFileError("unreadable", f"{type(exc).__name__}: {exc}") from None
    cap = DEFAULT_LIMITS.max_checkpoint_mb * 2 ** 20
    if declared > min(cap, DEFAULT_LIMITS.memory_budget()):
        raise WeightsFileError("too_large", f"its archive declares {declared / 2 ** 30:.3g} GiB of contents "
                                            f"({path.stat().st_size / 2 ** 20:.3g} MB on disk), over the "
                                            f"{min(cap, DEFAULT_LIMITS.memory_budget()) / 2 ** 30:.3g} GiB allowed")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise WeightsFileError("pickled", str(exc).splitlines()[0]) from None
    except Exception as exc:  # zip errors, truncation, not a torch file
        raise WeightsFileError("unreadable", f"{type(exc).__name__}: {exc}") from None
