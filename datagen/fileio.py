"""Files, written so that no reader ever sees half of one: JSON, PNG, EXR, folders.

Every writer writes to a temporary name beside its target and renames it into place
(``os.replace`` is atomic on one filesystem), so a killed process leaves either the old
file, the new one, or a stray temporary that ``.tmp`` in its name marks for clean-up.
"""
from __future__ import annotations

import fcntl
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

TMP_MARK = ".tmp"


def tmp_name(path: Path) -> Path:
    """The temporary beside ``path`` this process writes to (hidden, pid-unique)."""
    return path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}")


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write ``path``'s content to; renamed onto ``path`` on success."""
    path = Path(path)
    tmp = tmp_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode())


@contextmanager
def atomic_dir(final: str | Path, tmp: str | Path | None = None) -> Iterator[Path]:
    """A fresh temporary folder to fill; renamed to ``final`` when the block ends.

    If ``final`` appeared meanwhile (another process finished the same work first), the
    temporary is removed and ``final`` is kept. On an error the temporary is removed."""
    final = Path(final)
    tmp = Path(tmp) if tmp is not None else final.with_name(final.name + f"{TMP_MARK}{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.exists():
        shutil.rmtree(tmp, ignore_errors=True)
        return
    final.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.replace(tmp, final)
    except OSError:  # lost a race to a process that renamed its copy in first
        shutil.rmtree(tmp, ignore_errors=True)


TMP_PREFIX = "datagen-"


def private_tmpdir(kind: str, root: str | Path | None = None) -> Path:
    """A fresh folder in the system temp (or ``root``) named for this process
    (``datagen-<kind>-<pid>-*``), so a later run can tell a dead process's leftovers."""
    return Path(tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{kind}-{os.getpid()}-", dir=root))


@contextmanager
def private_tmp(kind: str) -> Iterator[Path]:
    """``private_tmpdir``, removed when the block ends."""
    d = private_tmpdir(kind)
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _alive(pid: int) -> bool:
    """A process that runs: a zombie (exited, not yet reaped by its parent) is gone."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True  # no procfs: the signal's answer stands
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def clean_dead_tmp(root: str | Path | None = None, stop=None) -> int:
    """Remove the ``private_tmpdir`` folders of processes that are gone (killed workers).
    ``stop(folder)``, where given, first ends processes that still hold files in such a folder
    (a killed driver's Ray cluster, stopping.end_holders)."""
    n = 0
    for d in Path(root or tempfile.gettempdir()).glob(f"{TMP_PREFIX}*-*-*"):
        pid = d.name[len(TMP_PREFIX):].split("-")[1]
        if d.is_dir() and pid.isdigit() and not _alive(int(pid)):
            if stop is not None:
                stop(d)
            shutil.rmtree(d, ignore_errors=True)
            n += 1
    return n


def file_sha256(path: str | Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def tree_checksums(folder: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """sha256 of every file under ``folder`` (by relative path), ``skip`` names left out."""
    return {p.relative_to(folder).as_posix(): file_sha256(p) for p in sorted(Path(folder).rglob("*"))
            if p.is_file() and p.name not in skip}


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o)}")


def write_json(path: str | Path, data, indent: int | None = 1) -> None:
    write_text(path, json.dumps(data, indent=indent, default=_default))


class FileError(ValueError):
    """A file that cannot be used; ``reason`` says why, without the path."""

    def __init__(self, path: Path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = path, reason


class JsonFileError(FileError):
    """A JSON file that cannot be used: not UTF-8, not JSON, not the shape it must have."""


def read_json(path: str | Path):
    """A JSON file's content, or JsonFileError in one line: not UTF-8, or not valid JSON (where)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except UnicodeDecodeError:
        raise JsonFileError(path, "not UTF-8 text") from None
    except json.JSONDecodeError as e:
        raise JsonFileError(path, f"not valid JSON (line {e.lineno} column {e.colno}: {e.msg})") from None


def read_problem(e: Exception) -> str:
    """What is wrong with a file, from the error met reading it: one line, without the path."""
    if isinstance(e, FileError):
        return e.reason
    if isinstance(e, KeyError):
        return f"field {e.args[0]!r} is missing"
    if isinstance(e, OSError) and e.strerror:
        return f"cannot be read ({e.strerror})"
    return f"cannot be read ({e.__class__.__name__}: {e})"


def read_json_object(path: str | Path) -> dict:
    """``read_json`` of a file that must hold an object (JsonFileError if it does not)."""
    d = read_json(path)
    if not isinstance(d, dict):
        raise JsonFileError(Path(path), f"expected a JSON object, found {type(d).__name__}")
    return d


def write_png(path: str | Path, array: np.ndarray) -> None:
    """uint8 (grey or RGB) or uint16 (grey) PNG."""
    from PIL import Image

    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(array)).save(tmp, format="PNG")


def read_png(path: str | Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        im.load()
        if im.mode in ("I;16", "I;16B", "I;16L"):
            return np.array(im, dtype=np.uint16)
        if im.mode == "I":
            return np.array(im).astype(np.uint16)
        return np.array(im)


def write_exr(path: str | Path, channels: dict[str, np.ndarray], dtype=np.float32) -> None:
    """A scanline, ZIP-compressed OpenEXR file of named channels (``RGB`` for colour), float32 or
    (``dtype`` float16) half."""
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    data = {k: np.ascontiguousarray(v, dtype=dtype) for k, v in channels.items()}
    with atomic_path(path) as tmp, OpenEXR.File(header, data) as f:
        f.write(str(tmp))


def read_exr(path: str | Path) -> dict[str, np.ndarray]:
    """Every channel of every part, by name (multilayer files: ``Layer.Pass.Channel``)."""
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        return {name: np.asarray(c.pixels) for part in f.parts for name, c in part.channels.items()}


# The one channel name OpenCV 4.x, imageio's FreeImage and OpenEXR all read as the same
# float32 image; a channel named Z reads as zeros in the first two, with no error.
DEPTH_CHANNEL = "Y"


def write_depth_exr(path: str | Path, depth: np.ndarray) -> None:
    write_exr(path, {DEPTH_CHANNEL: depth})


def read_depth_exr(path: str | Path) -> np.ndarray:
    ch = read_exr(path)
    name = next((c for c in (DEPTH_CHANNEL, "Z") if c in ch), None)  # datasets of format 1 wrote Z
    if name is None:
        raise ValueError(f"{path}: no depth channel '{DEPTH_CHANNEL}' (has {sorted(ch)})")
    return np.asarray(ch[name], dtype=np.float32)


MAP_CHANNELS = ("X", "Y", "Z")  # a map's three components (normal.exr, npcs.exr, naocs.exr)


def write_map_exr(path: str | Path, xyz: np.ndarray, dtype=np.float32) -> None:
    """An HxWx3 map as three channels named X, Y, Z, float32 or (``dtype`` float16) half."""
    write_exr(path, {c: xyz[..., k] for k, c in enumerate(MAP_CHANNELS)}, dtype)


def read_map_exr(path: str | Path) -> np.ndarray:
    ch = read_exr(path)
    missing = [c for c in MAP_CHANNELS if c not in ch]
    if missing:
        raise ValueError(f"{path}: no channels {missing} (has {sorted(ch)})")
    return np.stack([np.asarray(ch[c], np.float32) for c in MAP_CHANNELS], -1)


def read_exr_rgb(path: str | Path) -> np.ndarray:
    ch = read_exr(path)
    for key in ("RGB", "RGBA"):
        if key in ch:
            return np.asarray(ch[key], np.float32)[..., :3]
    return np.stack([np.asarray(ch[c], np.float32) for c in ("R", "G", "B")], -1)


def names_file(path: Path, fd: int) -> bool:
    """Whether ``path`` still names the file open as ``fd`` (not removed, nor replaced by another)."""
    try:
        return os.path.samestat(os.stat(path), os.fstat(fd))
    except FileNotFoundError:
        return False


class OutputLocked(RuntimeError):
    """Another run is writing the output folder."""


class OutputLock:
    """An exclusive lock on an output folder (``flock``: released by the kernel when the
    holder dies, so a killed run never leaves a stale lock; the file is removed on release).

    One per writer of a folder: ``datagen generate`` and ``merge`` (``.datagen.lock``),
    ``refmodel``'s trainers and ``scripts/fitness.py`` (their own names, ``owner`` in the message)."""

    def __init__(self, out: Path, owner: str = "datagen run", name: str = ".datagen.lock", option: str = "--out"):
        self.path, self.owner, self.option = Path(out) / name, owner, option
        self.fd = None

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 64).decode().strip() or "?"
                os.close(fd)
                raise OutputLocked(f"{self.path.parent} is being written by another {self.owner} (pid {holder}); "
                                   f"wait for it to end or choose another {self.option}") from None
            if names_file(self.path, fd):
                break
            os.close(fd)  # the file a holder removed as it let go, after this opened it: lock the path's file
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self.fd = fd
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            self.path.unlink(missing_ok=True)
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None
