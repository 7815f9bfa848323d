"""Native libraries in a Python process: their libraries and their output.

- SAPIEN loads its own OpenImageDenoise 2.0 when imported; Blender's bpy needs the 2.3
  library of the same soname. Whichever loads first wins, and bpy then fails to import
  ("undefined symbol: oidnIsCUDADeviceSupported"). Loading bpy's copy first, before SAPIEN
  is imported, lets both work in the same process (``prefer_blender_oidn``).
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

_done = False


def prefer_blender_oidn() -> None:
    global _done
    if _done or "sapien" in sys.modules or not sys.platform.startswith("linux"):
        _done = True
        return
    _done = True
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        return
    lib = os.path.join(os.path.dirname(spec.origin), "lib")
    for name in sorted(os.listdir(lib)) if os.path.isdir(lib) else []:
        if name.startswith("libOpenImageDenoise_core.so."):
            ctypes.CDLL(os.path.join(lib, name), mode=ctypes.RTLD_GLOBAL)
    main = os.path.join(lib, "libOpenImageDenoise.so.2")
    if os.path.exists(main):
        ctypes.CDLL(main, mode=ctypes.RTLD_GLOBAL)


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
