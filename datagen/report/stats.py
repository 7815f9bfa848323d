"""``datagen stats``: what a dataset contains, as stats.json and a self-contained HTML page.

Counts come from the frames on disk (frame.json) and the scenes (scene.json): per
category the joint types present, articulated-part counts (most frequent, min, max),
instance counts per split (appearances in frames, and non-ignored ones), CAD models per
split; distributions of sizes, part counts, instances per frame, visibility, joint states,
camera distance and elevation, depth. Warnings flag what a user should look at.
"""
from __future__ import annotations

import base64
import html
import io
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from ..categories import CATEGORIES
from ..fileio import read_depth_exr, read_json_object, read_problem, write_json
from ..layout import CHECK_FILE, SCENE_FILE, SPLITS, iter_scenes
from ..layout import frames as frames_of


FILE_ERRORS = (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError, StopIteration, RuntimeError)


def collect(root: Path) -> dict:
    """Raw per-frame, per-instance and per-part records read from a dataset. A scene or frame
    whose files cannot be read is left out and listed in ``skipped`` ("path: why")."""
    raw = {"frames": [], "instances": [], "parts": [], "cameras": [], "skipped": []}
    depth_samples = []
    rng = np.random.default_rng(0)
    for split, sc in iter_scenes(root):
        try:
            sizes = _instance_sizes(read_json_object(sc / SCENE_FILE))
        except FILE_ERRORS as e:
            raw["skipped"].append(_why(sc / SCENE_FILE, e))
            continue
        try:
            check = read_json_object(sc / CHECK_FILE)["frames"] if (sc / CHECK_FILE).exists() else {}
        except FILE_ERRORS as e:
            raw["skipped"].append(_why(sc / CHECK_FILE, e))
            continue
        for fr in frames_of(sc):
            try:
                rec = _frame_records(fr, f"{split}/{sc.name}/{fr.name}", split, sizes, check)
            except FILE_ERRORS as e:
                raw["skipped"].append(_why(fr / "frame.json", e))
                continue
            try:
                dep = read_depth_exr(fr / "depth.exr")
            except FILE_ERRORS as e:
                raw["skipped"].append(_why(fr / "depth.exr", e))
                continue
            for k, v in rec.items():
                raw[k] += v
            v = dep[dep > 0]
            if len(v):
                depth_samples.append(rng.choice(v, size=min(2000, len(v)), replace=False))
    raw["depth"] = np.concatenate(depth_samples) if depth_samples else np.zeros(0)
    return raw


def _why(file: Path, e: Exception) -> str:
    return f"{file}: {read_problem(e)}"


def _instance_sizes(spec: dict) -> dict:
    """Instance id -> its closed box's extent (the union of its parts' closed boxes)."""
    sizes = {}
    for inst in spec["instances"]:
        boxes = [(np.asarray(p["box_closed"]["center"]), np.asarray(p["box_closed"]["size"])) for p in inst["parts"]]
        lo = np.min([c - s / 2 for c, s in boxes], 0)
        hi = np.max([c + s / 2 for c, s in boxes], 0)
        sizes[inst["id"]] = (hi - lo).tolist()
    return sizes


def _frame_records(fr: Path, key: str, split: str, sizes: dict, check: dict) -> dict:
    """One frame's rows of frames, cameras, instances and parts, from its frame.json."""
    meta = read_json_object(fr / "frame.json")
    frame = {"key": key, "split": split, "instances": len(meta["instances"]),
             "non_ignored": sum(not i["ignored"] for i in meta["instances"]),
             "path": str(fr), "check": check[fr.name]["ok"] if fr.name in check else None,
             "bytes": {f.name: f.stat().st_size for f in fr.iterdir() if f.is_file()}}
    T = np.asarray(meta["camera"]["world_from_camera"])
    fwd = T[:3, 2]
    targets = [np.asarray(p["box"]["center"]) for p in meta["parts"]]
    dist = float(np.median([np.linalg.norm(t) for t in targets])) if targets else float("nan")
    camera = {"key": key, "height": float(T[1, 3]), "distance": dist,
              "elevation_deg": float(np.degrees(np.arcsin(np.clip(-fwd[1], -1, 1))))}
    instances, parts = [], []
    for inst in meta["instances"]:
        n_art = sum(1 for p in meta["parts"] if p["instance"] == inst["id"] and p["joint"]["type"] != "fixed")
        instances.append({"key": key, "split": split, "category": inst["category"], "model": inst["model"],
                          "asset": inst["asset"], "ignored": inst["ignored"], "parts": n_art,
                          "visible_fraction": inst["visible_fraction"],
                          "truncated_fraction": inst["truncated_fraction"], "size": sizes[inst["id"]],
                          "scale": inst["scale"]})
    for p in meta["parts"]:
        inst = next(i for i in meta["instances"] if i["id"] == p["instance"])
        j = p["joint"]
        parts.append({"key": key, "split": split, "category": inst["category"], "type": j["type"],
                      "state": j["state"], "state_max": j["state_max"],
                      "axis_norm": float(np.linalg.norm(j["axis"])), "ignored": inst["ignored"]})
    return {"frames": [frame], "cameras": [camera], "instances": instances, "parts": parts}


def summarize(raw: dict) -> dict:
    inst, parts, frames = raw["instances"], raw["parts"], raw["frames"]
    table = {}
    for c in CATEGORIES:
        ci = [i for i in inst if i["category"] == c]
        cp = [p for p in parts if p["category"] == c and p["type"] != "fixed"]
        pc = Counter(i["parts"] for i in ci)
        table[c] = {
            "joint_types": sorted({p["type"] for p in cp}),
            "part_count": {"most_frequent": min(k for k, v in pc.items() if v == max(pc.values())) if pc else None,
                           "min": min(pc) if pc else None, "max": max(pc) if pc else None},
            "instances": {s: sum(1 for i in ci if i["split"] == s) for s in SPLITS},
            "instances_non_ignored": {s: sum(1 for i in ci if i["split"] == s and not i["ignored"]) for s in SPLITS},
            "models": {s: len({i["model"] for i in ci if i["split"] == s}) for s in SPLITS},
        }
    warnings = [f"skipped {w}" for w in raw["skipped"]]
    model_splits = defaultdict(set)
    for i in inst:
        model_splits[i["model"]].add(i["split"])
    for m, s in sorted(model_splits.items()):
        if len(s) > 1:
            warnings.append(f"model {m} appears in both splits")
    for c, t in table.items():
        if not any(t["instances"].values()):
            warnings.append(f"category {c} has no instances")
    for f in frames:
        if f["check"] is False:
            warnings.append(f"frame {f['key']} failed validate --deep when it was generated (check.json)")
        if f["non_ignored"] == 0:
            warnings.append(f"frame {f['key']} has no non-ignored instance")
    for p in parts:
        if not (0 <= p["state"] <= p["state_max"] + 1e-9):
            warnings.append(f"frame {p['key']}: a {p['type']} state {p['state']} is outside [0, {p['state_max']}]")
        if p["type"] != "fixed" and abs(p["axis_norm"] - 1) > 1e-5:
            warnings.append(f"frame {p['key']}: a joint axis has norm {p['axis_norm']}")
    for i in inst:
        for k in ("visible_fraction", "truncated_fraction"):
            if not 0 <= i[k] <= 1:
                warnings.append(f"frame {i['key']}: {k} {i[k]} outside [0, 1]")
    splits = {s: {"frames": sum(1 for f in frames if f["split"] == s),
                  "scenes": len({f["key"].rsplit("/", 1)[0] for f in frames if f["split"] == s}),
                  "instances": sum(1 for i in inst if i["split"] == s),
                  "parts": sum(1 for p in parts if p["split"] == s)} for s in SPLITS}
    return {
        "splits": splits,
        "categories": table,
        "instances_per_frame": dict(sorted(Counter(f["instances"] for f in frames).items())),
        "non_ignored_per_frame": dict(sorted(Counter(f["non_ignored"] for f in frames).items())),
        "joint_types": dict(sorted(Counter(p["type"] for p in parts).items())),
        "ignored_instances": sum(1 for i in inst if i["ignored"]),
        "stretch": _stretch_summary(inst),
        "file_sizes": _file_sizes(frames),
        "deep_check": {"frames_checked": sum(f["check"] is not None for f in frames),
                       "frames_failed": sorted(f["key"] for f in frames if f["check"] is False)},
        "skipped": raw["skipped"],
        "warnings": warnings,
    }


def _file_sizes(frames: list[dict]) -> dict:
    """Per file name of a frame folder: in how many frames, the mean and total size (the optional
    maps and depth_mm.png show what they cost on disk)."""
    sizes = defaultdict(list)
    for f in frames:
        for name, n in f.get("bytes", {}).items():
            sizes[name].append(n)
    return {name: {"frames": len(v), "mean_kb": round(sum(v) / len(v) / 1024, 1), "total_mb": round(sum(v) / 2**20, 2)}
            for name, v in sorted(sizes.items())}


def _stretch_summary(inst: list[dict]) -> dict:
    """Per axis the range and quartiles of scale / geometric mean of the instance's scales."""
    if not inst:
        return {}
    s = np.array([i["scale"] for i in inst])
    r = s / np.exp(np.log(s).mean(1, keepdims=True))
    return {ax: {"min": float(r[:, k].min()), "p25": float(np.percentile(r[:, k], 25)),
                 "median": float(np.median(r[:, k])), "p75": float(np.percentile(r[:, k], 75)), "max": float(r[:, k].max())}
            for k, ax in enumerate("xyz")}


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def plots(raw: dict) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = {}
    inst, parts = raw["instances"], raw["parts"]
    cats = [c for c in CATEGORIES if any(i["category"] == c for i in inst)]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for k, name in enumerate(("width (x)", "height (y)", "depth (z)")):
        data = [[i["size"][k] for i in inst if i["category"] == c] for c in cats]
        if cats:
            axes[k].boxplot(data, tick_labels=cats)
        axes[k].set_title(f"instance {name}, m")
        axes[k].tick_params(axis="x", rotation=70, labelsize=7)
    out["Size per category and axis"] = _png(fig)
    fig, ax = plt.subplots(1, 1, figsize=(6, 3))
    scales = np.array([i["scale"] for i in inst]) if inst else np.ones((0, 3))
    stretch = scales / np.exp(np.log(scales).mean(1, keepdims=True)) if len(scales) else scales
    for k, name in enumerate(("x (width)", "y (height)", "z (depth)")):
        ax.hist(stretch[:, k], bins=30, alpha=0.6, label=name)
    ax.set_title("per-axis stretch of instances: scale / geometric mean of the three")
    ax.legend(fontsize=8, loc="upper right")  # "best" searches every bar: slow, and warns
    out["Per-axis stretch (anisotropic resize)"] = _png(fig)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3))
    axes[0].hist([i["parts"] for i in inst], bins=np.arange(0.5, 15.5, 1), color="C0")
    axes[0].set_title("articulated parts per instance")
    axes[1].hist([f["instances"] for f in raw["frames"]], bins=np.arange(0.5, 5.5, 1), color="C1")
    axes[1].set_title("instances per frame")
    axes[2].hist([i["visible_fraction"] for i in inst], bins=20, alpha=0.7, label="visible", color="C2")
    axes[2].hist([i["truncated_fraction"] for i in inst], bins=20, alpha=0.7, label="truncated", color="C3")
    axes[2].legend(loc="upper center")
    axes[2].set_title("visible and truncated fractions")
    out["Parts, instances and visibility"] = _png(fig)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3))
    rev = [p for p in parts if p["type"] == "revolute"]
    pri = [p for p in parts if p["type"] == "prismatic"]
    axes[0].hist([np.degrees(p["state"]) for p in rev], bins=27, color="C4")
    axes[0].set_title("revolute state (deg)")
    axes[1].hist([p["state"] * 100 for p in pri], bins=20, color="C5")
    axes[1].set_title("prismatic state (cm)")
    axes[2].hist([p["state"] / p["state_max"] for p in rev + pri if p["state_max"] > 0], bins=20, color="C6")
    axes[2].set_title("state / state_max")
    out["Joint states"] = _png(fig)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3))
    axes[0].hist([c["distance"] for c in raw["cameras"]], bins=20, color="C7")
    axes[0].set_title("camera to parts, median distance (m)")
    axes[1].hist([c["elevation_deg"] for c in raw["cameras"]], bins=20, color="C8")
    axes[1].set_title("camera elevation, looking down (deg)")
    axes[2].hist(raw["depth"], bins=40, color="C9")
    axes[2].set_title("depth of valid pixels (m)")
    out["Cameras and depth"] = _png(fig)
    return out


def thumbnails(raw: dict, n: int = 12) -> list[tuple[str, str]]:
    from PIL import Image

    frames = raw["frames"]
    pick = [frames[int(k)] for k in np.linspace(0, len(frames) - 1, min(n, len(frames)))] if frames else []
    out = []
    for f in pick:
        try:
            im = Image.open(Path(f["path"]) / "rgb.png").convert("RGB")
        except FILE_ERRORS as e:
            raw["skipped"].append(_why(Path(f["path"]) / "rgb.png", e) + " (its thumbnail)")
            continue
        im.thumbnail((320, 180))
        buf = io.BytesIO()
        im.save(buf, format="JPEG", quality=80)
        out.append((f["key"], base64.b64encode(buf.getvalue()).decode()))
    return out


def render_html(stats: dict, figs: dict[str, str], thumbs, title: str) -> str:
    e = html.escape
    rows = []
    for c, t in stats["categories"].items():
        pc = t["part_count"]
        rows.append(
            f"<tr><td>{e(c)}</td><td>{'✓' if 'revolute' in t['joint_types'] else ''}</td>"
            f"<td>{'✓' if 'prismatic' in t['joint_types'] else ''}</td><td>{pc['most_frequent'] if pc['most_frequent'] is not None else '–'}</td>"
            f"<td>{pc['min'] if pc['min'] is not None else '–'}</td><td>{pc['max'] if pc['max'] is not None else '–'}</td>"
            f"<td>{t['instances']['trainval']}</td><td>{t['instances']['test']}</td>"
            f"<td>{t['models']['trainval']}</td><td>{t['models']['test']}</td></tr>")
    splits = "".join(f"<tr><td>{s}</td><td>{v['scenes']}</td><td>{v['frames']}</td><td>{v['instances']}</td><td>{v['parts']}</td></tr>"
                     for s, v in stats["splits"].items())
    warn = "".join(f"<li>{e(w)}</li>" for w in stats["warnings"][:200]) or "<li>none</li>"
    files = "".join(f"<tr><td>{e(k)}</td><td>{v['frames']}</td><td>{v['mean_kb']}</td><td>{v['total_mb']}</td></tr>"
                    for k, v in stats["file_sizes"].items())
    figs_html = "".join(f"<h3>{e(k)}</h3><img alt='{e(k)}' src='data:image/png;base64,{v}'>" for k, v in figs.items())
    grid = "".join(f"<figure><img alt='{e(k)}' src='data:image/jpeg;base64,{v}'><figcaption>{e(k)}</figcaption></figure>"
                   for k, v in thumbs)
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>{e(title)}</title>
<style>body{{font-family:sans-serif;margin:2em;color:#222}}table{{border-collapse:collapse;margin:1em 0}}
td,th{{border:1px solid #bbb;padding:3px 8px;text-align:right}}td:first-child{{text-align:left}}
img{{max-width:100%}}.grid{{display:flex;flex-wrap:wrap;gap:8px}}figure{{margin:0;font-size:11px}}
.warn li{{color:#a40}}</style></head>
<body><h1>{e(title)}</h1>
<h2>Splits</h2><table><tr><th>split</th><th>scenes</th><th>frames</th><th>instances</th><th>parts</th></tr>{splits}</table>
<h2>Categories</h2>
<table><tr><th rowspan=2>category</th><th colspan=2>joint type</th><th colspan=3>part count</th><th colspan=2>instances</th><th colspan=2>CAD models</th></tr>
<tr><th>rev.</th><th>pris.</th><th>most freq.</th><th>min</th><th>max</th><th>trainval</th><th>test</th><th>trainval</th><th>test</th></tr>
{''.join(rows)}</table>
<p>validate --deep at generation (<code>generate --check</code>): {stats['deep_check']['frames_checked']} frames checked,
{len(stats['deep_check']['frames_failed'])} failed.</p>
<h2>Files of a frame</h2><table><tr><th>file</th><th>frames</th><th>mean KB</th><th>total MB</th></tr>{files}</table>
<h2>Warnings</h2><ul class="warn">{warn}</ul>
<h2>Distributions</h2>{figs_html}
<h2>Sample frames</h2><div class="grid">{grid}</div>
<script>
window.addEventListener("load", function () {{
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++;
  document.body.setAttribute("data-images-loaded", ok + "/" + imgs.length);
}});
</script></body></html>"""


def write_report(root: Path, out: Path) -> tuple[list[Path], list[str]]:
    """stats.json and report.html of a dataset; the files written and what was skipped."""
    raw = collect(root)
    thumbs = thumbnails(raw)  # before the summary: a frame whose picture cannot be read is listed
    stats = summarize(raw)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "stats.json", stats)
    page = render_html(stats, plots(raw), thumbs, f"Dataset report: {root}")
    (out / "report.html").write_text(page)
    return [out / "stats.json", out / "report.html"], raw["skipped"]
