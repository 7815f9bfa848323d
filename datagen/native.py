"""Native libraries in a Python process: their libraries and their output.

- SAPIEN loads its own OpenImageDenoise 2.0 when imported, pymeshlab its own Embree 4;
  Blender's bpy needs newer libraries of the same sonames. Whichever loads first wins, and
  bpy then fails to import ("undefined symbol: oidnIsCUDADeviceSupported",
  "rtcGetSceneTraversable"). Loading bpy's copies first, before SAPIEN or pymeshlab is
  imported, lets all of them work in one process (``prefer_blender_libraries``; both
  libraries keep their ABI within the major version).
- C libraries (Blender) print to file descriptors 1 and 2, past ``sys.stdout``:
  ``native_output`` sends them to a log file.
"""
from __future__ import annotations

import ctypes
import importlib.util
import os
import sys
from contextlib import contextmanager
from pathlib import Path

_loaded: set[str] = set()
# the module that brings an older copy -> bpy's libraries it would shadow, in load order
_SHARED = {"sapien": ["libOpenImageDenoise_core.so.*", "libOpenImageDenoise.so.2"], "pymeshlab": ["libembree4.so.4"]}


def blender_lib_dir() -> Path | None:
    """The bpy wheel's folder of native libraries (None where bpy is not installed)."""
    spec = importlib.util.find_spec("bpy")
    return Path(spec.origin).parent / "lib" if spec and spec.origin else None


def prefer_blender_libraries() -> None:
    """Load bpy's OpenImageDenoise and Embree globally, unless the module with the older copy
    is already imported (then it is too late, and bpy is not needed in that process)."""
    if not sys.platform.startswith("linux") or len(_loaded) == len(_SHARED):
        return
    lib = blender_lib_dir()
    for rival, patterns in _SHARED.items():
        if rival in _loaded:
            continue
        _loaded.add(rival)
        if rival in sys.modules or lib is None:
            continue
        for pattern in patterns:
            for path in sorted(lib.glob(pattern)):
                ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


def drop_inherited_blender_paths() -> None:
    """Remove Blender's script folders from sys.path in a spawned child.

    Importing bpy puts ``bpy/<version>/scripts/modules`` on sys.path; a spawned child
    inherits the list, finds Blender's pure-Python ``bpy`` package there first and fails
    with "No module named '_bpy'". The real module lives one level up.
    """
    marker = os.sep + "bpy" + os.sep
    sys.path[:] = [p for p in sys.path if marker not in p]


@contextmanager
def native_output(path: Path | None):
    """Send everything written to file descriptors 1 and 2 (C libraries: Blender) to ``path``."""
    if path is None:
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with open(path, "ab") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
