"""Later joint states of a scene (config ``states``): the same room, instances, cameras and
appearance, each articulated part moved again.

In: the instances of a scene at state 0 (today's sampled state), the count K and a random
stream. Out: K - 1 ``StateSpec`` (joint states by part, per-camera visibility filled in later);
``scene_at_state`` turns a SceneSpec into the SceneSpec of one state, so that rendering,
export and checks of a state are those of a one-state scene. State 0 is the scene itself, so
K = 1 changes nothing.

Rules of a later state, those of state 0: each state in [0, state_max] (the revolute limit and
the floor check are in state_max), no two articulated parts of an instance interpenetrating
(``parts_collide``), and the floor footprint used for placement covers every state
(``reach``), so no instance meets another in any state. Every instance with an articulated part
moves at least one of them, by at least ``MIN_CHANGE`` of its range.
"""
from __future__ import annotations

import copy

import numpy as np

from ..articulation.instance import InstanceSpec, parts_collide
from ..config import AugmentConfig
from .spec import SceneSpec, StateSpec

MIN_CHANGE = 0.1  # a moved part's state changes by at least this share of its range
MOVE_PROBABILITY = 0.5  # each other articulated part of a moving instance moves with this chance


def part_key(inst_id: int, part_index: int) -> str:
    return f"{inst_id}/{part_index}"


def _moved(state: float, smax: float, rng: np.random.Generator) -> float:
    """A new state in [0, smax] at least MIN_CHANGE * smax from ``state``, uniform over that set."""
    gap = MIN_CHANGE * smax
    below, above = max(0.0, state - gap), max(0.0, smax - (state + gap))
    u = rng.uniform(0.0, below + above)
    return float(u if u < below else state + gap + (u - below))


def _next_states(inst: InstanceSpec, prev: dict[int, float], rng: np.random.Generator,
                 cfg: AugmentConfig) -> dict[int, float]:
    """One later state of an instance (part index -> state): one articulated part drawn to move
    always moves, each other with MOVE_PROBABILITY; drawn again while two parts interpenetrate,
    the second half of ``state_tries`` with that part alone. An instance no draw can move
    without a collision keeps its state (rare: every pair of its parts is checked)."""
    movable = [p for p in inst.parts if p.state_max > 0]
    if not movable:
        return dict(prev)
    trial = copy.deepcopy(inst)
    first = movable[int(rng.integers(len(movable)))]
    for t in range(cfg.state_tries):
        alone = t >= (cfg.state_tries + 1) // 2
        nxt = dict(prev)
        for p in movable:
            if p is first or (not alone and rng.random() < MOVE_PROBABILITY):
                nxt[p.index] = _moved(prev[p.index], p.state_max, rng)
        for p in trial.parts:
            p.state = nxt[p.index]
        if len(movable) < 2 or not parts_collide(trial, cfg.max_part_overlap):
            return nxt
    return dict(prev)


def sample_states(instances: list[InstanceSpec], count: int, rng: np.random.Generator,
                  cfg: AugmentConfig) -> list[StateSpec]:
    """States 1 .. count - 1 of the instances (state 0 is theirs as sampled)."""
    out = []
    prev = {i.id: {p.index: p.state for p in i.parts} for i in instances}
    for _ in range(1, count):
        cur = {i.id: _next_states(i, prev[i.id], rng, cfg) for i in instances}
        out.append(StateSpec({part_key(iid, k): s for iid, d in cur.items() for k, s in d.items()}))
        prev = cur
    return out


def reach(instances: list[InstanceSpec], states: list[StateSpec]) -> list[InstanceSpec]:
    """Copies of the instances with each part at its widest state over all states: their sweep
    from closed covers every state's, so placement on them keeps instances apart in each."""
    if not states:
        return instances
    out = copy.deepcopy(instances)
    for inst in out:
        for p in inst.parts:
            p.state = max([p.state] + [s.joints[part_key(inst.id, p.index)] for s in states])
    return out


def scene_at_state(spec: SceneSpec, k: int) -> SceneSpec:
    """The scene at state ``k`` (0: itself): parts at that state's joint states, cameras named
    as that state's frames (layout.frame_name) with that state's visibility."""
    if k == 0:
        return spec
    from ..layout import frame_name

    st = spec.states[k - 1]
    out = copy.copy(spec)
    out.instances = copy.deepcopy(spec.instances)
    for inst in out.instances:
        for p in inst.parts:
            p.state = st.joints[part_key(inst.id, p.index)]
    out.cameras = [copy.copy(c) for c in spec.cameras]
    for c in out.cameras:
        c.visibility = st.visibility.get(c.id, {})
        c.id = frame_name(c.id, k)
    out.states = []
    return out


def part_motions(spec: SceneSpec, k: int) -> dict[int, np.ndarray]:
    """World-frame rigid transform of every part (scene-wide part id) from state ``k`` to k + 1:
    a point of the part at state k goes to ``T @ x`` at state k + 1."""
    a, b = scene_at_state(spec, k), scene_at_state(spec, k + 1)
    ids = spec.part_ids()
    out = {}
    for ia, ib in zip(a.instances, b.instances):
        W = ia.world_from_object()
        for pa, pb in zip(ia.parts, ib.parts):
            out[ids[(ia.id, pa.index)]] = W @ pb.motion() @ np.linalg.inv(pa.motion()) @ np.linalg.inv(W)
    return out
