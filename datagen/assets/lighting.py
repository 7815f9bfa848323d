"""HDR environment maps: a folder of .hdr/.exr files, or maps the tool makes itself.

Generated maps are equirectangular float32 OpenEXR files of three kinds: clear sky with
a sun, overcast sky, and an interior lit by windows and lamps. Light colours come from
correlated colour temperatures through colour-science. Pools are split-disjoint: a
folder is split by a hash of each file name, generated maps are keyed by split.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..colour import cct_rgb
from ..faults import checkpoint
from ..fileio import file_sha256, read_exr_rgb, read_json_object, write_exr, write_json, write_text
from ..seeding import rng as make_rng
from .splits import split_of

HDRI_VERSION = 2
# Generated maps are scaled so an upward-facing surface receives the irradiance of a
# uniform sky of radiance 1 (pi W/m^2 in Blender's units): rooms come out well exposed
# at strength 1, and the configured strength range then varies the exposure.
TARGET_IRRADIANCE = np.pi
KINDS = ("sky", "overcast", "interior")


def _directions(h: int, w: int) -> np.ndarray:
    """World directions (y up) of equirectangular pixel centres."""
    v = (np.arange(h) + 0.5) / h
    u = (np.arange(w) + 0.5) / w
    theta = (0.5 - v) * np.pi  # elevation
    phi = (u - 0.5) * 2 * np.pi  # azimuth
    T, P = np.meshgrid(theta, phi, indexing="ij")
    return np.stack([np.cos(T) * np.sin(P), np.sin(T), -np.cos(T) * np.cos(P)], -1)


def make_hdri(kind: str, rng: np.random.Generator, h: int = 128, w: int = 256) -> tuple[np.ndarray, dict]:
    d = _directions(h, w)
    el = d[..., 1]
    params: dict = {"kind": kind}
    if kind in ("sky", "overcast"):
        zen = cct_rgb(rng.uniform(9000, 15000)) * (rng.uniform(0.3, 0.8) if kind == "sky" else rng.uniform(0.6, 1.2))
        hor = cct_rgb(rng.uniform(5500, 7500)) * rng.uniform(0.8, 1.5)
        t = np.clip(el, 0, 1)[..., None] ** 0.5
        img = (1 - t) * hor + t * zen
        ground = cct_rgb(rng.uniform(3500, 5000)) * rng.uniform(0.1, 0.3)
        img = np.where(el[..., None] < 0, ground * (1 + el[..., None]) * 0.8, img)
        if kind == "sky":
            sun_el, sun_az = rng.uniform(np.radians(15), np.radians(70)), rng.uniform(0, 2 * np.pi)
            s = np.array([np.cos(sun_el) * np.sin(sun_az), np.sin(sun_el), -np.cos(sun_el) * np.cos(sun_az)])
            cosang = np.clip(d @ s, -1, 1)
            cct = rng.uniform(4500, 6500)
            size = np.radians(rng.uniform(1.5, 3.0))
            disk = (cosang > np.cos(size)).astype(np.float64)
            glow = np.exp((cosang - 1) / (1 - np.cos(size * 6)))
            img = img + cct_rgb(cct) * (disk[..., None] * rng.uniform(400, 1200) + glow[..., None] * rng.uniform(2, 6))
            params.update(sun_elevation=float(sun_el), sun_azimuth=float(sun_az), sun_cct=float(cct))
    else:
        amb = cct_rgb(rng.uniform(3500, 6000)) * rng.uniform(0.1, 0.3)
        img = np.broadcast_to(amb, d.shape).copy() * (0.6 + 0.4 * np.clip(el, 0, 1))[..., None]
        windows = []
        for _ in range(int(rng.integers(1, 4))):
            az, e0 = rng.uniform(0, 2 * np.pi), rng.uniform(0.0, 0.4)
            wa, wh = rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.7)
            phi = np.arctan2(d[..., 0], -d[..., 2])
            dphi = np.angle(np.exp(1j * (phi - (az - np.pi))))
            m = (np.abs(dphi) < wa / 2) & (el > np.sin(e0)) & (el < np.sin(min(e0 + wh, 1.4)))
            cct = rng.uniform(5500, 7500)
            img[m] += cct_rgb(cct) * rng.uniform(8, 30)
            windows.append(float(cct))
        for _ in range(int(rng.integers(0, 3))):
            az, e = rng.uniform(0, 2 * np.pi), rng.uniform(0.5, 1.3)
            p = np.array([np.cos(e) * np.sin(az), np.sin(e), -np.cos(e) * np.cos(az)])
            m = (d @ p) > np.cos(np.radians(rng.uniform(2, 5)))
            img[m] += cct_rgb(rng.uniform(2700, 3300)) * rng.uniform(30, 120)
        params.update(windows=windows)
    return img.astype(np.float32), params


def irradiance(img: np.ndarray) -> float:
    """Luminance irradiance on an upward-facing surface from an equirectangular map."""
    h, w = img.shape[:2]
    d = _directions(h, w)
    lum = img[..., :3] @ np.array([0.2126, 0.7152, 0.0722])
    theta = (0.5 - (np.arange(h) + 0.5) / h) * np.pi
    solid = (np.pi / h) * (2 * np.pi / w) * np.cos(theta)[:, None]
    return float((lum * np.clip(d[..., 1], 0, None) * solid).sum())


def file_scale(path: Path, cache_dir: Path) -> float:
    """Strength factor that brings a user's HDR map to the same irradiance (cached per file,
    written atomically; a damaged entry is computed again)."""
    st = path.stat()
    key = hashlib.sha256(f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}".encode()).hexdigest()[:16]
    side = cache_dir / "hdri" / "scales" / f"{key}.json"
    if side.exists():
        try:
            return float(read_json_object(side)["scale"])
        except (KeyError, TypeError, ValueError):  # JsonFileError is a ValueError
            pass
    if path.suffix.lower() == ".exr":
        img = read_exr_rgb(path)
    else:
        import imageio.v3 as iio

        img = np.asarray(iio.imread(path), np.float32)[..., :3]
    step = max(1, img.shape[0] // 256)
    scale = TARGET_IRRADIANCE / max(irradiance(img[::step, ::step]), 1e-6)
    side.parent.mkdir(parents=True, exist_ok=True)
    write_json(side, {"path": str(path), "scale": scale})
    return scale


@dataclass
class HdrMap:
    """One environment map of a pool: generated (``kind`` sky / overcast / interior) or a
    user's ``file`` with the strength factor that brings it to the target irradiance."""

    id: str
    path: str
    kind: str
    scale: float | None = None

    def to_json(self) -> dict:
        d = {"id": self.id, "path": self.path, "kind": self.kind}
        if self.scale is not None:
            d["scale"] = self.scale
        return d

    @classmethod
    def from_json(cls, d: dict) -> "HdrMap":
        return cls(d["id"], d["path"], d["kind"], d.get("scale"))


def _whole(path: Path) -> bool:
    side = path.with_name(path.name + ".sha256")
    return path.exists() and side.exists() and side.read_bytes().strip() == file_sha256(path).encode()


def hdr_pool(split: str, hdr_dir: str | None, count: int, cache_dir: Path, resolution=(128, 256),
             test_fraction: float = 0.2) -> list[HdrMap]:
    """The split's HDR maps, generating missing ones."""
    if hdr_dir:
        if not Path(hdr_dir).expanduser().is_dir():
            raise FileNotFoundError(f"lighting.hdr_dir {hdr_dir!r} is not a folder")
        files = sorted(p for p in Path(hdr_dir).expanduser().iterdir() if p.suffix.lower() in (".hdr", ".exr"))
        if not files:
            raise FileNotFoundError(f"lighting.hdr_dir {hdr_dir!r} holds no .hdr or .exr files")
        pool = [HdrMap(f"hdr-{p.stem}", os.path.abspath(p), "file", file_scale(p, cache_dir))
                for p in files if split_of(p.name, test_fraction) == split]
        if not pool:
            raise FileNotFoundError(f"lighting.hdr_dir {hdr_dir!r} has no maps for split {split!r}")
        return pool
    h, w = resolution
    pool = []
    for k in range(count):
        r = make_rng(0, "hdri", HDRI_VERSION, split, k)
        kind = KINDS[k % len(KINDS)]
        path = cache_dir / "hdri" / f"v{HDRI_VERSION}-{h}x{w}" / f"{split}-{k:04d}-{kind}.exr"
        entry = HdrMap(f"gen-{split}-{k:04d}", str(path), kind)
        if not _whole(path):  # missing, or truncated by a killed run: made again (the same map)
            img, _ = make_hdri(kind, r, h, w)
            path.parent.mkdir(parents=True, exist_ok=True)
            write_exr(path, {"RGB": img * (TARGET_IRRADIANCE / irradiance(img))})
            write_text(path.with_name(path.name + ".sha256"), file_sha256(path))
            checkpoint("hdri")
        pool.append(entry)
    return pool
