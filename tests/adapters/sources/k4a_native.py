"""A stand-in for the native Azure Kinect libraries (``libk4a`` + ``libk4abt``), for tests.

``pykinect_azure`` stays the real one: its Python wrappers set ``restype`` / ``argtypes`` on
each native function and call it. Here each native function is a ``ctypes.CFUNCTYPE`` callback
with the C signature of ``k4a.h`` / ``k4abt.h`` (opaque handles are pointer-sized integers, as
in C), so the wrappers' own marshalling runs: out-parameters are written through the pointers
they pass, skeletons are copied into the caller's ``k4abt_skeleton_t``, a by-value
``k4abt_tracker_configuration_t`` arrives by value. ``NativeKinect.install`` routes
``ctypes.CDLL`` / ``ctypes.cdll.LoadLibrary`` for the SDK's library names to it.

The device is scripted: :meth:`NativeKinect.arrive` makes captures available (device timestamp
in µs, the SDK's host stamp in CLOCK_MONOTONIC ns, the bodies the tracker will report); the
tracker reports each capture's bodies once :meth:`NativeKinect.infer` ran (at once with
``auto_infer``). Every call is recorded with its timeout, every handle is reference-counted.
"""

from __future__ import annotations

import ctypes
import itertools
import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from pykinect_azure.k4a._k4atypes import (
    K4A_CALIBRATION_TYPE_ACCEL,
    K4A_CALIBRATION_TYPE_DEPTH,
    k4a_calibration_t,
    k4a_device_configuration_t,
    k4a_imu_sample_t,
)
from pykinect_azure.k4abt._k4abtTypes import (
    K4ABT_JOINT_COUNT,
    k4abt_joint_t,
    k4abt_skeleton_t,
    k4abt_tracker_configuration_t,
)

__all__ = ["FakeBody", "FakeCapture", "NativeKinect", "skeleton_of"]

K4A_RESULT_SUCCEEDED, K4A_RESULT_FAILED = 0, 1
WAIT_SUCCEEDED, WAIT_FAILED, WAIT_TIMEOUT = 0, 1, 2
K4ABT_INVALID_BODY_ID = 0xFFFFFFFF

_H = ctypes.c_void_p  # an opaque handle (k4a_device_t, k4a_capture_t, ...)
_C = ctypes.c_int  # k4a_result_t, k4a_wait_result_t and the enums


@dataclass
class FakeBody:
    body_id: int
    positions_mm: NDArray[np.float32]  # (32, 3)
    orientations_wxyz: NDArray[np.float32]  # (32, 4)
    confidence: NDArray[np.int32]  # (32,)


@dataclass
class FakeCapture:
    device_us: int
    system_ns: int
    bodies: list[FakeBody] = field(default_factory=list)
    has_depth: bool = True


def skeleton_of(body: FakeBody) -> k4abt_skeleton_t:
    sk = k4abt_skeleton_t()
    for i in range(K4ABT_JOINT_COUNT):
        sk.joints[i] = k4abt_joint_t(
            tuple(float(v) for v in body.positions_mm[i]),
            tuple(float(v) for v in body.orientations_wxyz[i]),
            int(body.confidence[i]),
        )
    return sk


def _write_handle(out: int, value: int) -> None:
    ctypes.cast(out, ctypes.POINTER(ctypes.c_void_p))[0] = value


class _Library:
    """What ``ctypes.CDLL`` returns: attributes are native functions (a missing symbol is an
    AttributeError, as with a real library)."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __repr__(self) -> str:
        return f"<stand-in {self._name}>"


class NativeKinect:
    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...]]] = []
        #: timeout_in_ms of every waiting call, by function name
        self.timeouts: dict[str, list[int]] = {}
        #: function name → result it returns instead of succeeding
        self.fail: dict[str, int] = {}
        #: library names or paths that ``CDLL`` / ``LoadLibrary`` cannot load
        self.missing: set[str] = set()
        #: every library path asked for, in order
        self.loaded: list[str] = []
        self.available: deque[FakeCapture] = deque()
        self.queue_capacity = 3
        self.auto_infer = True
        self.started_config: dict[str, int] | None = None
        #: IMU samples the device has ready: (accelerometer device time µs, (x, y, z) m/s²)
        self.imu: deque[tuple[int, tuple[float, float, float]]] = deque()
        self.imu_started = False
        #: the calibration's ACCEL → DEPTH rotation (row-major), as the device reports it
        self.accel_to_depth = np.eye(3)
        self.tracker_config: dict[str, int] | None = None
        self._ids = itertools.count(1)
        self._captures: dict[int, FakeCapture] = {}
        self._images: dict[int, FakeCapture] = {}
        self._frames: dict[int, FakeCapture] = {}
        self._refs: dict[int, int] = {}
        self._pending: deque[FakeCapture] = deque()
        self._ready: deque[FakeCapture] = deque()
        self._keep: list[Any] = []
        self.k4a = self._library("libk4a.so", self._k4a_functions())
        self.k4arecord = _Library("libk4arecord.so")
        self.k4abt = self._library("libk4abt.so", self._k4abt_functions())

    # -- scripting -------------------------------------------------------------------------
    def arrive(self, *captures: FakeCapture) -> None:
        self.available.extend(captures)

    def infer(self) -> None:
        """The tracker finishes every capture it was given."""
        self._ready.extend(self._pending)
        self._pending.clear()

    def leaks(self) -> dict[str, int]:
        """Handles handed out and not released, by kind."""
        out: dict[str, int] = {}
        for kind, table in (("capture", self._captures), ("image", self._images)):
            n = sum(1 for h in table if self._refs.get(h, 0) > 0)
            if n:
                out[kind] = n
        n = sum(1 for h in self._frames if self._refs.get(h, 0) > 0)
        if n:
            out["frame"] = n
        return out

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]

    # -- installing ------------------------------------------------------------------------
    def install(self, monkeypatch: pytest.MonkeyPatch) -> None:
        """Route the SDK's library names to this stand-in; reset pykinect's module state."""
        from pykinect_azure.k4a import _k4a
        from pykinect_azure.k4a.device import Device
        from pykinect_azure.k4abt import _k4abt
        from pykinect_azure.k4abt._k4abtTypes import k4abt_tracker_default_configuration
        from pykinect_azure.k4arecord import _k4arecord

        real_cdll = ctypes.CDLL
        libraries = {"libk4a.so": self.k4a, "libk4arecord.so": self.k4arecord}
        libraries["libk4abt.so"] = self.k4abt

        def load(name: str, *args: Any, **kwargs: Any) -> Any:
            base = os.path.basename(str(name))
            self.loaded.append(str(name))
            if base in self.missing or str(name) in self.missing:
                raise OSError(f"{name}: cannot open shared object file: No such file or directory")
            if base in libraries:
                return libraries[base]
            if base.startswith("libonnxruntime"):
                return _Library(base)
            return real_cdll(name, *args, **kwargs)

        class Loader:
            def LoadLibrary(self, name: str) -> Any:  # noqa: N802 - ctypes' name
                return load(name)

        monkeypatch.setattr(ctypes, "CDLL", load)
        monkeypatch.setattr(ctypes, "cdll", Loader())
        monkeypatch.setattr(_k4a, "k4a_dll", None)
        monkeypatch.setattr(_k4abt, "k4abt_dll", None)
        monkeypatch.setattr(_k4arecord, "record_dll", None)
        monkeypatch.setattr(Device, "calibration", None)
        cfg = k4abt_tracker_default_configuration
        monkeypatch.setattr(cfg, "processing_mode", cfg.processing_mode)

    # -- the native functions --------------------------------------------------------------
    def _library(
        self, name: str, functions: dict[str, tuple[Any, tuple[Any, ...], Callable[..., Any]]]
    ) -> _Library:
        lib = _Library(name)
        for fname, (restype, argtypes, impl) in functions.items():

            def call(*args: Any, _f: str = fname, _impl: Callable[..., Any] = impl) -> Any:
                self.calls.append((_f, args))
                if _f in self.fail:
                    return self.fail[_f]
                return _impl(*args)

            fn = ctypes.CFUNCTYPE(restype, *argtypes)(call)
            self._keep.append(fn)
            setattr(lib, fname, fn)
        return lib

    def _new(self, table: dict[int, FakeCapture], cap: FakeCapture, base: int) -> int:
        h = base + next(self._ids)
        table[h] = cap
        self._refs[h] = 1
        return h

    def _release(self, h: int | None) -> None:
        assert h, "released a NULL handle"
        assert self._refs.get(h, 0) > 0, f"handle {h:#x} released more often than referenced"
        self._refs[h] -= 1

    def _wait(self, name: str, timeout: int) -> None:
        self.timeouts.setdefault(name, []).append(timeout)

    def _k4a_functions(self) -> dict[str, tuple[Any, tuple[Any, ...], Callable[..., Any]]]:
        def device_open(index: int, out: int) -> int:
            _write_handle(out, 0x1000 + index)
            return K4A_RESULT_SUCCEEDED

        def get_calibration(dev: int, depth_mode: int, color: int, out: Any) -> int:
            cal = k4a_calibration_t()
            ext = cal.extrinsics[K4A_CALIBRATION_TYPE_ACCEL][K4A_CALIBRATION_TYPE_DEPTH]
            for i, v in enumerate(self.accel_to_depth.reshape(9)):
                ext.rotation[i] = float(v)
            out[0] = cal
            return K4A_RESULT_SUCCEEDED

        def start_imu(dev: int) -> int:
            assert self.started_config is not None, "the IMU started before the cameras"
            self.imu_started = True
            return K4A_RESULT_SUCCEEDED

        def get_imu_sample(dev: int, out: Any, timeout: int) -> int:
            self._wait("k4a_device_get_imu_sample", timeout)
            if not self.imu:
                return WAIT_TIMEOUT
            us, acc = self.imu.popleft()
            sample = k4a_imu_sample_t()
            sample.acc_timestamp_usec = us
            for i, v in enumerate(acc):
                sample.acc_sample.v[i] = v
            out[0] = sample
            return WAIT_SUCCEEDED

        def start_cameras(dev: int, config: Any) -> int:
            c = config[0]
            self.started_config = {n: int(getattr(c, n)) for n, _ in c._fields_}
            return K4A_RESULT_SUCCEEDED

        def get_capture(dev: int, out: int, timeout: int) -> int:
            self._wait("k4a_device_get_capture", timeout)
            if not self.available:
                return WAIT_TIMEOUT
            _write_handle(out, self._new(self._captures, self.available.popleft(), 0x2000_0000))
            return WAIT_SUCCEEDED

        def get_depth_image(cap: int) -> int | None:
            c = self._captures[cap]
            return self._new(self._images, c, 0x3000_0000) if c.has_depth else None

        return {
            "k4a_device_open": (_C, (ctypes.c_uint32, _H), device_open),
            "k4a_device_get_calibration": (
                _C,
                (_H, _C, _C, ctypes.POINTER(k4a_calibration_t)),
                get_calibration,
            ),
            "k4a_device_start_cameras": (
                _C,
                (_H, ctypes.POINTER(k4a_device_configuration_t)),
                start_cameras,
            ),
            "k4a_device_start_imu": (_C, (_H,), start_imu),
            "k4a_device_get_imu_sample": (
                _C,
                (_H, ctypes.POINTER(k4a_imu_sample_t), ctypes.c_int32),
                get_imu_sample,
            ),
            "k4a_device_stop_imu": (None, (_H,), lambda dev: None),
            "k4a_device_stop_cameras": (None, (_H,), lambda dev: None),
            "k4a_device_close": (None, (_H,), lambda dev: None),
            "k4a_device_get_capture": (_C, (_H, _H, ctypes.c_int32), get_capture),
            "k4a_capture_get_depth_image": (_H, (_H,), get_depth_image),
            "k4a_capture_release": (None, (_H,), self._release),
            "k4a_image_get_device_timestamp_usec": (
                ctypes.c_uint64,
                (_H,),
                lambda img: self._images[img].device_us,
            ),
            "k4a_image_get_system_timestamp_nsec": (
                ctypes.c_uint64,
                (_H,),
                lambda img: self._images[img].system_ns,
            ),
            "k4a_image_release": (None, (_H,), self._release),
        }

    def _k4abt_functions(self) -> dict[str, tuple[Any, tuple[Any, ...], Callable[..., Any]]]:
        def tracker_create(calibration: int, config: Any, out: int) -> int:
            self.tracker_config = {n: int(getattr(config, n) or 0) for n, _ in config._fields_}
            _write_handle(out, 0x5000)
            return K4A_RESULT_SUCCEEDED

        def enqueue(tracker: int, cap: int, timeout: int) -> int:
            self._wait("k4abt_tracker_enqueue_capture", timeout)
            if len(self._pending) + len(self._ready) >= self.queue_capacity:
                return WAIT_TIMEOUT
            self._pending.append(self._captures[cap])  # the tracker keeps its own reference
            if self.auto_infer:
                self.infer()
            return WAIT_SUCCEEDED

        def pop(tracker: int, out: int, timeout: int) -> int:
            self._wait("k4abt_tracker_pop_result", timeout)
            if not self._ready:
                return WAIT_TIMEOUT
            _write_handle(out, self._new(self._frames, self._ready.popleft(), 0x4000_0000))
            return WAIT_SUCCEEDED

        def skeleton(frame: int, index: int, out: Any) -> int:
            bodies = self._frames[frame].bodies
            if index >= len(bodies):
                return K4A_RESULT_FAILED
            out[0] = skeleton_of(bodies[index])
            return K4A_RESULT_SUCCEEDED

        def body_id(frame: int, index: int) -> int:
            bodies = self._frames[frame].bodies
            return bodies[index].body_id if index < len(bodies) else K4ABT_INVALID_BODY_ID

        return {
            "k4abt_tracker_create": (
                _C,
                (ctypes.POINTER(k4a_calibration_t), k4abt_tracker_configuration_t, _H),
                tracker_create,
            ),
            "k4abt_tracker_enqueue_capture": (_C, (_H, _H, ctypes.c_int32), enqueue),
            "k4abt_tracker_pop_result": (_C, (_H, _H, ctypes.c_int32), pop),
            "k4abt_tracker_shutdown": (None, (_H,), lambda tracker: None),
            "k4abt_tracker_destroy": (None, (_H,), lambda tracker: None),
            "k4abt_frame_release": (None, (_H,), self._release),
            "k4abt_frame_reference": (None, (_H,), lambda frame: None),
            "k4abt_frame_get_num_bodies": (
                ctypes.c_uint32,
                (_H,),
                lambda frame: len(self._frames[frame].bodies),
            ),
            "k4abt_frame_get_body_skeleton": (
                _C,
                (_H, ctypes.c_uint32, ctypes.POINTER(k4abt_skeleton_t)),
                skeleton,
            ),
            "k4abt_frame_get_body_id": (ctypes.c_uint32, (_H, ctypes.c_uint32), body_id),
            "k4abt_frame_get_device_timestamp_usec": (
                ctypes.c_uint64,
                (_H,),
                lambda frame: self._frames[frame].device_us,
            ),
        }
