"""Inference: query oversampling and kinematics-aware part fusion, instance grouping, part meshes.

In: a trained model and one frame's sample (data.FrameDataset without augmentation). Out:
parts in the frame's camera frame (dicts as kpf.py's proposals, plus ``instance``,
``category``, and ``mesh``: a trimesh in the part's normalized box space).

With ``infer.fusion`` (the paper's full method) the decoder runs N_Q times on queries placed
by furthest point sampling from random starts (the encoder once), each run is reduced by box
NMS, the objectness threshold and kIoU NMS, and the union goes through PF-kIoU. Without it,
one run of the training N_q (128) queries and box NMS ("w/o QO, PF, kIoU" of the paper's
ablation, Table 3).
"""
from __future__ import annotations

import numpy as np
import torch

from .config import CATEGORIES, RefConfig
from .kpf import group_instances, kinematics_aware_fusion, nms

LOGIT_OF = lambda p: float(np.log(p / (1 - p)))  # noqa: E731


def proposals(parts: dict, b: int) -> list[dict]:
    """The queries of frame b as proposal dicts (numpy)."""
    get = {k: v[b].detach().float().cpu().numpy() for k, v in parts.items() if torch.is_tensor(v) and v.dim() >= 2}
    type_prob, cat = get["type_prob"], get["category_logits"]
    cat_prob = np.exp(cat - cat.max(-1, keepdims=True))
    cat_prob /= cat_prob.sum(-1, keepdims=True)
    out = []
    for q in range(type_prob.shape[0]):
        t = int(np.argmax(type_prob[q, :3]))
        rev = t == 1
        out.append({"score": float(1 - type_prob[q, 3]), "center": get["center"][q], "rotation": get["rotation"][q],
                    "size": get["size"][q], "type": t, "type_prob": type_prob[q], "axis": get["axis"][q],
                    "origin": get["origin"][q] if rev else get["center"][q],
                    "state": float(get["rev_state"][q] if rev else get["pris_state"][q] if t == 2 else 0.0),
                    "state_max": float(get["rev_max"][q] if rev else get["pris_max"][q] if t == 2 else 0.0),
                    "category_prob": cat_prob[q], "shape": get["shape"][q], "embed": get["embed"][q]})
    return out


@torch.no_grad()
def detect(model, batch: dict, cfg: RefConfig, generator: torch.Generator | None = None, fusion: bool | None = None,
           raw: list | None = None):
    """Fused parts of the single frame in ``batch`` (its centred frame); ``raw``, where given,
    receives every query of every run before any threshold, NMS or fusion (eval's proposal recall)."""
    ic = cfg.infer
    fusion = ic.fusion if fusion is None else fusion
    enc = model.encode(batch["xyz"], batch["features"])
    M = enc["xyz"].shape[1]
    if not fusion:  # the paper's baseline "w/o QO, PF, kIoU": one run of the training N_q
        queries = cfg.model.queries
        queried = proposals(model.decode(enc, queries, last_only=True)["parts"], 0)
        if raw is not None:
            raw.extend(queried)
        props = [p for p in queried if p["score"] > ic.objectness_threshold]
        props = nms(props, "box", ic.iou_threshold)  # the same as thresholding after NMS
    else:
        runs = []
        for _ in range(ic.runs):
            start = torch.randint(0, M, (1,), generator=generator).to(enc["xyz"].device)
            runs.append(proposals(model.decode(enc, ic.queries, start, last_only=True)["parts"], 0))
            if raw is not None:
                raw.extend(runs[-1])
        props = kinematics_aware_fusion(runs, ic)
    tau_z = ic.group_threshold or 2 * cfg.loss.embed_margin
    groups = group_instances(props, tau_z)
    for g in set(groups):
        members = [p for p, k in zip(props, groups) if k == g]
        best = max(members, key=lambda p: p["category_prob"].max())  # the most confident part decides
        for p in members:
            p["instance"] = g + 1
            p["category"] = CATEGORIES[int(np.argmax(best["category_prob"]))]
    return props


# Grid points a decoder call: on a CPU a chunk's activations are 1 MB a layer (4,096 x 64 floats)
# for a GPU chunk's 16, and the same logits come 1.2 to 1.9 times as fast (python -m benchmarks model)
DECODE_CHUNK_CPU = 4096
DECODE_CHUNK_GPU = 65536


def decode_grid(shape, planes: dict, points: torch.Tensor, h: torch.Tensor, chunk: int) -> torch.Tensor:
    """One part's occupancy logits (T,) at ``points`` (T, 3; on any device), ``chunk`` points a
    decoder call on the device of ``h`` and the planes."""
    dev = h.device
    return torch.cat([shape.decode(planes, q[None].to(dev), h)[0] for q in points.split(chunk)])


@torch.no_grad()
def part_meshes(model, batch: dict, parts: list[dict], cfg: RefConfig, generator=None) -> None:
    """Each part's mesh (normalized box space): the occupancy decoder on a grid, marching cubes
    at the iso level (0.3775 = sigmoid(-0.5)), quadric decimation to ``part_faces``."""
    ic = cfg.infer
    if not parts:
        return
    n = ic.mesh_resolution
    g = (np.arange(n) + 0.5) / n - 0.5
    grid = torch.as_tensor(np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3), dtype=torch.float32)
    dev = batch["xyz"].device
    chunk = DECODE_CHUNK_CPU if dev.type == "cpu" else DECODE_CHUNK_GPU
    for p in parts:
        c = torch.as_tensor(p["center"], dtype=torch.float32, device=dev)[None]
        R = torch.as_tensor(p["rotation"], dtype=torch.float32, device=dev)[None]
        s = torch.as_tensor(p["size"], dtype=torch.float32, device=dev)[None]
        pts, valid = model.part_points(batch["xyz"], torch.zeros(1, dtype=torch.long, device=dev), c, R, s,
                                       cfg.data.shape_points, generator)
        planes = model.shape.encode(pts, valid)
        h = torch.as_tensor(p["shape"], dtype=torch.float32, device=dev)[None]
        logits = decode_grid(model.shape, planes, grid, h, chunk)
        mesh = field_mesh(logits.cpu().numpy().reshape(n, n, n), LOGIT_OF(ic.iso_level))
        p["mesh"] = None if mesh is None else decimate(mesh, ic.part_faces)


def field_mesh(field: np.ndarray, level: float):
    """The closed surface where an (n, n, n) field over the cell centres of the unit cube about 0
    crosses ``level`` (above: inside), outward; None where it does not cross. Padding the grid
    with its minimum closes the surface at the cube's faces."""
    import trimesh
    from skimage.measure import marching_cubes

    n = field.shape[0]
    if field.max() <= level or field.min() >= level:
        return None
    verts, faces, _, _ = marching_cubes(np.pad(field, 1, constant_values=field.min()), level=level,
                                        spacing=(1 / n,) * 3)
    # padded index i sits at (i - 1 + 0.5) / n - 0.5
    mesh = trimesh.Trimesh(verts - 0.5 - 0.5 / n, faces[:, ::-1], process=True)
    if mesh.volume < 0:  # a closed surface turned inwards (``is_volume`` is False for one: never a test of it)
        mesh.invert()
    return mesh


def decimate(mesh, faces: int):
    """Quadric decimation of a predicted part to at most ``faces`` faces, through pymeshlab's
    topology-preserving edge collapse: it must stay a closed volume, whose inside the volumetric
    IoU tests (eval decimates an instance's union, only sampled on its surface, with
    fast-simplification's, a tenth of the time)."""
    import trimesh

    if len(mesh.faces) <= faces:
        return mesh
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.faces))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(faces), preservetopology=True, planarquadric=True)
    m = ms.current_mesh()
    return trimesh.Trimesh(m.vertex_matrix(), m.face_matrix(), process=True)


def to_camera(parts: list[dict], offset: np.ndarray) -> list[dict]:
    """Parts from the sample's zero-centred frame back to the camera frame (no augmentation
    at test time: the map is the translation by the cloud's centroid)."""
    out = []
    for p in parts:
        q = dict(p)
        q["center"] = np.asarray(p["center"]) + offset
        q["origin"] = np.asarray(p["origin"]) + offset
        out.append(q)
    return out
