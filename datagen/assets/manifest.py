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
import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from ..categories import CATEGORIES
from ..config import FreezeConfig
from ..fileio import JsonFileError, read_json_object, write_json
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
    yaw_deg: float = 0.0  # turn about +y at loading so the front faces +z (detected, or set by hand)
    front: dict = field(default_factory=dict)  # the detection (alignment.Front), or {"status": "manual"}
    joint_types: list = field(default_factory=list)  # of the articulated parts, after the rules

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
    review: list[dict] = field(default_factory=list)  # models whose front could not be decided
    missing: list[str] = field(default_factory=list)  # reference ids not in the folder
    unknown: list[str] = field(default_factory=list)  # folder ids not in the reference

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
        for k in ("review", "missing", "unknown"):
            if getattr(self, k):
                d[k] = getattr(self, k)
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
            d = read_json_object(path)
        except OSError as e:
            raise AssetError(f"{path}: cannot read manifest ({e.strerror})") from None
        except JsonFileError as e:
            raise AssetError(f"{path}: cannot read manifest ({e.reason})") from None
        if d.get("format") != FORMAT:
            raise AssetError(f"{path}: field 'format' is {d.get('format')!r}, expected {FORMAT!r}")
        try:
            if not os.path.isabs(d["root"]):
                d["root"] = os.path.abspath(path.parent / d["root"])
            return cls.from_json(d)
        except KeyError as e:
            raise AssetError(f"{path}: field {e.args[0]!r} is missing") from None
        except TypeError as e:
            raise AssetError(f"{path}: a model entry is malformed ({e})") from None

    @classmethod
    def from_json(cls, d: dict) -> "Manifest":
        """The manifest of ``to_json`` (its root absolute)."""
        return cls(d["source"], d["root"], [ModelEntry(**m) for m in d["models"]], d.get("skipped", []),
                   d.get("textures", []), d.get("hdris", []), d.get("review", []), d.get("missing", []),
                   d.get("unknown", []))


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


def index_models(root: str | Path, source: str, freeze: FreezeConfig | None = None, test_fraction: float = 0.2, *,
                 progress: bool = False, rules: dict | None = None, align: bool | None = None,
                 reference: "Manifest | None" = None) -> Manifest:
    """Load every model folder under ``root`` once; keep the usable ones, report the rest.

    ``rules`` (category -> CategoryRule): joints of types a category lacks are frozen, and a
    model whose articulated-part count falls outside its category's range is skipped.
    ``align`` (default: for PartNet-Mobility sources) turns each model so its front faces +z
    (alignment.py); ambiguous ones keep their yaw and are listed in ``review``.
    ``reference``: a manifest of known ids (assets_manifest/partnet_mobility.json) whose split
    and hand-set yaws are kept; ids it has that the folder lacks are listed in ``missing``, ids
    it lacks in ``unknown``."""
    from .alignment import detect_front

    root = Path(os.path.abspath(root))
    if not root.is_dir():
        raise AssetError(f"{root}: {'not a folder' if root.exists() else 'asset folder does not exist'}")
    dirs = sorted((d for d in root.iterdir() if (d / "mobility.urdf").exists() or (d / "meta.json").exists()),
                  key=lambda d: (len(d.name), d.name))
    if progress:
        from tqdm import tqdm

        dirs = tqdm(dirs, desc=f"indexing {root.name}", unit="model")
    align = source == "partnet" if align is None else align
    known = {e.id: e for e in reference.models} if reference is not None else {}
    man = Manifest(source, str(root))
    for d in dirs:
        ref = known.get(f"pm-{d.name}" if source == "partnet" else d.name)
        manual = ref is not None and ref.front.get("status") == "manual"
        try:
            m = load_model(d, freeze, source=source, rules=rules, yaw_deg=ref.yaw_deg if manual else 0.0)
            front = {"status": "manual"} if manual else {}
            if align and not manual:
                f = detect_front(m)
                front = f.to_json()
                if f.status == "ok" and f.yaw_deg:
                    m = load_model(d, freeze, source=source, rules=rules, yaw_deg=f.yaw_deg)
                if f.status != "ok":
                    man.review.append({"model": m.model_id, "path": d.name, "category": m.category, **front})
        except UnsupportedCategory as e:
            man.skipped.append({"path": d.name, "reason": str(e), "kind": "category"})
            continue
        except AssetError as e:
            man.skipped.append({"path": d.name, "reason": str(e), "kind": "error", "category": _category_of(d)})
            continue
        n = len(m.articulated)
        if not m.articulated:
            man.skipped.append({"path": d.name, "reason": f"{d}: no articulated part after freezing", "kind": "parts",
                                "category": m.category})
            continue
        if rules and m.category in rules and not rules[m.category].parts[0] <= n <= rules[m.category].parts[1]:
            lo, hi = rules[m.category].parts
            man.skipped.append({"path": d.name, "kind": "parts", "category": m.category,
                                "reason": f"{d}: {n} articulated parts after freezing; "
                                          f"{m.category} keeps {lo}-{hi} (the paper's table)"})
            continue
        man.models.append(ModelEntry(m.model_id, m.category, source, d.name, ref.split if ref else "", m.checksum, n,
                                     m.yaw_deg, front, sorted({p.joint.type for p in m.articulated})))
    assign_splits([e for e in man.models if not e.split], test_fraction)
    if reference is not None:
        have = {e.id for e in man.models} | {f"pm-{s['path']}" for s in man.skipped}
        man.missing = sorted(set(known) - have, key=lambda i: (len(i), i))
        man.unknown = sorted((e.id for e in man.models if e.id not in known), key=lambda i: (len(i), i))
    return man


def _category_of(model_dir: Path) -> str | None:
    """The category a model folder claims, for reporting a model that failed to load."""
    from ..categories import PARTNET_TO_CATEGORY

    try:
        return PARTNET_TO_CATEGORY.get(read_json_object(model_dir / "meta.json").get("model_cat"))
    except (OSError, ValueError):
        return None


def manifest_from_ids(rows: list[tuple[str, str]], root: str = "", test_fraction: float = 0.2) -> Manifest:
    """A reference manifest of PartNet-Mobility ids (id, category) with the deterministic 8:2
    split per category; checksums are recorded when a local copy is indexed against it."""
    for mid, cat in rows:
        if cat not in CATEGORIES:
            raise AssetError(f"id {mid}: category {cat!r} is not one of {list(CATEGORIES)}")
    man = Manifest("partnet", root, [ModelEntry(f"pm-{mid}", cat, "partnet", mid, "", "") for mid, cat in rows])
    assign_splits(man.models, test_fraction)
    man.models.sort(key=lambda e: (CATEGORIES.index(e.category), len(e.path), e.path))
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
