"""The fitness report: the tables between their markers in FITNESS.md (the text around them is
kept), the claim's verdict, the plots and the prediction pictures.
"""
from __future__ import annotations

from pathlib import Path

from fitness_plan import PAPER_TABLE1, TARGETS, Plan, pct, value_at

def sized(name: str, r: dict) -> bool:
    """A row of the sizes' series (the claim, the targets, the plots): a trained model with the
    predicted mask on the exact depth (not Ours-BG, not one trained on the sensor's depth)."""
    return name != "untrained" and r.get("trained_mask") != "none" and r.get("trained_depth", "exact") == "exact"


def write_report(table: dict, work: Path, report: Path, plan: Plan) -> list[Path]:
    images = report / "images"
    images.mkdir(parents=True, exist_ok=True)
    md = report / "FITNESS.md"
    if plan.segment_only:
        return write_segment_report(table, md, images / f"fitness-segment{plan.tag}.png", plan)
    plot, sheet, curve = (images / f"fitness{plan.tag}{end}" for end in (".png", "-predictions.jpg", "-curve.png"))
    written = [md]
    if any("test" in r for name, r in table.items() if name != "untrained"):  # else an empty plot, under way
        _plot(table, plot, f"cpu-small: unseen test models and own frames{f', {plan.steps} steps' if plan.steps else ''}",
              DETECTOR_SERIES)
        written.append(plot)
    if plan.snapshots:
        plot_curve(table, curve, plan)
        written.append(curve)
    if (work / "pred" / "vis" / "done").exists():
        _sheet(work / "pred" / "vis", sheet)
        written.append(sheet)
    tables(table, md, plot, sheet, curve if plan.snapshots else None, plan)
    return written


def write_segment_report(table: dict, md: Path, plot: Path, plan: Plan) -> list[Path]:
    """--segment-only's table, verdict and plot: the masks' scores of every model."""
    head = ("| model | training frames | test mask IoU | precision | recall | own training frames mask IoU "
            "| real models mask IoU | segmentation steps | training wall time |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, r in table.items():
        m = r.get("seg_test", {}).get("mask", {})
        wall = f"{r['train_seconds'] / 60:.1f} min" if "train_seconds" in r else "–"
        lines.append(f"| {name} | {r['frames']} | {pct(m.get('iou'))} | {pct(m.get('precision'))} "
                     f"| {pct(m.get('recall'))} | {pct(value_at(r, 'seg_train', 'mask', 'iou'))} "
                     f"| {pct(value_at(r, 'seg_real', 'mask', 'iou'))} "
                     f"| {r.get('steps', 1 if name == 'untrained' else '–')} | {wall} |")
    written, budget = [md], f", {plan.steps} steps" if plan.steps else ""
    if any("seg_test" in r for name, r in table.items() if name != "untrained"):
        _plot(table, plot, f"segmentation model{budget}: unseen test models, own frames", SEGMENT_SERIES, log=False)
        written.append(plot)
    body = "\n".join([*lines, "", *verdict(table, _seg_iou, "test mask IoU", with_targets=False), "",
                      real_gap(table)])
    _put_block(md, f"fitness segment table{plan.tag}", body, [("mask IoU against training frames", plot)],
               f"## The segmentation model alone{budget}")
    return written


def real_gap(table: dict, test: str = "seg_test", real: str = "seg_real") -> str:
    """Issue 44's target for the real-model split: the largest size's segmentation masks on the real
    models within 10 points of mask IoU of the procedural test split's (means over its seeds). The
    masks' scores are ``test`` and ``real``'s (--segment-only's, or those of the detector's inputs)."""
    largest = max((r["frames"] for r in table.values()), default=0)
    rows = [r for name, r in table.items() if sized(name, r) and r["frames"] == largest
            and value_at(r, real, "mask", "iou") is not None
            and value_at(r, test, "mask", "iou") is not None]
    if not rows:
        return "**Real models**: not scored yet (no real-model scores of the largest size: ../shared's fixtures absent, or not reached)."
    on_real = sum(value_at(r, real, "mask", "iou") for r in rows) / len(rows)
    on_test = sum(value_at(r, test, "mask", "iou") for r in rows) / len(rows)
    word = "met" if on_test - on_real <= 0.10 + 1e-9 else "not met"
    return (f"**Real models** ({largest} frames, mean of {len(rows)} seed{'s' * (len(rows) != 1)}): mask IoU {pct(on_real)} on the 20 "
            f"PartNet-Mobility models against {pct(on_test)} on the procedural test split, "
            f"{100 * (on_real - on_test):+.1f} points (target: within 10): **{word}**.")


def _put_block(md: Path, marker: str, body: str, pictures: list[tuple[str, Path]], heading: str) -> None:
    """``body`` between the markers in ``md``, the rest of the file kept; a file without them gets
    ``heading``, the block and the pictures drawn so far at its end."""
    text = md.read_text() if md.exists() else ""
    start, end = f"<!-- {marker} -->", f"<!-- /{marker} -->"
    block = f"{start}\n{body}\n{end}"
    drawn = [(alt, f.name) for alt, f in pictures if f.exists()]
    if start in text and end in text:
        new = "".join(f"\n\n![{alt}](images/{name})" for alt, name in drawn if f"(images/{name})" not in text)
        text = text[: text.index(start)] + block + new + text[text.index(end) + len(end):]
    else:
        links = "\n\n".join(f"![{alt}](images/{name})" for alt, name in drawn)
        text = f"{text.rstrip()}\n\n{heading}\n\n{block}\n\n{links}\n" if text else f"# Consumer fitness\n\n{block}\n\n{links}\n"
    md.write_text(text)


def _row(name: str, r: dict) -> str:
    k = value_at(r, "test", "kinematics") or {}
    deg = lambda v, u: "–" if v is None or v != v else f"{v:.1f}{u}"  # noqa: E731
    wall = f"{r['train_seconds'] / 60:.1f} min" if "train_seconds" in r else "–"
    steps = str(r.get("steps", 1 if name == "untrained" else "–"))
    cells = [pct(value_at(r, "test", "part_map", x)) for x in ("@10", "@25", "@50", "@70", "@90")]
    cells += [pct(value_at(r, "test", "shape_map", x)) for x in ("fscore@80", "cd@5", "iou@25")]
    cells += [f"{deg(k.get('state_revolute_deg'), '°')} / {deg(k.get('state_prismatic_cm'), ' cm')}",
              deg(k.get("oe_deg"), "°"), deg(k.get("md_cm"), " cm"), pct(k.get("type_accuracy")),
              pct(value_at(r, "test_bg", "part_map", "@50")), pct(value_at(r, "train", "part_map", "@50")),
              pct(value_at(r, "test", "mask", "iou")), steps, wall]
    return f"| {name} | {r['frames']} | " + " | ".join(cells) + " |"


def tables(table: dict, md: Path, plot: Path, sheet: Path, curve: Path | None, plan: Plan) -> None:
    """The table of this budget between its markers in ``md``; the rest of the file is kept
    (a file without them gets the table and pictures at its end, a missing one is begun; a picture
    made since, the predictions at the run's end, is linked under the table)."""
    head = ("| model | training frames | test part mAP@10 | @25 | @50 | @70 | @90 | shape F@80% | CD@5% | IoU@25% "
            "| State | OE | MD | type accuracy | test mAP@50, this model without its mask (extra) | own training frames mAP@50 "
            "| mask IoU | detector steps | training wall time |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    exact = {name: r for name, r in table.items() if r.get("trained_depth", "exact") == "exact"}
    lines += [_row(name + (" (Ours-BG: trained and tested without a mask)" if r.get("trained_mask") == "none" else ""),
                   r) for name, r in exact.items()]
    for name, ref in PAPER_TABLE1.items():
        lines.append(f"| paper Table 1, {name} (reference only) | 20,000 | – | – | – | – | – | {pct(ref['fscore@80'])} "
                     f"| {pct(ref['cd@5'])} | {pct(ref['iou@25'])} | – | – | – | – | – | – | – | – | – |")
    body = "\n".join([*lines, "", *decomposition_lines(exact), "", real_gap(table, "test", "real"), "",
                      *verdict(table), *curve_lines(exact, plan), *sensor_lines(table)])
    # each picture once it is drawn: the plot with a trained model's end scores, the sheet at the run's end
    pictures = [("test mAP against training frames", plot), ("predictions", sheet)]
    pictures += [("test mAP against detector steps", curve)] if curve else []
    budget = f"{plan.steps} detector steps" if plan.steps else "the model config's step budget"
    _put_block(md, f"fitness table{plan.tag}", body, pictures, f"## Trained for {budget}")


def budget_of(table: dict, plan: Plan) -> int:
    """The detectors' step budget: --steps, or the steps the trained rows hold (the config's)."""
    return plan.steps or max((r.get("steps", 0) for name, r in table.items() if name != "untrained"), default=0)


def at_snapshot(table: dict, k: int) -> dict:
    """The table as its test scores were at snapshot ``k``: the rows scored there (untrained as it is)."""
    out = {name: r for name, r in table.items() if name == "untrained"}
    out.update({name: {**r, "test": r["curve"][str(k)]} for name, r in table.items() if str(k) in r.get("curve", {})})
    return out


def curve_lines(table: dict, plan: Plan) -> list[str]:
    """The learning curve: test part mAP@50 and shape mAP CD@5% at each snapshot and at the end, and
    the claim's verdict at each snapshot."""
    if not plan.snapshots:
        return []
    cols = [*plan.snapshots, budget_of(table, plan)]
    lines = ["", "Learning curve: test part mAP@50 / class-agnostic part mAP@50, percent, at snapshots of the same runs "
                 "(`--snapshots`; the cosine schedule's learning rate is not yet at its floor there, so a snapshot is "
                 "not a model trained for that budget) and at the end.", "",
             "| model | training frames | " + " | ".join(f"{k} steps" if k else "the end" for k in cols) + " |",
             "|---|---|" + "---|" * len(cols)]
    for name, r in table.items():
        if name == "untrained":
            continue
        tests = [r.get("curve", {}).get(str(k)) for k in plan.snapshots] + [r.get("test")]
        cells = [f"{pct(value_at(t, 'part_map', '@50'), 2)} / {pct(value_at(t, 'part_map_agnostic', '@50'), 2)}" if t else "–"
                 for t in tests]
        lines.append(f"| {name} | {r['frames']} | " + " | ".join(cells) + " |")
    for k in plan.snapshots:
        lines += ["", f"At {k} steps: " + verdict(at_snapshot(table, k))[0]]
    return lines


def decomposition_lines(table: dict) -> list[str]:
    """Where the test part error is, at @50 (refmodel eval's decomposition): finding (class-agnostic
    mAP; the same ranked by the boxes' true error and matched up to the box's symmetries; the
    recall of the raw proposals and of the fused parts), naming (category accuracy of the
    matches), grouping (adjusted Rand index, instances a frame); then seen models in unseen views
    (val.txt) and the model's own frames, class-agnostic."""
    head = ("| model | test class-agnostic mAP@50 | ranked by true error | up to box symmetry | category accuracy | "
            "grouping ARI | instances a frame (predicted / "
            "true) | recall, raw proposals | recall, fused parts | val mAP@50 | val class-agnostic | own frames "
            "class-agnostic | real models mAP@50 | real class-agnostic | real mask IoU |")
    lines = ["Where the test error is, at @50, percent (refmodel eval's decomposition; docs/PREDICTIONS.md):", "",
             head, "|" + "---|" * (head.count("|") - 1)]
    for name, r in table.items():
        g = value_at(r, "test", "grouping") or {}
        ari = "–" if g.get("ari") is None or g["ari"] != g["ari"] else f"{g['ari']:.2f}"
        inst = (f"{g['pred_instances_per_frame']:.1f} / {g['gt_instances_per_frame']:.1f}" if g.get("frames")
                else "–")
        cells = [pct(value_at(r, "test", "part_map_agnostic", "@50")),
                 pct(value_at(r, "test", "part_map_agnostic_ranked", "@50")),
                 pct(value_at(r, "test", "part_map_agnostic_symmetric", "@50")),
                 pct(value_at(r, "test", "category_accuracy", "@50")),
                 ari, inst, pct(value_at(r, "test", "recall_raw", "@50")), pct(value_at(r, "test", "recall_fused", "@50")),
                 pct(value_at(r, "val", "part_map", "@50")), pct(value_at(r, "val", "part_map_agnostic", "@50")),
                 pct(value_at(r, "train", "part_map_agnostic", "@50")), pct(value_at(r, "real", "part_map", "@50")),
                 pct(value_at(r, "real", "part_map_agnostic", "@50")), pct(value_at(r, "real", "mask", "iou"))]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def sensor_lines(table: dict) -> list[str]:
    """--sensor's rows: each model on the test split as it was trained (exact or sensor depth) and the
    exact-depth models also on the sensor's depth (the gap), with the predicted mask, percent at @50."""
    cells = [(name, r.get("trained_depth", "exact"), "test" if r.get("trained_depth", "exact") == "exact" else None)
             for name, r in table.items() if "test_sensor" in r]
    if not cells:
        return []
    head = ("| model | trained on | tested on | part mAP@50 | class-agnostic | category accuracy | shape CD@5% "
            "| mask IoU | instances a frame (predicted / true) |")
    lines = ["", "Sensor depth (`--sensor`; docs/SENSOR.md: the D435 at 424x240, re-projected into the colour "
                 "camera): the test split, the predicted mask, percent at @50.", "", head,
             "|" + "---|" * (head.count("|") - 1)]
    for name, trained, exact in cells:
        for label, tested in ((exact, "exact"), ("test_sensor", "sensor")):
            m = table[name].get(label) if label else None
            if m is None:
                continue
            g = m.get("grouping") or {}
            inst = f"{g['pred_instances_per_frame']:.1f} / {g['gt_instances_per_frame']:.1f}" if g.get("frames") else "–"
            lines.append(f"| {name} | {trained} | {tested} | {pct(value_at(m, 'part_map', '@50'), 2)} "
                         f"| {pct(value_at(m, 'part_map_agnostic', '@50'), 2)} | {pct(value_at(m, 'category_accuracy', '@50'))} "
                         f"| {pct(value_at(m, 'shape_map', 'cd@5'))} | {pct(value_at(m, 'mask', 'iou'))} | {inst} |")
    return lines


def by_size(table: dict, get) -> dict[int, list[float]]:
    """Each training size's values of ``get`` over its seeds (the trained rows scored so far, Ours-BG
    apart), sizes in order."""
    sizes: dict[int, list[float]] = {}
    for name, r in table.items():
        if sized(name, r) and get(r) is not None:
            sizes.setdefault(r["frames"], []).append(get(r))
    return dict(sorted(sizes.items()))


def _test_map(r: dict):
    return value_at(r, "test", "part_map", "@50")


def _seg_iou(r: dict):
    return value_at(r, "seg_test", "mask", "iou")


def verdict(table: dict, get=_test_map, what: str = "test part mAP@50", with_targets: bool = True) -> list[str]:
    """Whether the run shows issue 29's claim, in words: ``get`` (test part mAP@50) rises from each
    size to the next by more than the widest spread of a size's seeds, and every seed of the largest
    size is above untrained by more than that spread. Then the largest run's targets."""
    sizes = by_size(table, get)
    spreads = [max(v) - min(v) for v in sizes.values() if len(v) > 1]
    if len(sizes) < 2 or not spreads:
        return ["**Claim**: not judged yet: it needs two sizes scored and a size with two seeds."]
    spread, mean = max(spreads), {n: sum(v) / len(v) for n, v in sizes.items()}
    ns = list(mean)
    steps = [mean[b] - mean[a] for a, b in zip(ns, ns[1:])]
    untrained = get(table.get("untrained", {}))
    rises = all(d > spread for d in steps)
    holds = rises and untrained is not None and min(sizes[ns[-1]]) - untrained > spread
    word = f"{'holds' if holds else 'not shown'}**"
    if rises and untrained is None:  # a run under way: the untrained model is scored with the end scores
        word = "not judged yet** (the sizes rise; the untrained model is not scored yet)"
    each = "; ".join(f"{n} frames {pct(mean[n], 2)}" + (f" ({', '.join(pct(v, 2) for v in sizes[n])})" if len(sizes[n]) > 1 else "")
                     for n in ns)
    claim = (f"**Claim** ({what} rises with the training frames, each step more than the widest spread of a "
             f"size's seeds; the largest size above untrained by more than it): **{word}. "
             f"Percent, mean over seeds (each seed): {each}; steps {', '.join(f'{100 * d:+.2f}' for d in steps)}; "
             f"spread {pct(spread, 2)}; untrained {pct(untrained, 2)}.")
    return [claim, "", targets(table, ns[-1])] if with_targets else [claim]


def targets(table: dict, n: int) -> str:
    """The issue's targets against every seed of the ``n``-frame run."""
    rows = [r for name, r in table.items() if sized(name, r) and r["frames"] == n]
    reached = {k: [value_at(r, "test", *path) for r in rows] for k, (path, _) in TARGETS.items()}
    met = all(v is not None and v >= TARGETS[k][1] for k, vs in reached.items() for v in vs)
    cells = [f"{k} ≥ {100 * TARGETS[k][1]:.0f}% (reached {', '.join(pct(v, 2) + '%' for v in vs)})"
             for k, vs in reached.items()]
    return f"**Targets** of the {n}-frame run: {'; '.join(cells)}: **{'met' if met else 'not met'}**."


DETECTOR_SERIES = (("test part mAP@50", _test_map),
                   ("test class-agnostic part mAP@50", lambda r: value_at(r, "test", "part_map_agnostic", "@50")),
                   ("val (seen models, unseen views) class-agnostic", lambda r: value_at(r, "val", "part_map_agnostic", "@50")),
                   ("own training frames class-agnostic", lambda r: value_at(r, "train", "part_map_agnostic", "@50")))


SEGMENT_SERIES = (("test mask IoU", _seg_iou), ("own training frames mask IoU", lambda r: value_at(r, "seg_train", "mask", "iou")))


def _plot(table: dict, out: Path, title: str, series, log: bool = True) -> None:
    """``series`` (label, value of a row) against the training frames: a line through each size's
    mean over its seeds, an x each seed, untrained dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    for label, get in series:
        sizes = by_size(table, get)
        line, = ax.plot(list(sizes), [100 * sum(v) / len(v) for v in sizes.values()], "o-", label=label)
        several = [(n, 100 * v) for n, vs in sizes.items() if len(vs) > 1 for v in vs]
        ax.plot([n for n, _ in several], [v for _, v in several], "x", color=line.get_color(), ms=9)
        if "untrained" in table and get(table["untrained"]) is not None:
            ax.axhline(100 * get(table["untrained"]), color=line.get_color(), ls=":", lw=1)
    ax.set_xscale("log")
    if log:
        ax.set_yscale("symlog", linthresh=1.0)  # the test's tenths of a percent beside the own frames' tens
        ticks = [0, 0.5, 1, 3, 10, 30, 100]
        ax.set_yticks(ticks, [str(t) for t in ticks])
    ax.set_ylim(0, 100)
    ns = sorted({r["frames"] for name, r in table.items() if name != "untrained"})
    ax.set_xticks(ns, [str(n) for n in ns])
    ax.minorticks_off()
    ax.set_xlabel("training frames (line: mean over seeds, x: each seed; dotted: untrained)")
    ax.set_ylabel("%")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7)
    _save(fig, out)


def _save(fig, out: Path) -> None:
    """The figure written whole or not at all."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(out)


def plot_curve(table: dict, out: Path, plan: Plan) -> None:
    """Test part mAP@50 against detector steps: a line a size through the means over its seeds, an x each seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    points, shown = [*plan.snapshots, budget_of(table, plan)], set()
    for n in sorted({r["frames"] for name, r in table.items() if name != "untrained"}):
        xs, means, seeds = [], [], []
        for k in points:
            step = at_snapshot(table, k) if k in plan.snapshots else table
            vs = [100 * _test_map(r) for name, r in step.items()
                  if sized(name, r) and r["frames"] == n and _test_map(r) is not None]
            if vs:
                xs.append(k)
                means.append(sum(vs) / len(vs))
                seeds += [(k, v) for v in vs] if len(vs) > 1 else []
        shown.update(xs)
        line, = ax.plot(xs, means, "o-", label=f"{n} frames")
        ax.plot([k for k, _ in seeds], [v for _, v in seeds], "x", color=line.get_color(), ms=9)
    if "untrained" in table and _test_map(table["untrained"]) is not None:
        ax.axhline(100 * _test_map(table["untrained"]), color="grey", ls=":", lw=1, label="untrained")
    ax.set_xticks(sorted(shown), [str(k) for k in sorted(shown)])
    ax.set_xlabel("detector steps (line: mean over seeds, x: each seed)")
    ax.set_ylabel("test part mAP@50, %")
    ax.set_title("cpu-small: unseen test models along the schedule")
    ax.legend(fontsize=7)
    _save(fig, out)


def _sheet(pred: Path, out: Path) -> None:
    from PIL import Image

    pics = sorted(pred.rglob("prediction.png"))
    if not pics:
        raise SystemExit(f"fitness: no --vis pictures under {pred}")
    tiles = [Image.open(p).convert("RGB") for p in pics]
    w = max(t.width for t in tiles)
    sheet = Image.new("RGB", (w, sum(t.height for t in tiles)), "white")
    y = 0
    for t in tiles:
        sheet.paste(t, (0, y))
        y += t.height
    tmp = out.with_name(f".{out.name}.tmp.jpg")
    sheet.save(tmp, quality=85)
    tmp.replace(out)
