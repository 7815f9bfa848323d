"""Asset manifests: which models (and textures, HDR maps) exist, their split and checksum.

Format (``assets_manifest/README.md``): one JSON object with ``format``, ``source``,
``root`` (the folder model paths are relative to), ``models`` (id, category, source,
path, split, checksum, parts), and ``skipped`` (path, reason) for what could not be used.
The split is by model: within each category, models are ordered by a hash of their id
and the first ``round(test_fraction * n)`` go to test (at least one when n >= 2), so
the split is deterministic, about 8:2, and disjoint.
"""
from __future__ import annotations

import hashlib
import json
import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from ..categories import CATEGORIES
from ..config import FreezeConfig
from ..fileio import write_json
from .splits import split_of
from .loader import UnsupportedCategory, load_model
from .model import AssetError

FORMAT = "datagen-assets-manifest/1"


@dataclass
class ModelEntry:
    id: str
    category: str
    source: str
    path: str
    split: str
    checksum: str
    parts: int = 0

    def to_json(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Manifest:
    source: str
    root: str
    models: list[ModelEntry] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    textures: list[dict] = field(default_factory=list)
    hdris: list[dict] = field(default_factory=list)

    def model_dir(self, entry: ModelEntry) -> Path:
        return Path(self.root) / entry.path

    def by_split(self, split: str, categories=CATEGORIES) -> dict[str, list[ModelEntry]]:
        out: dict[str, list[ModelEntry]] = {c: [] for c in categories}
        for m in self.models:
            if m.split == split and m.category in out:
                out[m.category].append(m)
        return out

    def get(self, model_id: str) -> ModelEntry:
        for m in self.models:
            if m.id == model_id:
                return m
        raise KeyError(f"model {model_id!r} is not in the manifest of {self.root}")

    def to_json(self) -> dict:
        d = {"format": FORMAT, "source": self.source, "root": self.root,
             "models": [m.to_json() for m in self.models], "skipped": self.skipped}
        if self.textures:
            d["textures"] = self.textures
        if self.hdris:
            d["hdris"] = self.hdris
        return d

    def write(self, path: str | Path, relative_root: bool = False) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        d = self.to_json()
        if relative_root:
            d["root"] = os.path.relpath(self.root, os.path.abspath(path.parent))
        write_json(path, d)

    @classmethod
    def read(cls, path: str | Path) -> "Manifest":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise AssetError(f"{path}: cannot read manifest ({e})") from None
        if d.get("format") != FORMAT:
            raise AssetError(f"{path}: field 'format' is {d.get('format')!r}, expected {FORMAT!r}")
        if not os.path.isabs(d["root"]):
            d["root"] = os.path.abspath(path.parent / d["root"])
        return cls.from_json(d)

    @classmethod
    def from_json(cls, d: dict) -> "Manifest":
        """The manifest of ``to_json`` (its root absolute)."""
        return cls(d["source"], d["root"], [ModelEntry(**m) for m in d["models"]], d.get("skipped", []),
                   d.get("textures", []), d.get("hdris", []))


def _rank(model_id: str) -> str:
    return hashlib.sha256(model_id.encode()).hexdigest()


def assign_splits(entries: list[ModelEntry], test_fraction: float = 0.2) -> None:
    groups: dict[str, list[ModelEntry]] = defaultdict(list)
    for e in entries:
        groups[e.category].append(e)
    for items in groups.values():
        items.sort(key=lambda e: _rank(e.id))
        n_test = int(round(test_fraction * len(items)))
        if len(items) >= 2:
            n_test = min(max(n_test, 1), len(items) - 1)
        for k, e in enumerate(items):
            e.split = "test" if k < n_test else "trainval"


def index_models(root: str | Path, source: str, freeze: FreezeConfig | None = None, test_fraction: float = 0.2,
                 progress: bool = False) -> Manifest:
    """Load every model folder under ``root`` once; keep the usable ones, report the rest."""
    root = Path(os.path.abspath(root))
    if not root.is_dir():
        raise AssetError(f"{root}: asset folder does not exist")
    dirs = sorted((d for d in root.iterdir() if (d / "mobility.urdf").exists() or (d / "meta.json").exists()),
                  key=lambda d: (len(d.name), d.name))
    if progress:
        from tqdm import tqdm

        dirs = tqdm(dirs, desc=f"indexing {root.name}", unit="model")
    man = Manifest(source, str(root))
    for d in dirs:
        try:
            m = load_model(d, freeze, source=source)
        except UnsupportedCategory as e:
            man.skipped.append({"path": d.name, "reason": str(e), "kind": "category"})
            continue
        except AssetError as e:
            man.skipped.append({"path": d.name, "reason": str(e), "kind": "error"})
            continue
        if not m.articulated:
            man.skipped.append({"path": d.name, "reason": f"{d}: no articulated part after freezing", "kind": "error"})
            continue
        man.models.append(ModelEntry(m.model_id, m.category, source, d.name, "", m.checksum, len(m.articulated)))
    assign_splits(man.models, test_fraction)
    return man


def file_checksum(paths) -> str:
    h = hashlib.sha256()
    for f in sorted(paths):
        h.update(Path(f).name.encode())
        h.update(Path(f).read_bytes())
    return h.hexdigest()


def index_textures(folder: str | Path, test_fraction: float = 0.2) -> list[dict]:
    """Texture sets (sub-folders with a colour map) with their split and checksum."""
    from .textures import library_sets

    out = []
    for s in library_sets(str(folder)):
        files = [v for k, v in s.items() if k != "name"]
        out.append({"id": f"tex-{s['name']}", "path": s["name"], "split": split_of(s["name"], test_fraction),
                    "checksum": file_checksum(files)})
    return out


def index_hdris(folder: str | Path, test_fraction: float = 0.2) -> list[dict]:

    files = sorted(p for p in Path(folder).expanduser().iterdir() if p.suffix.lower() in (".hdr", ".exr"))
    return [{"id": f"hdr-{p.stem}", "path": p.name, "split": split_of(p.name, test_fraction),
             "checksum": file_checksum([p])} for p in files]
