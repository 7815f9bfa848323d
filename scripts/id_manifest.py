"""Write assets_manifest/partnet_mobility.json from a table of PartNet-Mobility ids.

    .venv/bin/python scripts/id_manifest.py [--ids ../shared/data/partnet_mobility_ids.tsv] [--out FILE]

The table is tab-separated (id, category, ...; lines starting with '#' are comments). Every
user of configs/paper.yaml then gets the same 8:2 split by model (``assets.reference``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def read_ids(path: Path) -> list[tuple[str, str]]:
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#") or line.startswith("id\t"):
            continue
        mid, cat = line.split("\t")[:2]
        rows.append((mid.strip(), cat.strip()))
    return rows


def main(argv=None) -> int:
    from datagen.assets.manifest import manifest_from_ids

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ids", default=str(REPO.parent / "shared" / "data" / "partnet_mobility_ids.tsv"))
    p.add_argument("--out", default=str(REPO / "assets_manifest" / "partnet_mobility.json"))
    a = p.parse_args(argv)
    man = manifest_from_ids(read_ids(Path(a.ids)))
    man.write(a.out)
    by = {}
    for e in man.models:
        by.setdefault(e.category, {"trainval": 0, "test": 0})[e.split] += 1
    print(f"wrote {a.out}: {len(man.models)} models")
    for c, v in by.items():
        print(f"  {c:16s} trainval {v['trainval']:4d}  test {v['test']:4d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
