"""How a manifest's models fit the paper's dataset: per category the models kept by split,
those skipped (by reason), the part-count histogram and joint types, beside the paper's
model counts and part-count ranges (``datagen assets index`` prints and writes it)."""
from __future__ import annotations

from collections import Counter

from ..categories import CATEGORIES, JOINT_TYPES, PAPER_MODELS, PART_COUNT_RANGE


def paper_fit(man) -> dict:
    out = {}
    for c in CATEGORIES:
        ms = [m for m in man.models if m.category == c]
        skipped = Counter(s.get("kind", "error") for s in man.skipped if s.get("category") == c)
        out[c] = {"trainval": sum(m.split == "trainval" for m in ms), "test": sum(m.split == "test" for m in ms),
                  "skipped": dict(skipped), "parts": dict(sorted(Counter(m.parts for m in ms).items())),
                  "joint_types": sorted({t for m in ms for t in m.joint_types}),
                  "paper_models": list(PAPER_MODELS[c]), "paper_parts": list(PART_COUNT_RANGE[c]),
                  "paper_joint_types": list(JOINT_TYPES[c]),
                  "review": sum(r.get("status") != "ok" for r in man.review if r.get("category") == c)}
    return out


def fit_markdown(fit: dict) -> str:
    rows = ["| category | trainval | test | paper | skipped | parts: models | paper parts | joint types | paper types |",
            "|---|---|---|---|---|---|---|---|---|"]
    for c, f in fit.items():
        hist = ", ".join(f"{k}: {v}" for k, v in f["parts"].items()) or "–"
        skipped = ", ".join(f"{k} {v}" for k, v in f["skipped"].items()) or "–"
        rows.append(f"| {c} | {f['trainval']} | {f['test']} | {f['paper_models'][0]}/{f['paper_models'][1]} | {skipped} | "
                    f"{hist} | {f['paper_parts'][0]}-{f['paper_parts'][1]} | {', '.join(f['joint_types']) or '–'} | "
                    f"{', '.join(f['paper_joint_types'])} |")
    return "\n".join(rows) + "\n"
