"""Training labels stay with their points, and the detector and the segmentation model share one foreground."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted((REPO / "configs" / "model").glob("*.yaml"))


def _frames(root, cfg, train):
    from datagen.io import Dataset
    from refmodel.data import FrameDataset

    d = Dataset(root)
    refs = d.frames("trainval") + d.frames("test")
    assert len(refs) >= 6
    return FrameDataset(root, "trainval", cfg, train=train, refs=refs)


@pytest.mark.heavy
@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_augmentation_keeps_labels_with_their_points(tiny_dataset, path):
    """Under each shipped model config's own training augmentation (Dex-Net depth factor and
    noise, mask noise, rotation, scale, colour), over 4 epochs of every frame, at least 99% of the
    visible parts have at least half their lifted points inside their own target box; at test time too."""
    from refmodel import alignment
    from refmodel.config import load_ref_config, with_overrides

    cfg = load_ref_config(path)
    assert cfg.data.augment.depth_noise  # the augmentation that used to move the points alone
    trained = alignment.check(_frames(tiny_dataset, cfg, True), epochs=4)
    tested = alignment.check(_frames(tiny_dataset, with_overrides(cfg, ["data.mask=gt"]), False), epochs=1)
    assert trained.parts >= 50 and tested.parts >= 10
    assert trained.share >= 0.99, str(trained)
    assert tested.share >= 0.99, str(tested)


class _ScaledPointsOnly:
    """A dataset whose cloud is scaled about the camera centre without its targets: the old depth factor."""

    def __init__(self, ds, factor):
        self.ds, self.factor, self.epoch, self.refs = ds, factor, 0, ds.refs

    def __len__(self):
        return len(self.ds)

    def load(self, ref):
        return self.ds.load(ref)

    def __getitem__(self, i):
        s = dict(self.ds[i])
        s["xyz"] = (s["xyz"] + s["offset"]) * self.factor - s["offset"]
        return s


@pytest.mark.heavy
def test_the_check_finds_points_moved_without_their_labels(tiny_dataset):
    from refmodel import alignment
    from refmodel.config import load_ref_config, with_overrides

    cfg = with_overrides(load_ref_config(REPO / "configs" / "model" / "cpu-tiny.yaml"), ["data.mask=gt"])
    ds = _frames(tiny_dataset, cfg, False)
    assert alignment.check(ds, epochs=1).share == 1.0
    moved = alignment.check(_ScaledPointsOnly(ds, 0.88), epochs=1)  # a gamma of 0.88: 47 cm at 4 m
    assert moved.share < 0.9, str(moved)


@pytest.mark.heavy
def test_one_foreground(tiny_dataset):
    """The segmentation model's target, the detector's training cloud (mask noise off) and the gt
    test mask are the same pixels: every object pixel, ignored instances included."""
    from refmodel.config import load_ref_config, with_overrides
    from refmodel.data import SegmentDataset, object_mask, test_mask

    cfg = with_overrides(load_ref_config(REPO / "configs" / "model" / "cpu-tiny.yaml"),
                         ["data.augment.mask_noise=false", "data.augment.depth_noise=false", "segment.image_scale=1",
                          "segment.flip=false", "data.mask=gt"])
    det = _frames(tiny_dataset, cfg, True)
    seg = SegmentDataset(tiny_dataset, "trainval", cfg, train=True)
    seg.refs = det.refs
    ignored = lifted_ignored = 0
    for i in range(len(det)):
        frame = det.load(det.refs[i])
        fg = object_mask(frame)
        of_ignored = np.isin(frame.instance, [inst.id for inst in frame.instances if inst.ignored])
        ignored += int(of_ignored.sum())
        assert np.array_equal(seg[i]["target"][0].numpy() > 0.5, fg)
        assert np.array_equal(test_mask(frame, "gt"), fg)
        pix = det[i]["pixels"]
        lifted = np.zeros_like(fg)
        lifted[pix[:, 0], pix[:, 1]] = True
        assert not (lifted & ~fg).any()  # every lifted point is an object pixel ...
        assert lifted[fg & (frame.depth > 0)].mean() > 0.5  # ... drawn from all of them
        lifted_ignored += int((lifted & of_ignored).sum())
    assert ignored > 0 and lifted_ignored > 0  # the frames hold ignored instances, and the detector sees them


@pytest.mark.heavy
def test_normal_features_follow_the_surface_and_turn_with_the_cloud(tiny_dataset):
    """``model.point_features: rgb+normal``: each point's normal, taken from the depth alone,
    agrees with Cycles' normal pass at its pixel (an independent route); under training
    augmentation it is the same normal turned with the cloud; the detector reads the six channels."""
    import torch

    from refmodel.config import load_ref_config, with_overrides
    from refmodel.data import collate
    from refmodel.model import PartDetector

    cfg = with_overrides(load_ref_config(REPO / "configs" / "model" / "cpu-tiny.yaml"),
                         ["model.point_features=rgb+normal", "data.mask=gt", "data.augment.depth_noise=false"])
    tested, trained = _frames(tiny_dataset, cfg, False), _frames(tiny_dataset, cfg, True)
    angles, turned = [], 0
    for i in range(len(tested)):
        frame, s, t = tested.load(tested.refs[i]), tested[i], trained[i]
        n, (v, u) = s["features"][:, 3:], s["pixels"].T
        has = np.abs(n).sum(1) > 0
        assert has.mean() > 0.8
        rendered = frame.map("normal")[v[has], u[has]]
        angles.append(np.degrees(np.arccos(np.clip((n[has] * rendered).sum(1), -1, 1))))
        (tv, tu), R = t["pixels"].T, t["rotation"]
        np.testing.assert_allclose(t["features"][:, 3:], frame.normals()[tv, tu] @ R.T, atol=1e-5)
        turned += not np.allclose(R, np.eye(3))
    angles = np.concatenate(angles)
    assert np.median(angles) < 5 and turned > 0, np.median(angles)
    # beside depth edges too: 12% of these small objects' points are over 30 degrees off (Cycles' pass mixes a
    # silhouette pixel's surfaces), 19% with central differences across the edges
    assert np.mean(angles > 30) < 0.15, np.mean(angles > 30)
    out = PartDetector(cfg.model)(*(collate([tested[0]])[k] for k in ("xyz", "features")))
    assert torch.isfinite(out["parts"]["center"]).all()
