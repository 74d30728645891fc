"""Files the user owns are never lost: outputs checked up front, written atomically, inputs never outputs.

- `check_output_location(path)`: before any work, the output must not be a directory, must not
  sit under a file, and its nearest existing folder must be writable.
- `refuse_overwriting_inputs(inputs, outputs)`: an output that is an input (the same path, or
  the same file through a symlink or hardlink: same st_dev and st_ino) is refused.
- `atomic_outputs(paths)`: every output is written to a temporary file beside its target,
  flushed and fsynced, and all are renamed into place only when every one is complete. On any
  failure (a full disk, a file-size limit, an exception while writing) the earlier files are
  untouched and the temporary files are removed.
- `open_npz(path, what)`: an .npz input opened without pickles, with a message that says what
  the file really is when it is not an .npz archive.
"""
from __future__ import annotations

import errno
import os
import pickle
import tempfile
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


def _write_failure(path: str, exc: OSError) -> OutputError:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        why = "the disk is full"
    elif exc.errno == errno.EFBIG:
        why = "the file would exceed the allowed file size"
    else:
        why = exc.strerror or str(exc)
    return OutputError(f"could not write {path}: {why}; free some space or choose another --out "
                       "(any earlier file there is untouched)")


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


@contextmanager
def atomic_outputs(paths: Sequence[str | Path]) -> Iterator[list]:
    """Yield one open binary temp file per path; rename them all into place when the block ends.

    An exception in the block (or while flushing) removes every temp file and leaves the targets
    as they were; OSErrors become an OutputError saying what happened.
    """
    paths = [Path(p) for p in paths]
    files, done = [], False
    try:
        try:
            for path in paths:
                path.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
                files.append((path, Path(tmp), os.fdopen(fd, "wb")))
            yield [f for _, _, f in files]
            for path, _tmp, handle in files:
                handle.flush()
                os.fsync(handle.fileno())
                handle.close()
            for path, tmp, _ in files:
                os.replace(tmp, path)
            for folder in {p.parent for p in paths}:
                _fsync_dir(folder)
            done = True
        except OSError as exc:
            named = str(paths[0]) + (f" (and {len(paths) - 1} more)" if len(paths) > 1 else "")
            raise _write_failure(named, exc) from None
    finally:
        if not done:
            for _path, tmp, handle in files:
                try:
                    handle.close()
                except OSError:
                    pass
                try:
                    tmp.unlink()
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


def open_npz(path: str | Path, what: str):
    """np.load of an .npz input (no pickles), or an InputError naming what the file really is."""
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise InputError(f"{what} file {path} {_looks_like(path)}; write it with numpy.savez "
                         "(positions, fps, skeleton)")
    try:
        return np.load(path, allow_pickle=False)
    except Exception as exc:  # a zip whose members are not .npy arrays
        raise InputError(f"{what} file {path} is not a readable .npz clip: {type(exc).__name__}: {exc}") from None


class WeightsFileError(Exception):
    """A torch file could not be loaded weights-only; `kind` is 'not_zip', 'pickled' or 'unreadable'."""

    def __init__(self, kind: str, detail: str = ""):
        self.kind, self.detail = kind, detail
        super().__init__(f"{kind}: {detail}" if detail else kind)


def load_weights_only(path: Path) -> object:
    """`torch.load(weights_only=True)` of a torch zip file on the CPU; WeightsFileError otherwise, so
    every caller refuses pickled code the same way and words the message for its own file."""
    import torch

    if not zipfile.is_zipfile(path):
        raise WeightsFileError("not_zip")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise WeightsFileError("pickled", str(exc).splitlines()[0]) from None
    except Exception as exc:  # zip errors, truncation, not a torch file
        raise WeightsFileError("unreadable", f"{type(exc).__name__}: {exc}") from None
