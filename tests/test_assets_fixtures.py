"""Real PartNet-Mobility models load exactly as SAPIEN reads them."""
import json
import os
import shutil

import numpy as np
import pytest

from datagen.assets.kinematics import Kinematics
from datagen.assets.loader import load_model
from datagen.assets.model import AssetError
from datagen.geometry import joint_motion, transform_points

from conftest import FIXTURES, needs_fixtures

# Part lists after SPEC.md section 2 (buttons, knobs, wheels, turntables and trays frozen;
# joints the fixtures' URDFs already fix stay fixed).
EXPECTED = {
    "100189": ("box", [("base", "fixed"), ("rotation_lid", "revolute")]),
    "101564": ("safe", [("base", "fixed"), ("door", "revolute")]),
    "102155": ("trashcan", [("base", "fixed"), ("lid", "revolute")]),
    "103480": ("washing_machine", [("base", "fixed"), ("door", "revolute")]),
    "11178": ("refrigerator", [("base", "fixed"), ("door", "revolute")]),
    "11700": ("dishwasher", [("base", "fixed"), ("rotation_door", "revolute")]),
    "20279": ("table", [("base", "fixed"), ("drawer", "prismatic")]),
    "7119": ("microwave", [("base", "fixed"), ("door", "revolute")]),
    "7201": ("oven", [("base", "fixed"), ("door", "revolute")]),
}

pytestmark = needs_fixtures


@pytest.mark.parametrize("mid", sorted(EXPECTED))
def test_fixture_part_lists(fixture_models, mid):
    m = fixture_models[mid]
    cat, parts = EXPECTED[mid]
    assert m.category == cat
    assert [(p.name, p.joint.type) for p in m.parts] == parts
    assert m.model_id == f"pm-{mid}"


@pytest.mark.parametrize("mid", sorted(EXPECTED))
def test_canonical_frame(fixture_models, mid):
    """Up y, bottom on y=0, centred in x and z, and the articulated parts on the front (+z) side."""
    m = fixture_models[mid]
    b = m.bounds()
    assert b[0][1] == pytest.approx(0.0, abs=1e-6)
    assert (b[0][0] + b[1][0]) / 2 == pytest.approx(0.0, abs=1e-6)
    assert (b[0][2] + b[1][2]) / 2 == pytest.approx(0.0, abs=1e-6)
    base = m.parts[0].bounds()
    for p in m.articulated:
        pb = p.bounds()
        if m.category in ("box", "trashcan"):  # lids on top, hinged at the back, opening towards the front
            assert pb.mean(0)[1] > base.mean(0)[1]
            assert p.joint.origin[2] < 0
            opened = transform_points(joint_motion("revolute", p.joint.axis, p.joint.origin, 0.5), pb.mean(0)[None])[0]
            assert opened[1] > pb.mean(0)[1]
        else:  # doors and drawers sit on the front face and move forward when opened
            assert pb[1][2] > base.mean(0)[2] + 0.25 * (base[1][2] - base[0][2])
            opened = transform_points(joint_motion(p.joint.type, p.joint.axis, p.joint.origin, 0.3), pb.mean(0)[None])[0]
            assert opened[2] > pb.mean(0)[2]


@pytest.mark.parametrize("mid", sorted(EXPECTED))
def test_annotated_joint_matches_sapien_forward_kinematics(fixture_models, mid):
    """Moving a part by d along its annotated joint lands where SAPIEN puts the URDF links."""
    m = fixture_models[mid]
    kin = Kinematics(FIXTURES / mid / "mobility.urdf")
    rest = {}
    for j in kin.art.get_active_joints():
        lo, hi = kin.limits(j.child_link.name)
        rest[j.child_link.name] = float(np.clip(0.0, lo, hi)) if np.isfinite(lo) and np.isfinite(hi) else 0.0
    closed = dict(rest)
    for p in m.articulated:
        closed[p.links[0]] = p.joint.q_closed
    kin.set(closed)
    base_from_link0 = {n: kin.link_pose(n) for n in kin.links}
    # object_from_base: any base-part visual relates the two frames
    v0 = m.parts[0].visuals[0]
    for p in m.articulated:
        for d in (0.1, 0.5, 0.9 * min(p.joint.range, np.pi)):
            q = dict(closed)
            q[p.links[0]] = p.joint.q_closed + p.joint.sign * d
            kin.set(q)
            M = joint_motion(p.joint.type, p.joint.axis, p.joint.origin, d)
            for vis in p.visuals:
                object_from_base = vis.object_from_mesh @ np.linalg.inv(
                    base_from_link0[vis.link] @ _link_from_mesh(m, vis))
                expected = object_from_base @ kin.link_pose(vis.link) @ _link_from_mesh(m, vis)
                got = M @ vis.object_from_mesh
                assert np.abs(got - expected).max() < 1e-5, (mid, p.name, d)
        kin.set(closed)
    assert v0 is not None


def _link_from_mesh(model, visual):
    """link_from_mesh from the URDF through yourdfpy, independent of our loader's chain."""
    import yourdfpy

    robot = yourdfpy.URDF.load(str(FIXTURES / model.model_id[3:] / "mobility.urdf"), build_scene_graph=False,
                               load_meshes=False).robot
    for link in robot.links:
        if link.name == visual.link:
            for v in link.visuals:
                # abspath, not resolve: the loader keeps a symlinked ../shared as it is given
                if os.path.abspath(FIXTURES / model.model_id[3:] / v.geometry.mesh.filename) == visual.mesh:
                    return np.asarray(v.origin)
    raise KeyError(visual.mesh)


def test_frozen_joints_by_label_and_continuous(tmp_path):
    """The fixtures' URDFs fix their buttons already; with them as real sliders the rules freeze them."""
    src = FIXTURES / "101564"
    dst = tmp_path / "101564"
    shutil.copytree(src, dst)
    text = (dst / "mobility.urdf").read_text().replace('type="fixed">\n\t\t<origin xyz="-0.53', 'type="prismatic">\n\t\t<origin xyz="-0.53')
    (dst / "mobility.urdf").write_text(text)
    m = load_model(dst)
    assert [p.name for p in m.parts] == ["base", "door"]
    assert len(m.frozen) == 12 and {f["reason"] for f in m.frozen} == {"below an articulated part"}
    assert {f["into"] for f in m.frozen} == {"link_13"}
    assert set(m.parts[1].links) == {"link_13"} | {f"link_{k}" for k in range(12)}


def test_closed_state_is_detected_for_a_drawer_modelled_open(fixture_models):
    """20279's drawer rests 0.188 m out in its mesh; the loader closes it at the lower limit."""
    p = fixture_models["20279"].parts[1]
    assert p.joint.q_closed == pytest.approx(-0.188, abs=1e-6)
    assert p.joint.range == pytest.approx(0.388, abs=1e-6)
    base = fixture_models["20279"].parts[0].bounds()
    assert p.bounds()[1][2] <= base[1][2] + 1e-6


def _broken(tmp_path, mid, edit):
    d = tmp_path / mid
    shutil.copytree(FIXTURES / mid, d)
    edit(d)
    return d


@pytest.mark.parametrize("what, edit, message", [
    ("malformed URDF", lambda d: (d / "mobility.urdf").write_text("<robot><link name='x'>"), "malformed URDF"),
    ("missing mesh", lambda d: (d / "textured_objs" / "new-4.obj").unlink(), "new-4.obj' is missing"),
    ("unreadable mesh", lambda d: (d / "textured_objs" / "new-4.obj").write_bytes(b"\x00\xff garbage"), "new-4.obj"),
    ("zero axis", lambda d: (d / "mobility.urdf").write_text((d / "mobility.urdf").read_text().replace('<axis xyz="1 0 0"/>', '<axis xyz="0 0 0"/>')), "axis is zero"),
    ("no model_cat", lambda d: (d / "meta.json").write_text("{}"), "model_cat"),
    ("meta.json not UTF-8", lambda d: (d / "meta.json").write_bytes(b'{"model_cat": "Caf\xe9"}'), "meta.json: not UTF-8"),
    ("meta.json a list", lambda d: (d / "meta.json").write_text("[]"), "meta.json: expected a JSON object"),
    ("semantics not UTF-8", lambda d: (d / "semantics.txt").write_bytes(b"link_0 hinge d\xf6r\n"), "semantics.txt: not UTF-8"),
    ("URDF not UTF-8", lambda d: (d / "mobility.urdf").write_bytes(b"<robot name='\xff'><link name='x'/></robot>"), "mobility.urdf"),
    ("link without geometry", lambda d: (d / "mobility.urdf").write_text(_strip_visuals((d / "mobility.urdf").read_text(), "link_0")), "no visual geometry"),
])
def test_bad_input_messages_name_model_and_problem(tmp_path, what, edit, message):
    d = _broken(tmp_path, "11700", edit)
    with pytest.raises(AssetError) as e:
        load_model(d)
    assert message in str(e.value), str(e.value)
    assert "11700" in str(e.value)


def _strip_visuals(text: str, link: str) -> str:
    import re

    start = text.index(f'<link name="{link}">')
    end = text.index("</link>", start)
    body = re.sub(r"<visual.*?</visual>", "", text[start:end], flags=re.S)
    return text[:start] + body + text[end:]


def test_zero_size_part(tmp_path):
    def flatten(d):
        obj = d / "textured_objs" / "new-4.obj"
        lines = []
        for line in obj.read_text().splitlines():
            if line.startswith("v "):
                x, y, z = map(float, line.split()[1:4])
                line = f"v 0 {y} {z}"
            lines.append(line)
        obj.write_text("\n".join(lines))
        obj2 = d / "textured_objs" / "new-2.obj"
        obj2.write_text("\n".join(lines))
    d = _broken(tmp_path, "11700", flatten)
    with pytest.raises(AssetError, match="zero size"):
        load_model(d)


def test_indexing_skips_and_reports_bad_models(tmp_path):
    from datagen.assets.manifest import index_models

    root = tmp_path / "pm"
    for mid in ("11700", "7119", "20279"):
        shutil.copytree(FIXTURES / mid, root / mid)
    (root / "7119" / "mobility.urdf").write_text("<robot>")
    meta = json.loads((root / "20279" / "meta.json").read_text())
    meta["model_cat"] = "Chair"
    (root / "20279" / "meta.json").write_text(json.dumps(meta))
    man = index_models(root, "partnet")
    assert [m.id for m in man.models] == ["pm-11700"]
    skipped = {s["path"]: s for s in man.skipped}
    assert skipped["7119"]["kind"] == "error" and "malformed URDF" in skipped["7119"]["reason"]
    assert skipped["20279"]["kind"] == "category" and "Chair" in skipped["20279"]["reason"]
