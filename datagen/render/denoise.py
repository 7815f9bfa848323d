"""OpenImageDenoise on Cycles' noisy image and its guide passes, with a cheaper network for the guides.

Cycles' accurate prefilter cleans the albedo and normal guides with the colour's own network:
at high quality that is three high-quality passes, ≈ 2 s of a 6-sample 640×360 frame on 2 cores.
OpenImageDenoise's fast network cleans the guides nearly as well (0.00–0.16 dB less on the
benchmark frames) in less than half the time (the whole denoiser 1.1–1.4 s instead of 1.7–2.3 s),
but Cycles has no setting for it, so the render stage can have Cycles write the noisy image and the
guides and denoise here instead (``render.denoise_prefilter_quality``; docs/RENDER.md).

The library is the one the bpy wheel ships and Cycles itself loads (same version, same weights),
called through its C API, on the CPU: with the guides on the colour's network the image is Cycles'
own to 44.5 dB, Cycles handing the passes over in its own way (tests/test_render.py).
"""
from __future__ import annotations

import ctypes
from functools import lru_cache

import numpy as np

from ..native import blender_lib_dir

QUALITY = {"fast": 4, "balanced": 5, "high": 6}  # OIDNQuality
_FLOAT3 = 3  # OIDN_FORMAT_FLOAT3
_CPU = 1  # OIDN_DEVICE_TYPE_CPU


@lru_cache(maxsize=1)
def _lib():
    """The bpy wheel's OpenImageDenoise C library, with the signatures of the calls made here."""
    lib = blender_lib_dir()
    libs = sorted(lib.glob("libOpenImageDenoise.so*")) if lib else []
    if not libs:
        raise RuntimeError("render.denoise_prefilter_quality: the bpy wheel's OpenImageDenoise library "
                           "(bpy/lib/libOpenImageDenoise.so*) is not there")
    lib = ctypes.CDLL(str(libs[0]))
    p, s = ctypes.c_void_p, ctypes.c_size_t
    for name, res, args in (("oidnNewDevice", p, [ctypes.c_int]), ("oidnCommitDevice", None, [p]),
                            ("oidnNewFilter", p, [p, ctypes.c_char_p]),
                            ("oidnSetSharedFilterImage", None, [p, ctypes.c_char_p, p, ctypes.c_int, s, s, s, s, s]),
                            ("oidnSetFilterBool", None, [p, ctypes.c_char_p, ctypes.c_bool]),
                            ("oidnSetFilterInt", None, [p, ctypes.c_char_p, ctypes.c_int]),
                            ("oidnCommitFilter", None, [p]), ("oidnExecuteFilter", None, [p]),
                            ("oidnReleaseFilter", None, [p]),
                            ("oidnSetDeviceInt", None, [p, ctypes.c_char_p, ctypes.c_int]),
                            ("oidnGetDeviceError", ctypes.c_int, [p, ctypes.POINTER(ctypes.c_char_p)])):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


@lru_cache(maxsize=None)
def _device(threads: int = 0):
    """A committed CPU device on ``threads`` threads (0 = all cores), kept per process; with its library."""
    lib = _lib()
    dev = lib.oidnNewDevice(_CPU)
    if threads:
        lib.oidnSetDeviceInt(dev, b"numThreads", threads)
    lib.oidnCommitDevice(dev)
    _check(lib, dev, "device")
    return lib, dev


def _check(lib, dev, what: str) -> None:
    msg = ctypes.c_char_p()
    if lib.oidnGetDeviceError(dev, ctypes.byref(msg)):
        raise RuntimeError(f"OpenImageDenoise {what}: {(msg.value or b'').decode(errors='replace')}")


_filters: dict[tuple, int] = {}  # committed filters of this process, for one image size at a time


def _filter(images: dict[str, np.ndarray], quality: str, threads: int = 0, **flags: bool) -> None:
    """One RT filter run; ``images`` name OIDN's slots (color, albedo, normal, output).

    A filter is kept for the next frame of its size: its first run sets up the network (0.04–0.06 s
    a filter at 640×360 on 2 cores), and new images of the same size leave that set-up standing.
    """
    lib, dev = _device(threads)
    h, w = next(iter(images.values())).shape[:2]
    key = (threads, tuple(images), quality, tuple(sorted(flags.items())), w, h)
    f = _filters.get(key)
    if f is None:
        for old in [k for k in _filters if k[-2:] != (w, h)]:
            lib.oidnReleaseFilter(_filters.pop(old))
        f = lib.oidnNewFilter(dev, b"RT")
        for name, value in flags.items():
            lib.oidnSetFilterBool(f, name.encode(), value)
        lib.oidnSetFilterInt(f, b"quality", QUALITY[quality])
        _filters[key] = f
    for slot, a in images.items():
        lib.oidnSetSharedFilterImage(f, slot.encode(), a.ctypes.data, _FLOAT3, a.shape[1], a.shape[0], 0, 0, 0)
    lib.oidnCommitFilter(f)
    lib.oidnExecuteFilter(f)
    _check(lib, dev, f"filter ({', '.join(images)}; quality {quality})")


def denoise(color: np.ndarray, albedo: np.ndarray, normal: np.ndarray, quality: str = "high",
            guide_quality: str = "fast", threads: int = 0) -> np.ndarray:
    """HxWx3 linear HDR colour denoised with its albedo and normal guides (HxWx3 each).

    The guides are first cleaned on their own with ``guide_quality``'s network, then the colour
    with ``quality``'s, told that its guides are clean: Cycles' accurate prefilter, where Cycles
    uses one quality for all three. ``threads``: as the render's (0 = all cores).
    """
    color, albedo, normal = (np.ascontiguousarray(a[..., :3], dtype=np.float32) for a in (color, albedo, normal))
    if not (color.ndim == 3 and color.shape[2] == 3 and color.shape == albedo.shape == normal.shape):
        raise ValueError(f"denoise: colour, albedo and normal must be HxWx3 alike, not "
                         f"{color.shape}, {albedo.shape}, {normal.shape}")  # OIDN would read past them
    clean_albedo, clean_normal, out = np.empty_like(albedo), np.empty_like(normal), np.empty_like(color)
    _filter({"albedo": albedo, "output": clean_albedo}, guide_quality, threads)
    _filter({"normal": normal, "output": clean_normal}, guide_quality, threads)
    _filter({"color": color, "albedo": clean_albedo, "normal": clean_normal, "output": out}, quality, threads,
            hdr=True, cleanAux=True)
    return out
