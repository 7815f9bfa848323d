"""The render stage, the only package that imports Blender (bpy).

Blender makes a session folder (``blender_*``) in the system temp when it is imported and at
every factory reset, and removes it only when the process exits cleanly. ``blender_tmp``
puts it inside a folder named for this process, so a killed worker's is removed like the
rest of our temp folders (``fileio.clean_dead_tmp``)."""
from __future__ import annotations

import atexit
import os
import shutil
from contextlib import contextmanager

from ..fileio import private_tmpdir

BLENDER_TMP = private_tmpdir("blender")
atexit.register(shutil.rmtree, BLENDER_TMP, True)


def blender_matrix(T):
    """A 4x4 array as Blender's Matrix (``mathutils`` comes with ``bpy``: import it first)."""
    import mathutils
    import numpy as np

    return mathutils.Matrix(np.asarray(T).tolist())


@contextmanager
def blender_tmp():
    """Blender reads ``TMPDIR`` for its session folder; point it at ``BLENDER_TMP`` meanwhile."""
    old = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(BLENDER_TMP)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = old
