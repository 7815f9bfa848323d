"""Procedural articulated models for the ten categories.

Each ``make_<category>(builder)`` draws a layout from the builder's random stream and adds
solids: hollow bodies where doors open (with shelves, racks, drums), fronts (doors,
drawers, lids, flaps) with handles, knobs and dials, feet or plinths. Knobs, dials,
buttons and turntables get joints of their own (continuous or prismatic, labelled
knob / button / rotation_tray) so the loader's freezing rules are exercised too.
Articulated-part counts follow the paper's table (categories.PART_COUNT_RANGE).
"""
from __future__ import annotations

import numpy as np

from .builder import ModelBuilder, bar_handle, box, cylinder, frame, hollow_box, ring, wood_texture

T = 0.018  # panel thickness
GAP = 0.003


def _palette(b: ModelBuilder, style: str | None = None) -> str:
    rng = b.rng
    style = style or str(rng.choice(["painted", "wood", "steel", "plastic"]))
    if style == "wood":
        tex = wood_texture(rng)
        b.material("body", tex.reshape(-1, 3).mean(0) / 255, 0.55, texture=tex)
        b.material("front", tex.reshape(-1, 3).mean(0) / 255, 0.5, texture=wood_texture(rng))
    elif style == "steel":
        g = rng.uniform(0.55, 0.8)
        b.material("body", (g, g, g * rng.uniform(0.97, 1.03)), rng.uniform(0.25, 0.45), metallic=1.0)
        b.material("front", (g, g, g), rng.uniform(0.2, 0.4), metallic=1.0)
    elif style == "plastic":
        c = rng.choice([[0.92, 0.92, 0.9], [0.15, 0.15, 0.16], [0.8, 0.2, 0.15], [0.2, 0.35, 0.7], [0.85, 0.85, 0.8]])
        b.material("body", c, rng.uniform(0.3, 0.6))
        b.material("front", np.clip(np.asarray(c) * rng.uniform(0.85, 1.1), 0, 1), rng.uniform(0.3, 0.6))
    else:
        c = rng.uniform(0.1, 0.95, 3) if rng.random() < 0.4 else np.full(3, rng.uniform(0.75, 0.97))
        b.material("body", c, rng.uniform(0.3, 0.7))
        b.material("front", np.clip(c * rng.uniform(0.9, 1.05), 0, 1), rng.uniform(0.3, 0.7))
    m = rng.uniform(0.5, 0.85)
    b.material("handle", (m, m, m), 0.25, metallic=1.0)
    b.material("dark", (0.04, 0.04, 0.045), 0.4)
    b.material("glass", (0.55, 0.65, 0.7), 0.05, opacity=0.35)
    b.material("interior", np.full(3, rng.uniform(0.6, 0.9)), 0.6)
    b.material("rubber", (0.08, 0.08, 0.08), 0.9)
    return style


def _revolute_upper(b: ModelBuilder) -> float:
    return float(b.rng.uniform(np.pi / 2, np.pi))


def side_door(b: ModelBuilder, rect, z0, hinge: str, *, t=T, label="door", glass=False, handle=True):
    """A door over ``rect`` (x0, x1, y0, y1) in front of z0 hinged on a vertical edge; opening
    swings it out to +z."""
    x0, x1, y0, y1 = rect
    if hinge == "left":
        axis, origin = (0, -1, 0), (x0, (y0 + y1) / 2, z0)
    else:
        axis, origin = (0, 1, 0), (x1, (y0 + y1) / 2, z0)
    d = b.articulated(label, "hinge", "revolute", axis, origin, _revolute_upper(b))
    if glass:
        fw = min(0.06, (x1 - x0) / 5)
        b.add(d, frame(x0, x1, y0, y1, z0, z0 + t, fw), "front")
        b.add(d, box((x0 + fw, y0 + fw, z0 + t * 0.3), (x1 - fw, y1 - fw, z0 + t * 0.6)), "glass")
    else:
        b.add(d, box((x0, y0, z0), (x1, y1, z0 + t)), "front")
    if handle:
        hx = x1 - 0.04 if hinge == "left" else x0 + 0.04
        length = min(0.3, 0.5 * (y1 - y0))
        b.add(d, bar_handle((hx, (y0 + y1) / 2, z0 + t), length, "y"), "handle")
    return d


def flap_door(b: ModelBuilder, rect, z0, *, t=T, label="door", window=False, handle=True):
    """A door over ``rect`` (x0, x1, y0, y1) hinged along its bottom edge (dishwashers, ovens);
    opening tips it forward."""
    x0, x1, y0, y1 = rect
    d = b.articulated(label, "hinge", "revolute", (1, 0, 0), (0.0, y0, z0), _revolute_upper(b))
    if window:
        h, w = y1 - y0, x1 - x0
        fy, fx = 0.25 * h, 0.12 * w
        b.add(d, [box((x0, y0, z0), (x1, y0 + fy, z0 + t)), box((x0, y1 - fy, z0), (x1, y1, z0 + t)),
                  box((x0, y0 + fy, z0), (x0 + fx, y1 - fy, z0 + t)), box((x1 - fx, y0 + fy, z0), (x1, y1 - fy, z0 + t))],
              "front")
        b.add(d, box((x0 + 0.1 * w, y0 + 0.2 * h, z0 + 0.3 * t), (x1 - 0.1 * w, y1 - 0.2 * h, z0 + 0.6 * t)), "glass")
    else:
        b.add(d, box((x0, y0, z0), (x1, y1, z0 + t)), "front")
    if handle:
        b.add(d, bar_handle(((x0 + x1) / 2, y1 - 0.05, z0 + t), 0.6 * (x1 - x0), "x"), "handle")
    return d


def drawer(b: ModelBuilder, rect, z0, depth, *, t=T, label="drawer", handle=True):
    """A drawer front over ``rect`` (x0, x1, y0, y1) at z0 with a box behind it; opening slides
    it out along +z."""
    x0, x1, y0, y1 = rect
    d = b.articulated(label, "slider", "prismatic", (0, 0, 1), ((x0 + x1) / 2, (y0 + y1) / 2, z0),
                      float(depth * b.rng.uniform(0.6, 0.9)))
    b.add(d, box((x0, y0, z0), (x1, y1, z0 + t)), "front")
    ix0, ix1, iy0, iy1 = x0 + 0.02, x1 - 0.02, y0 + 0.015, y1 - 0.03
    if ix1 - ix0 > 0.04 and iy1 - iy0 > 0.02:  # the drawer box: no front (the front panel is it)
        b.add(d, hollow_box((ix0, iy0, z0 - depth), (ix1, iy1, z0), 0.012, open_face=("top", "front")), "interior")
    if handle:
        b.add(d, bar_handle(((x0 + x1) / 2, (y0 + y1) / 2 + 0.25 * (y1 - y0), z0 + t), min(0.3, 0.5 * (x1 - x0)), "x"), "handle")
    return d


def knobs(b: ModelBuilder, parent, xs, y, z, r=0.018, label="knob"):
    """Turning knobs on a front face: continuous joints the loader freezes."""
    for x in xs:
        k = b.articulated(label, "hinge", "continuous", (0, 0, 1), (x, y, z), 0.0, parent=parent, reversed_=False)
        b.add(k, cylinder((x, y, z + 0.012), r, 0.024), "dark")


def buttons(b: ModelBuilder, parent, xs, y, z, w=0.02):
    """Push buttons: small prismatic joints the loader freezes by label."""
    for x in xs:
        k = b.articulated("button", "slider", "prismatic", (0, 0, -1), (x, y, z), 0.004, parent=parent, reversed_=False)
        b.add(k, box((x - w / 2, y - w / 3, z), (x + w / 2, y + w / 3, z + 0.008)), "dark")


def plinth_or_feet(b: ModelBuilder, W, D, h):
    if h <= 0:
        return
    if b.rng.random() < 0.5:
        b.add(b.body, box((-W / 2 + 0.03, 0, -D / 2 + 0.03), (W / 2 - 0.03, h, D / 2 - 0.04)), "dark")
    else:
        r = 0.02
        for sx in (-1, 1):
            for sz in (-1, 1):
                b.add(b.body, cylinder((sx * (W / 2 - 0.05), h / 2, sz * (D / 2 - 0.05)), r, h, axis="y", sections=12), "dark")


# Categories ------------------------------------------------------------------

def make_storage(b: ModelBuilder) -> None:
    rng = b.rng
    _palette(b, str(rng.choice(["wood", "painted", "wood", "steel"])))
    n = int(rng.choice(np.arange(1, 15), p=_decreasing(14)))
    cols = int(np.clip(rng.integers(1, 5), int(np.ceil(n / 6)), min(4, n)))
    per_col = np.full(cols, n // cols)
    per_col[: n % cols] += 1
    rows = int(per_col.max())
    W = rng.uniform(0.45, 0.55) * cols + rng.uniform(0, 0.3)
    H = float(np.clip(0.25 * rows + rng.uniform(0.2, 0.8), 0.45, 2.1))
    D = rng.uniform(0.35, 0.6)
    base_h = rng.choice([0.0, 0.06, 0.1])
    plinth_or_feet(b, W, D, base_h)
    b.add(b.body, hollow_box((-W / 2, base_h, -D / 2), (W / 2, H, D / 2), T), "body")
    col_w = (W - 2 * T) / cols
    for c in range(cols):
        x0 = -W / 2 + T + c * col_w
        if c > 0:
            b.add(b.body, box((x0 - T / 2, base_h + T, -D / 2 + T), (x0 + T / 2, H - T, D / 2 - 0.002)), "body")
        k = int(per_col[c])
        heights = rng.dirichlet(np.full(k, 4.0)) * (H - base_h - 2 * T)
        y = base_h + T
        for r, h in enumerate(heights):
            y0, y1 = y, y + h
            if r > 0:
                sx0 = x0 + (T / 2 if c > 0 else 0.0)
                sx1 = x0 + col_w - (T / 2 if c < cols - 1 else 0.0)
                b.add(b.body, box((sx0, y0 - T / 2, -D / 2 + T), (sx1, y0 + T / 2, D / 2 - 0.004)), "body")
            fx0, fx1, fy0, fy1 = x0 + GAP, x0 + col_w - GAP, y0 + GAP, y1 - GAP
            if h < 0.35 and rng.random() < 0.8 or rng.random() < 0.3:
                drawer(b, (fx0, fx1, fy0, fy1), D / 2, D - 2 * T - 0.01)
            else:
                hinge = "left" if (c < cols / 2 if cols > 1 else rng.random() < 0.5) else "right"
                side_door(b, (fx0, fx1, fy0, fy1), D / 2, hinge, glass=bool(rng.random() < 0.15))
            y = y1


def _decreasing(n: int) -> np.ndarray:
    """Part counts: the smallest is the most frequent, as in the paper's table."""
    p = 1.0 / np.arange(1, n + 1) ** 0.6
    return p / p.sum()


def make_table(b: ModelBuilder) -> None:
    rng = b.rng
    _palette(b, str(rng.choice(["wood", "wood", "painted", "steel"])))
    n = int(rng.choice(np.arange(1, 10), p=_decreasing(9)))
    W, D, H = rng.uniform(0.8, 1.6), rng.uniform(0.5, 0.85), rng.uniform(0.65, 0.78)
    top_t = rng.uniform(0.025, 0.045)
    b.add(b.body, box((-W / 2, H - top_t, -D / 2), (W / 2, H, D / 2)), "body")
    apron = int(min(n, rng.integers(0, 5)))
    stack = n - apron
    if stack > 5:
        apron, stack = n - 5, 5
    if apron > 4:
        apron, stack = 4, n - 4
    ped_w = rng.uniform(0.35, 0.45) if stack else 0.0
    leg = 0.045
    y_ap = H - top_t - 0.14
    # legs (a pedestal replaces the right pair)
    for sx in ((-1, 1) if not stack else (-1,)):
        for sz in (-1, 1):
            x = sx * (W / 2 - leg)
            b.add(b.body, box((x - leg / 2, 0, sz * (D / 2 - leg) - leg / 2), (x + leg / 2, H - top_t, sz * (D / 2 - leg) + leg / 2)), "body")
    if stack:
        px0, px1 = W / 2 - ped_w, W / 2
        b.add(b.body, hollow_box((px0, 0.0, -D / 2 + 0.01), (px1, H - top_t, D / 2 - 0.02), T), "body")
        door = stack == 1 and rng.random() < 0.5
        hs = rng.dirichlet(np.full(stack, 5.0)) * (H - top_t - 2 * T)
        y = T
        for h in hs:
            if door:
                side_door(b, (px0 + GAP, px1 - GAP, y + GAP, y + h - GAP), D / 2 - 0.02, "right")
            else:
                drawer(b, (px0 + GAP, px1 - GAP, y + GAP, y + h - GAP), D / 2 - 0.02, D - 0.1)
            y += h
    if apron:
        ax0, ax1 = -W / 2 + leg, (W / 2 - ped_w if stack else W / 2 - leg)
        b.add(b.body, [box((ax0, y_ap, -D / 2 + 0.02), (ax1, y_ap + 0.012, D / 2 - 0.02)),
                       box((ax0, y_ap, -D / 2 + 0.02), (ax1, H - top_t, -D / 2 + 0.035))], "body")
        w = (ax1 - ax0) / apron
        for i in range(apron):
            drawer(b, (ax0 + i * w + GAP, ax0 + (i + 1) * w - GAP, y_ap + GAP, H - top_t - GAP), D / 2 - 0.02, D - 0.1)


def make_dishwasher(b: ModelBuilder) -> None:
    rng = b.rng
    _palette(b, str(rng.choice(["steel", "painted", "plastic"])))
    W, H, D = rng.uniform(0.45, 0.6), rng.uniform(0.8, 0.86), rng.uniform(0.55, 0.62)
    if rng.random() < 0.25:  # countertop model
        W, H, D = rng.uniform(0.5, 0.56), rng.uniform(0.43, 0.5), rng.uniform(0.45, 0.52)
    base_h = 0.08 if H > 0.6 else 0.02
    b.add(b.body, box((-W / 2 + 0.02, 0, -D / 2), (W / 2 - 0.02, base_h, D / 2 - 0.05)), "dark")
    b.add(b.body, hollow_box((-W / 2, base_h, -D / 2), (W / 2, H, D / 2), T), "body")
    b.add(b.body, box((-W / 2 + T, base_h + T, -D / 2 + T), (W / 2 - T, base_h + T + 0.01, D / 2 - 0.01)), "interior")
    top_rack_y = base_h + 0.6 * (H - base_h)
    _rack(b, b.body, (-W / 2 + T + 0.01, W / 2 - T - 0.01), top_rack_y, (-D / 2 + T + 0.01, D / 2 - 0.04))
    door_t = rng.uniform(0.04, 0.06)
    flap_door(b, (-W / 2, W / 2, base_h, H - 0.005), D / 2, t=door_t)
    if rng.random() < 0.5:
        rack = b.articulated("drawer", "slider", "prismatic", (0, 0, 1), (0, base_h + 0.1, D / 2 - 0.04),
                             float(rng.uniform(0.3, 0.45) * D))
        _rack(b, rack, (-W / 2 + T + 0.01, W / 2 - T - 0.01), base_h + 0.06, (-D / 2 + T + 0.02, D / 2 - 0.05))


def _rack(b: ModelBuilder, link, xs, y, zs, wire=0.005):
    (x0, x1), (z0, z1) = xs, zs
    bars = [box((x0, y, z), (x1, y + wire, z + wire)) for z in np.linspace(z0, z1 - wire, 7)]
    bars += [box((x, y, z0), (x + wire, y + 0.1, z1)) for x in (x0, x1 - wire)]
    bars += [box((x, y, z0), (x + wire, y + wire, z1)) for x in np.linspace(x0, x1 - wire, 6)[1:-1]]
    b.add(link, bars, "handle")


def make_trashcan(b: ModelBuilder) -> None:
    rng = b.rng
    _palette(b, str(rng.choice(["steel", "plastic", "plastic"])))
    W, H, D = rng.uniform(0.25, 0.45), rng.uniform(0.35, 0.75), rng.uniform(0.25, 0.4)
    cabinet = rng.random() < 0.3
    if cabinet:  # kitchen bin cabinet: a pull-out drawer under the lid
        b.add(b.body, hollow_box((-W / 2, 0, -D / 2), (W / 2, H, D / 2), T, open_face="front"), "body")
        drawer(b, (-W / 2 + GAP, W / 2 - GAP, 0.02, H * 0.6), D / 2, D - 0.06)
        b.add(b.body, box((-W / 2 + T, H * 0.6, D / 2 - T), (W / 2 - T, H - T, D / 2)), "body")
    else:
        b.add(b.body, hollow_box((-W / 2, 0, -D / 2), (W / 2, H, D / 2), 0.01, open_face="top"), "body")
        rim = frame(-W / 2 - 0.005, W / 2 + 0.005, -D / 2 - 0.005, D / 2 + 0.005, H - 0.03, H + 0.002, 0.015)
        b.add(b.body, [m.apply_transform(np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1.0]]))
                       for m in rim], "dark")
    if rng.random() < 0.5 and not cabinet:  # pedal bin
        b.add(b.body, box((-0.05, 0.01, D / 2), (0.05, 0.03, D / 2 + 0.06)), "dark")
    lid_t = rng.uniform(0.02, 0.05)
    lid = b.articulated("lid", "hinge", "revolute", (-1, 0, 0), (0, H, -D / 2), _revolute_upper(b))
    b.add(lid, box((-W / 2 - 0.005, H, -D / 2 - 0.005), (W / 2 + 0.005, H + lid_t, D / 2 + 0.005)), "front")
    if rng.random() < 0.5:
        b.add(lid, box((-0.06, H + lid_t, D / 2 - 0.05), (0.06, H + lid_t + 0.015, D / 2 - 0.01)), "dark")


def make_safe(b: ModelBuilder) -> None:
    rng = b.rng
    _palette(b, str(rng.choice(["steel", "painted"])))
    W, H, D = rng.uniform(0.35, 0.7), rng.uniform(0.3, 1.3), rng.uniform(0.35, 0.6)
    wall = rng.uniform(0.03, 0.06)
    b.add(b.body, hollow_box((-W / 2, 0.02, -D / 2), (W / 2, H, D / 2), wall), "body")
    plinth_or_feet(b, W, D, 0.02)
    if H > 0.6:
        b.add(b.body, box((-W / 2 + wall, H * 0.5, -D / 2 + wall), (W / 2 - wall, H * 0.5 + 0.015, D / 2 - wall - 0.01)), "interior")
    hinge = "right" if rng.random() < 0.6 else "left"
    door = side_door(b, (-W / 2 + GAP, W / 2 - GAP, 0.02 + GAP, H - GAP), D / 2, hinge, t=rng.uniform(0.04, 0.07), handle=False)
    t_door = max(m.bounds[1][2] for m, _ in door.pieces)
    cx = -W / 4 if hinge == "right" else W / 4
    dial = b.articulated("knob", "hinge", "continuous", (0, 0, 1), (cx, H * 0.6, t_door), 0.0, parent=door, reversed_=False)
    b.add(dial, cylinder((cx, H * 0.6, t_door + 0.01), rng.uniform(0.03, 0.05), 0.02), "dark")
    b.add(door, bar_handle((cx, H * 0.4, t_door), 0.12, "x"), "handle")


def make_oven(b: ModelBuilder) -> None:
    rng = b.rng
    _palette(b, str(rng.choice(["steel", "painted", "plastic"])))
    n = int(rng.choice([1, 2, 3], p=[0.6, 0.25, 0.15]))
    W, D = rng.uniform(0.5, 0.8), rng.uniform(0.45, 0.65)
    H = rng.uniform(0.35, 0.6) if n == 1 and rng.random() < 0.4 else rng.uniform(0.8, 0.95)
    panel_h = 0.1
    b.add(b.body, hollow_box((-W / 2, 0, -D / 2), (W / 2, H, D / 2), T), "body")
    # fronts overlap the carcass a little: edge-only contact would make the union non-manifold
    b.add(b.body, box((-W / 2 + T / 2, H - panel_h, D / 2 - T / 2), (W / 2 - T / 2, H - T / 2, D / 2 + 0.01)), "dark")
    knobs(b, b.body, np.linspace(-W / 3, W / 3, int(rng.integers(2, 6))), H - panel_h / 2, D / 2 + 0.01)
    span = H - panel_h - 0.01
    heights = {1: [1.0], 2: [0.5, 0.5], 3: [0.42, 0.42, 0.16]}[n]
    y = 0.01
    for k, frac in enumerate(reversed(heights)):
        h = frac * span
        if k > 0:
            b.add(b.body, box((-W / 2 + T, y - T / 2, -D / 2 + T), (W / 2 - T, y + T / 2, D / 2 - 0.002)), "body")
        small = n == 3 and k == 0
        flap_door(b, (-W / 2 + GAP, W / 2 - GAP, y + GAP, y + h - GAP), D / 2, t=0.03, window=not small, label="door")
        if not small:
            b.add(b.body, box((-W / 2 + T + 0.02, y + 0.3 * h, -D / 2 + T), (W / 2 - T - 0.02, y + 0.3 * h + 0.008, D / 2 - 0.05)), "handle")
        y += h


def make_microwave(b: ModelBuilder) -> None:
    rng = b.rng
    _palette(b, str(rng.choice(["steel", "painted", "plastic"])))
    W, H, D = rng.uniform(0.42, 0.6), rng.uniform(0.26, 0.36), rng.uniform(0.32, 0.45)
    with_drawer = rng.random() < 0.3
    y0 = 0.0
    if with_drawer:  # a microwave over a drawer base
        dh = rng.uniform(0.12, 0.2)
        b.add(b.body, hollow_box((-W / 2, 0, -D / 2), (W / 2, dh, D / 2), T), "body")
        drawer(b, (-W / 2 + GAP, W / 2 - GAP, GAP, dh - GAP), D / 2, D - 0.05)
        y0 = dh
    panel = rng.uniform(0.1, 0.14)
    b.add(b.body, hollow_box((-W / 2, y0, -D / 2), (W / 2, y0 + H, D / 2), T), "body")
    b.add(b.body, box((W / 2 - panel, y0 + T, -D / 2 + T), (W / 2 - panel + T, y0 + H - T, D / 2 - 0.005)), "body")
    b.add(b.body, box((W / 2 - panel, y0 + T / 2, D / 2 - T / 2), (W / 2 - T / 2, y0 + H - T / 2, D / 2 + 0.004)), "dark")
    buttons(b, b.body, np.linspace(W / 2 - panel + 0.03, W / 2 - 0.03, 2), y0 + H * 0.6, D / 2)
    tray = b.articulated("rotation_tray", "hinge", "continuous", (0, 1, 0), (-panel / 2, y0 + T, 0.0), 0.0,
                         reversed_=False)
    b.add(tray, cylinder((-panel / 2, y0 + T + 0.005, 0.0), 0.4 * min(W - panel, D), 0.008, axis="y"), "glass")
    side_door(b, (-W / 2 + GAP, W / 2 - panel - GAP, y0 + GAP, y0 + H - GAP), D / 2, "left", t=0.025, glass=True, handle=rng.random() < 0.5)


def make_refrigerator(b: ModelBuilder) -> None:
    rng = b.rng
    _palette(b, str(rng.choice(["steel", "painted", "plastic"])))
    layout = str(rng.choice(["single", "top_freezer", "side_by_side", "french"], p=[0.3, 0.3, 0.2, 0.2]))
    W = rng.uniform(0.55, 0.7) if layout in ("single", "top_freezer") else rng.uniform(0.8, 0.92)
    H, D = (rng.uniform(0.85, 1.2) if layout == "single" and rng.random() < 0.4 else rng.uniform(1.6, 1.85)), rng.uniform(0.6, 0.72)
    base_h = 0.04
    plinth_or_feet(b, W, D, base_h)
    b.add(b.body, hollow_box((-W / 2, base_h, -D / 2), (W / 2, H, D / 2), 0.03), "body")
    for fy in np.linspace(base_h + 0.3, H - 0.3, 3):
        b.add(b.body, box((-W / 2 + 0.03, fy, -D / 2 + 0.03), (W / 2 - 0.03, fy + 0.006, D / 2 - 0.06)), "glass")
    inner = (-W / 2 + 0.03, W / 2 - 0.03)
    t = rng.uniform(0.04, 0.06)
    z = D / 2
    left_hinge = rng.random() < 0.5
    if layout == "single":
        side_door(b, (-W / 2, W / 2, base_h, H), z, "left" if left_hinge else "right", t=t)
    elif layout == "top_freezer":
        ys = base_h + 0.7 * (H - base_h)
        b.add(b.body, box((inner[0], ys - 0.015, -D / 2 + 0.03), (inner[1], ys + 0.015, D / 2 - 0.002)), "body")
        side_door(b, (-W / 2, W / 2, base_h, ys - GAP), z, "left" if left_hinge else "right", t=t)
        side_door(b, (-W / 2, W / 2, ys + GAP, H), z, "left" if left_hinge else "right", t=t)
    elif layout == "side_by_side":
        split = rng.uniform(-0.08, 0.0) * W
        b.add(b.body, box((split - 0.015, base_h + 0.03, -D / 2 + 0.03), (split + 0.015, H - 0.03, D / 2 - 0.002)), "body")
        side_door(b, (-W / 2, split - GAP, base_h, H), z, "left", t=t)
        side_door(b, (split + GAP, W / 2, base_h, H), z, "right", t=t)
    else:
        ys = base_h + 0.32 * (H - base_h)
        b.add(b.body, box((inner[0], ys - 0.015, -D / 2 + 0.03), (inner[1], ys + 0.015, D / 2 - 0.002)), "body")
        side_door(b, (-W / 2, -GAP, ys + GAP, H), z, "left", t=t)
        side_door(b, (GAP, W / 2, ys + GAP, H), z, "right", t=t)
        side_door(b, (-W / 2, W / 2, base_h, ys - GAP), z, "left" if left_hinge else "right", t=t)


def make_washing_machine(b: ModelBuilder) -> None:
    rng = b.rng
    _palette(b, str(rng.choice(["plastic", "painted", "steel"])))
    W, H, D = rng.uniform(0.58, 0.62), rng.uniform(0.82, 0.88), rng.uniform(0.5, 0.62)
    r = rng.uniform(0.2, 0.24) * W / 0.6
    cy = H * rng.uniform(0.45, 0.52)
    panel_y = H - 0.12
    # body: back, sides, top, bottom, and a front plate with a square opening around the drum
    b.add(b.body, hollow_box((-W / 2, 0, -D / 2), (W / 2, H, D / 2 - T), T), "body")
    zf = D / 2 - T
    b.add(b.body, [box((-W / 2, 0, zf), (W / 2, cy - r, D / 2)), box((-W / 2, cy + r, zf), (W / 2, H, D / 2)),
                   box((-W / 2, cy - r, zf), (-r, cy + r, D / 2)), box((r, cy - r, zf), (W / 2, cy + r, D / 2))], "body")
    b.add(b.body, ring((0, cy, 0.0), r * 0.95, r, D - 0.1, sections=24), "handle")
    b.add(b.body, box((-W / 2 + 0.01, panel_y, D / 2), (W / 2 - 0.01, H - 0.01, D / 2 + 0.005)), "dark")
    knobs(b, b.body, [W / 2 - 0.1], (panel_y + H) / 2, D / 2 + 0.005, r=0.03)
    buttons(b, b.body, np.linspace(-W / 2 + 0.06, -0.05, int(rng.integers(2, 6))), (panel_y + H) / 2, D / 2 + 0.005)
    ro = r * rng.uniform(1.08, 1.2)
    hinge_x = -ro
    door = b.articulated("door", "hinge", "revolute", (0, -1, 0), (hinge_x, cy, D / 2), _revolute_upper(b))
    b.add(door, ring((0.0, cy, D / 2 + 0.025), ro * 0.75, ro, 0.05, sections=32), "front")
    b.add(door, cylinder((0, cy, D / 2 + 0.02), ro * 0.78, 0.02), "glass")
    b.add(door, box((ro * 0.85, cy - 0.04, D / 2 + 0.04), (ro * 1.02, cy + 0.04, D / 2 + 0.065)), "dark")


def make_box(b: ModelBuilder) -> None:
    rng = b.rng
    style = str(rng.choice(["wood", "plastic", "painted"]))
    _palette(b, style)
    n = int(rng.choice([1, 2, 4, 1, 2, 3]))
    W, H, D = rng.uniform(0.2, 0.55), rng.uniform(0.12, 0.4), rng.uniform(0.2, 0.45)
    t = rng.uniform(0.006, 0.015)
    b.add(b.body, hollow_box((-W / 2, 0, -D / 2), (W / 2, H, D / 2), t, open_face="top"), "body")
    if n == 1:
        lid = b.articulated("lid", "hinge", "revolute", (-1, 0, 0), (0, H, -D / 2), _revolute_upper(b))
        b.add(lid, box((-W / 2, H, -D / 2), (W / 2, H + t, D / 2)), "front")
        return
    flaps = {2: ["left", "right"], 3: ["back", "left", "right"], 4: ["back", "front", "left", "right"]}[n]
    for side in flaps:
        if side in ("left", "right"):
            depth = W / 2 - 0.002 if "back" not in flaps else W / 2 - 0.002
            sx = -1 if side == "left" else 1
            axis = (0, 0, 1) if side == "left" else (0, 0, -1)
            f = b.articulated("lid", "hinge", "revolute", axis, (sx * W / 2, H, 0), _revolute_upper(b))
            x0, x1 = sorted((sx * W / 2, sx * (W / 2 - depth)))
            b.add(f, box((x0, H, -D / 2), (x1, H + t, D / 2)), "front")
        else:
            sz = -1 if side == "back" else 1
            axis = (-1, 0, 0) if side == "back" else (1, 0, 0)
            f = b.articulated("lid", "hinge", "revolute", axis, (0, H + t, sz * D / 2), _revolute_upper(b))
            z0, z1 = sorted((sz * D / 2, sz * (D / 2 - D / 2 + 0.002)))
            b.add(f, box((-W / 2, H + t, z0), (W / 2, H + 2 * t, z1)), "front")


MAKERS = {
    "dishwasher": make_dishwasher,
    "trashcan": make_trashcan,
    "safe": make_safe,
    "oven": make_oven,
    "storage": make_storage,
    "table": make_table,
    "microwave": make_microwave,
    "refrigerator": make_refrigerator,
    "washing_machine": make_washing_machine,
    "box": make_box,
}
