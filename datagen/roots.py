"""Named roots: how dataset files refer to files outside themselves without absolute paths.

A reference is ``<root>:<relative path>``, e.g. ``cache:procedural/v6-seed0-n10/proc-box-0001``
or ``partnet:11178/textured_objs/new-8.obj``. Files are written with references and read
back by resolving them against the roots of the machine at hand, so a dataset copied to
another machine (or a cache moved elsewhere) still re-renders and re-checks.

| root | what | resolved from |
|---|---|---|
| ``dataset`` | the dataset folder itself | where the file being read lies |
| ``cache`` | the asset cache (procedural models, generated HDR maps, shapes) | ``cache_dir``, ``DATAGEN_CACHE``, ``~/.cache/datagen`` |
| ``partnet`` | the model folder of a PartNet-Mobility copy or a saved manifest | ``assets.partnet_dir`` / the manifest's root, ``DATAGEN_PARTNET_DIR`` |
| ``textures`` | a PBR texture library | ``materials.library``, ``DATAGEN_TEXTURES`` |
| ``hdri`` | a folder of HDR maps | ``lighting.hdr_dir``, ``DATAGEN_HDRI`` |
"""
from __future__ import annotations

import os
from pathlib import Path

ENV = {"cache": "DATAGEN_CACHE", "partnet": "DATAGEN_PARTNET_DIR", "textures": "DATAGEN_TEXTURES",
       "hdri": "DATAGEN_HDRI"}
# A path under several roots gets the first: the dataset, then the cache (both regenerable
# by datagen), then the user's folders.
ORDER = ("dataset", "cache", "partnet", "textures", "hdri")
DEFAULT_CACHE = "~/.cache/datagen"


class RootError(LookupError):
    """A reference names a root this machine does not have, or a path lies under no root."""


def _abs(p) -> Path:
    return Path(os.path.abspath(Path(p).expanduser()))


class Roots:
    def __init__(self, paths: dict[str, str | Path | None]):
        unknown = set(paths) - set(ORDER)
        if unknown:
            raise ValueError(f"unknown roots {sorted(unknown)}; known: {list(ORDER)}")
        self.paths = {k: _abs(v) for k, v in paths.items() if v}

    @classmethod
    def from_env(cls, dataset: str | Path | None = None, **given) -> "Roots":
        """Roots given explicitly, else from the environment (the cache has a default)."""
        paths = {k: given.get(k) or os.environ.get(env) for k, env in ENV.items()}
        paths["cache"] = paths["cache"] or DEFAULT_CACHE
        paths["dataset"] = dataset
        return cls(paths)

    def with_dataset(self, dataset: str | Path) -> "Roots":
        return Roots({**self.paths, "dataset": dataset})

    def ref(self, path: str | Path) -> str:
        """``root:relative`` for an absolute path under one of the roots."""
        p = _abs(path)
        for name in ORDER:
            root = self.paths.get(name)
            if root is not None and (p == root or root in p.parents):
                return f"{name}:{p.relative_to(root).as_posix()}"
        raise RootError(f"{p} lies under none of the roots {self.describe()}")

    def resolve(self, ref: str) -> str:
        """The absolute path of a reference (an absolute path is returned as it is)."""
        if os.path.isabs(ref):
            return ref
        name, sep, rel = ref.partition(":")
        if not sep or name not in ORDER:
            raise RootError(f"{ref!r} is not a reference of the form <root>:<path> with root one of {list(ORDER)}")
        root = self.paths.get(name)
        if root is None:
            how = f"set {ENV[name]}" if name in ENV else "read it from inside a dataset"
            raise RootError(f"{ref!r} needs the {name!r} root, which is not set here ({how})")
        return str(root / rel)

    def redact(self, text: str) -> str:
        """Text (an error message) with every root's absolute path written as its name."""
        for name in sorted(self.paths, key=lambda n: -len(str(self.paths[n]))):
            text = text.replace(str(self.paths[name]) + os.sep, f"{name}:").replace(str(self.paths[name]), f"{name}:")
        return text

    def describe(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.paths.items()) or "(none)"
