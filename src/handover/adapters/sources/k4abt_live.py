"""``k4abt``: a live Azure Kinect through ``pykinect_azure`` 0.0.4 (optional extra ``k4abt``).

How it uses the library (``tests/adapters/sources/test_k4abt_live.py`` runs this against the
real ``pykinect_azure`` with its native functions faked, see there):

- **Setup** goes through pykinect's own wrappers (``initialize_libraries``, ``Device``,
  ``Tracker``). Those call ``sys.exit(1)`` on any SDK error (a missing library, no device, a
  tracker that cannot start) after printing one line; the ``SystemExit`` is caught here and
  becomes :class:`SourceUnavailable` with that line, so the service stops with a clear error.
- **Capture** does not use ``Device.update()`` / ``Tracker.update()``: both wait forever
  (``K4A_WAIT_INFINITE``), and with a finite timeout the wrapper exits the process on the first
  timeout. :meth:`LiveFrames.poll` calls the wrapped native functions with a timeout of 0 and
  checks their wait results instead, so a poll never blocks (the runtime stops a service within
  one period) and a failing device raises :class:`SourceFailed`.
- Joints are read from the ctypes ``k4abt_skeleton_t``, whose position is a union
  (``.xyz.x`` / ``.v``, not ``.x``) and whose orientation is ``w, x, y, z``; here through a
  numpy view laid out from the ctypes fields' own offsets.
- Only the depth camera runs (colour off), except as wired-sync master, where the SDK needs the
  colour camera for the sync signal.
- The body tracker runs on the GPU (CUDA) unless ``processing = "cpu"``: pykinect falls back to
  the CPU without a word when ``libonnxruntime_providers_cuda.so`` does not load, and that is
  refused here, with the reason.
- **The accelerometer** (``imu = true``): started after the cameras (the SDK needs them
  running), its samples drained with a timeout of 0 at every poll, and each body frame gets
  the mean of the samples up to its device time since the previous frame, rotated into the
  depth camera frame by the device's own ``ACCEL → DEPTH`` extrinsics
  (``BodyFrame.accel_in_camera_mps2``, for the fusion's tilt check). An IMU that fails while
  running is counted (``imu_errors``) and left off, and body tracking goes on; one that fails
  to start stops the source with the SDK's line, as a camera that fails to start does
  (``imu = false`` runs without it).

**Time base.** ``sensor_time_ns`` is the SDK's device timestamp (µs on the sensor's own clock,
centre of the depth exposure, as ``k4abt_frame_get_device_timestamp_usec`` returns it) × 1000.
``host_time_ns`` maps that device time onto the host's wall clock through one offset per
sensor: :class:`DeviceClockMap` keeps the smallest ``system − device`` over the last
``clock_window_s`` of captures, where ``system`` is the SDK's own host stamp of each depth
image (CLOCK_MONOTONIC when its USB transfer completed, ``k4a_image_get_system_timestamp_nsec``),
converted to wall clock. So the stamp is the capture's, not the end of inference; the intervals
between frames are the device's; USB and scheduling jitter do not enter; the host-side latency
that remains is the smallest transfer delay seen in the window. A device clock that restarts
(device reopened) restarts the map.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, ValidationError, model_validator

from handover.adapters.sources.base import (
    SourceContext,
    SourceFailed,
    SourceSettings,
    SourceUnavailable,
)
from handover.k4abt import NUM_JOINTS, Confidence
from handover.msgs import Body, BodyFrame
from handover.perception.receiver import ReceiverState, select_receiver

__all__ = ["DeviceClockMap", "LiveFrames", "Settings", "open_source", "skeleton_arrays"]

#: ``k4a_wait_result_t`` (k4atypes.h); pykinect has the same values.
_WAIT_SUCCEEDED, _WAIT_FAILED, _WAIT_TIMEOUT = 0, 1, 2
#: Most captures / results taken in one poll (a poll that fell behind catches up over a few).
_MAX_PER_POLL = 8
#: Most IMU samples taken in one poll (1.6 kHz: a poll 1 s late takes them all), and kept.
_MAX_IMU_PER_POLL = 2048


class Settings(SourceSettings):
    device_index: int = Field(default=0, ge=0)
    #: Depth mode of the paper: narrow field of view, unbinned (the camera runs at 30 fps;
    #: WFOV unbinned cannot, so it is not offered).
    depth_mode: Literal["NFOV_UNBINNED", "NFOV_2X2BINNED", "WFOV_2X2BINNED"] = "NFOV_UNBINNED"
    #: Where the body tracker runs: "gpu" (CUDA; refuses to start if the CUDA execution provider
    #: does not load) or "cpu" (several times slower, chosen explicitly).
    processing: Literal["gpu", "cpu"] = "gpu"
    #: Sync cable role (Azure Kinect external synchronisation): start subordinates first.
    wired_sync: Literal["standalone", "master", "subordinate"] = "standalone"
    #: Subordinate only: its depth capture after the master's (µs); ≥ 160 between any two
    #: depth cameras that see each other, so their lasers do not interfere.
    subordinate_delay_off_master_usec: int = Field(default=0, ge=0)
    #: ``libk4a.so`` / ``libk4abt.so`` to load; None: pykinect's defaults
    #: (``/usr/lib/x86_64-linux-gnu/libk4a.so`` and ``libk4abt.so`` through the loader path).
    k4a_library: Path | None = None
    k4abt_library: Path | None = None
    #: Span of captures over which the device-to-host clock offset is the minimum (s).
    clock_window_s: float = Field(default=10.0, gt=0.0, le=600.0)
    #: Read the accelerometer into every frame (the fusion's tilt check names a knocked sensor).
    imu: bool = True

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if self.wired_sync != "subordinate" and self.subordinate_delay_off_master_usec:
            raise ValueError(
                "subordinate_delay_off_master_usec applies to wired_sync = 'subordinate' only "
                f"(wired_sync = {self.wired_sync!r})"
            )
        lib = self.k4a_library
        # pykinect derives libk4arecord's path by replacing every "k4a" in this one.
        if lib is not None and ("k4a" in str(lib.parent) or not lib.name.startswith("libk4a")):
            raise ValueError(
                f"k4a_library = {str(lib)!r}: must be a file named libk4a*.so in a directory "
                "whose path has no 'k4a' in it (pykinect finds libk4arecord by replacing 'k4a' "
                "with 'k4arecord' in the whole path)"
            )
        return self


class DeviceClockMap:
    """Device clock → host clock for one sensor, through one offset (see the module docstring).

    ``observe(device_ns, host_ns)`` for each capture; ``to_host_ns(device_ns)`` maps a device
    time with the smallest ``host − device`` seen over the last ``window_ns`` of device time.
    """

    def __init__(self, window_ns: int) -> None:
        if window_ns <= 0:
            raise ValueError(f"window_ns must be > 0, got {window_ns}")
        self.window_ns = window_ns
        self._samples: deque[tuple[int, int]] = deque()
        self._last_device_ns: int | None = None
        self.restarts = 0

    def observe(self, device_ns: int, host_ns: int) -> None:
        if self._last_device_ns is not None and device_ns <= self._last_device_ns:
            self._samples.clear()  # the device clock restarted (device reopened)
            self.restarts += 1
        self._last_device_ns = device_ns
        self._samples.append((device_ns, host_ns - device_ns))
        while self._samples[0][0] < device_ns - self.window_ns:
            self._samples.popleft()

    @property
    def offset_ns(self) -> int | None:
        """``host − device`` now in force, None before the first capture."""
        return min(o for _, o in self._samples) if self._samples else None

    def to_host_ns(self, device_ns: int) -> int | None:
        offset = self.offset_ns
        return None if offset is None else device_ns + offset


def _joint_dtype(pk: Any) -> np.dtype[Any]:
    """numpy layout of ``k4abt_joint_t``, taken from the ctypes fields' own offsets."""
    jt = pk.k4abt_joint_t
    return np.dtype(
        {
            "names": ["position", "orientation", "confidence"],
            "formats": [np.dtype(("f4", (3,))), np.dtype(("f4", (4,))), np.dtype("i4")],
            "offsets": [jt.position.offset, jt.orientation.offset, jt.confidence_level.offset],
            "itemsize": ctypes.sizeof(jt),
        }
    )


def skeleton_arrays(
    skeleton: Any, dtype: np.dtype[Any]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.uint8]]:
    """Positions (m), orientations (w, x, y, z) and confidence levels of a ``k4abt_skeleton_t``.

    A joint whose orientation is not a rotation (|q| ≈ 0) gets the identity and confidence NONE.
    """
    raw = np.frombuffer(bytes(skeleton), dtype=dtype, count=NUM_JOINTS)
    pos = raw["position"].astype(np.float64) / 1000.0  # SDK millimetres
    quat = raw["orientation"].astype(np.float64)
    conf = np.clip(raw["confidence"], int(Confidence.NONE), int(Confidence.HIGH)).astype(np.uint8)
    norm = np.linalg.norm(quat, axis=1)
    bad = ~(norm > 1e-6)
    if bad.any():
        quat[bad] = (1.0, 0.0, 0.0, 0.0)
        norm[bad] = 1.0
        conf[bad] = int(Confidence.NONE)
    return pos, quat / norm[:, None], conf


@contextlib.contextmanager
def _sdk_call(what: str) -> Iterator[None]:
    """Turn pykinect's ``sys.exit(1)`` (and a library that fails to load) into
    :class:`SourceUnavailable` carrying the line pykinect printed."""
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
            yield
    except SystemExit:
        said = " ".join(out.getvalue().split()) or "no message"
        raise SourceUnavailable(f"source 'k4abt': {what} failed ({said})") from None
    except OSError as exc:
        raise SourceUnavailable(f"source 'k4abt': {what} failed ({exc})") from None


class LiveFrames:
    """A live Azure Kinect via ``pykinect_azure`` (Sensor SDK 1.4 + Body Tracking SDK 1.1)."""

    def __init__(self, settings: Settings, ctx: SourceContext) -> None:
        pk, _k4a, _k4abt = _import_pykinect()
        self.pk: Any = pk
        self._k4a: Any = _k4a
        self._k4abt: Any = _k4abt
        self.settings = settings
        self.ctx = ctx
        if int(pk.K4ABT_JOINT_COUNT) != NUM_JOINTS:
            raise SourceUnavailable(
                f"pykinect_azure has {pk.K4ABT_JOINT_COUNT} joints, handover {NUM_JOINTS}"
            )
        self._dtype = _joint_dtype(pk)
        self.device: Any = None
        self.tracker: Any = None
        self.state = ReceiverState()
        self.clock = DeviceClockMap(round(settings.clock_window_s * 1e9))
        self.counters: dict[str, int] = {
            "captures": 0,
            "captures_dropped": 0,
            "captures_without_depth": 0,
            "skeletons_failed": 0,
            "bodies_rejected": 0,
            "imu_samples": 0,
            "imu_errors": 0,
        }
        self._seq = 0
        self._imu_on = False
        #: IMU samples not yet averaged into a frame: (device ns, accelerometer frame, m/s²)
        self._imu: deque[tuple[int, NDArray[np.float64]]] = deque(maxlen=_MAX_IMU_PER_POLL)
        self._accel_to_depth = np.eye(3)
        try:
            self._open(settings)
        except BaseException:
            self.close()
            raise

    def _open(self, s: Settings) -> None:
        pk = self.pk
        with _sdk_call("loading the Azure Kinect libraries"):
            pk.initialize_libraries(
                module_k4a_path=str(s.k4a_library) if s.k4a_library else None,
                module_k4abt_path=str(s.k4abt_library) if s.k4abt_library else None,
                track_body=True,
            )
        tracker_cfg = pk.k4abt_tracker_default_configuration
        if s.processing == "cpu":
            tracker_cfg.processing_mode = pk.K4ABT_TRACKER_PROCESSING_MODE_CPU
        elif tracker_cfg.processing_mode == pk.K4ABT_TRACKER_PROCESSING_MODE_CPU:
            raise SourceUnavailable(
                "source 'k4abt': the body tracker would run on the CPU: "
                "libonnxruntime_providers_cuda.so did not load (CUDA 11.4 and cuDNN 8.2 must be "
                "on LD_LIBRARY_PATH, see deploy/README.md); set k4abt.processing = 'cpu' to "
                "accept the CPU"
            )
        cfg = pk.Configuration()
        cfg.depth_mode = getattr(pk, f"K4A_DEPTH_MODE_{s.depth_mode}")
        cfg.camera_fps = pk.K4A_FRAMES_PER_SECOND_30
        # Body tracking needs depth only; a wired-sync master needs its colour camera running.
        master = s.wired_sync == "master"
        cfg.color_resolution = (
            pk.K4A_COLOR_RESOLUTION_720P if master else pk.K4A_COLOR_RESOLUTION_OFF
        )
        cfg.synchronized_images_only = False
        cfg.wired_sync_mode = getattr(pk, f"K4A_WIRED_SYNC_MODE_{s.wired_sync.upper()}")
        cfg.subordinate_delay_off_master_usec = s.subordinate_delay_off_master_usec
        with _sdk_call(f"opening Azure Kinect device {s.device_index}"):
            self.device = pk.Device(s.device_index)
        with _sdk_call(f"starting the cameras of device {s.device_index}"):
            self.device.start_cameras(cfg)
        if s.imu:
            with _sdk_call(f"starting the IMU of device {s.device_index}"):
                self.device.start_imu()  # after the cameras: the SDK needs them running
            self._imu_on = True
            # extrinsics[source][target] maps source to target; rotation row-major
            ext = pk.Device.calibration._handle.extrinsics
            accel, depth = int(pk.K4A_CALIBRATION_TYPE_ACCEL), int(pk.K4A_CALIBRATION_TYPE_DEPTH)
            self._accel_to_depth = np.array(ext[accel][depth].rotation, dtype=np.float64).reshape(
                3, 3
            )
        with _sdk_call("starting the body tracker"):
            self.tracker = pk.start_body_tracker(calibration=pk.Device.calibration)

    # -- per poll ---------------------------------------------------------------------------
    def _take_captures(self) -> None:
        """Hand every capture the device has ready to the tracker (never waiting)."""
        k4a, k4abt = self._k4a, self._k4abt
        for _ in range(_MAX_PER_POLL):
            capture = k4a.k4a_capture_t()
            got = k4a.k4a_device_get_capture(self.device.handle(), capture, 0)
            if got == _WAIT_TIMEOUT:
                return
            if got != _WAIT_SUCCEEDED:
                raise SourceFailed(
                    f"source 'k4abt': device {self.settings.device_index} stopped delivering "
                    f"captures (k4a_device_get_capture returned {got}: unplugged or failed)"
                )
            try:
                self.counters["captures"] += 1
                depth = k4a.k4a_capture_get_depth_image(capture)
                if not depth:
                    self.counters["captures_without_depth"] += 1
                    continue
                try:
                    device_ns = int(k4a.k4a_image_get_device_timestamp_usec(depth)) * 1000
                    system_ns = int(k4a.k4a_image_get_system_timestamp_nsec(depth))
                finally:
                    k4a.k4a_image_release(depth)
                self.clock.observe(device_ns, system_ns)
                queued = k4abt.k4abt_tracker_enqueue_capture(self.tracker.handle(), capture, 0)
                if queued == _WAIT_TIMEOUT:
                    self.counters["captures_dropped"] += 1  # the tracker's queue is full
                elif queued != _WAIT_SUCCEEDED:
                    raise SourceFailed(
                        f"source 'k4abt': the body tracker refused a capture "
                        f"(k4abt_tracker_enqueue_capture returned {queued})"
                    )
            finally:
                k4a.k4a_capture_release(capture)

    def _take_imu(self) -> None:
        """Every IMU sample the device has ready (never waiting)."""
        if not self._imu_on:
            return
        k4a = self._k4a
        for _ in range(_MAX_IMU_PER_POLL):
            sample = k4a.k4a_imu_sample_t()
            got = k4a.k4a_device_get_imu_sample(self.device.handle(), sample, 0)
            if got == _WAIT_TIMEOUT:
                return
            if got != _WAIT_SUCCEEDED:
                self.counters["imu_errors"] += 1
                self._imu_on = False  # frames go on without readings
                self._imu.clear()
                return
            self.counters["imu_samples"] += 1
            self._imu.append(
                (int(sample.acc_timestamp_usec) * 1000, np.array(sample.acc_sample.v, dtype=float))
            )

    def _accel_until(self, device_ns: int) -> NDArray[np.float64] | None:
        """The mean of the samples up to ``device_ns`` (those are used up), depth camera frame."""
        taken = []
        while self._imu and self._imu[0][0] <= device_ns:
            taken.append(self._imu.popleft()[1])
        if not taken:
            return None
        return np.asarray(self._accel_to_depth @ np.mean(taken, axis=0), dtype=np.float64)

    def _bodies(self, frame: Any) -> list[tuple[int, Any, Any, Any]]:
        k4abt = self._k4abt
        bodies = []
        for i in range(int(k4abt.k4abt_frame_get_num_bodies(frame))):
            skeleton = k4abt.k4abt_skeleton_t()
            if k4abt.k4abt_frame_get_body_skeleton(frame, i, skeleton) != 0:
                self.counters["skeletons_failed"] += 1
                continue
            body_id = int(k4abt.k4abt_frame_get_body_id(frame, i))
            pos, quat, conf = skeleton_arrays(skeleton, self._dtype)
            bodies.append((body_id, pos, quat, conf))
        return bodies

    def _frame(self, frame: Any, wall_minus_mono_ns: int) -> BodyFrame:
        device_ns = int(self._k4abt.k4abt_frame_get_device_timestamp_usec(frame)) * 1000
        mono = self.clock.to_host_ns(device_ns)
        host_ns = (mono if mono is not None else time.monotonic_ns()) + wall_minus_mono_ns
        bodies = self._bodies(frame)
        idx = select_receiver(
            self.state, host_ns / 1e9, [(b[0], b[1]) for b in bodies], self.ctx.receiver
        )
        body = None
        if idx is not None:
            bid, pos, quat, conf = bodies[idx]
            try:
                body = Body(
                    body_id=bid,
                    position_in_camera_m=pos,
                    orientation_in_camera_wxyz=quat,
                    confidence=conf,
                )
            except ValidationError:
                self.counters["bodies_rejected"] += 1  # e.g. a joint beyond 10 m
        self._seq += 1
        return BodyFrame(
            sensor_id=self.ctx.sensor_id,
            seq=self._seq,
            sensor_time_ns=device_ns,
            host_time_ns=host_ns,
            bodies_in_view=len(bodies),
            body=body,
            accel_in_camera_mps2=self._accel_until(device_ns),
        )

    def poll(self, now_ns: int) -> list[BodyFrame]:
        """Body frames the tracker has finished since the last poll (never blocks)."""
        k4abt = self._k4abt
        self._take_captures()
        self._take_imu()
        wall_minus_mono_ns = time.time_ns() - time.monotonic_ns()
        out = []
        for _ in range(_MAX_PER_POLL):
            frame = k4abt.k4abt_frame_t()
            got = k4abt.k4abt_tracker_pop_result(self.tracker.handle(), frame, 0)
            if got == _WAIT_TIMEOUT:
                break
            if got != _WAIT_SUCCEEDED:
                raise SourceFailed(
                    f"source 'k4abt': the body tracker failed (k4abt_tracker_pop_result "
                    f"returned {got})"
                )
            try:
                out.append(self._frame(frame, wall_minus_mono_ns))
            finally:
                k4abt.k4abt_frame_release(frame)
        return out

    def close(self) -> None:
        """Tracker first (shut down, then destroyed), then the cameras and the device."""
        tracker, self.tracker = self.tracker, None
        if tracker is not None and tracker.is_valid():
            tracker.shutdown()
            tracker.destroy()
        device, self.device = self.device, None
        if device is not None:
            self._imu_on = False
            device.close()  # pykinect's close stops the IMU, then the cameras


def _import_pykinect() -> tuple[Any, Any, Any]:
    """``pykinect_azure`` and its two ctypes modules; :class:`SourceUnavailable` saying how
    to install them."""
    try:
        import pykinect_azure as pk
        from pykinect_azure.k4a import _k4a
        from pykinect_azure.k4abt import _k4abt
    except ImportError as exc:
        raise SourceUnavailable(
            f"source 'k4abt' cannot import pykinect_azure ({exc}): install Microsoft's k4a 1.4 "
            "and k4abt 1.1 packages (deploy/README.md), then `pip install 'handover[k4abt]'`"
        ) from None
    return pk, _k4a, _k4abt


def preflight(settings: Settings) -> None:
    """The wrapper and the SDK's libraries are there (no device is opened): ``ValueError``."""
    try:
        _import_pykinect()
    except SourceUnavailable as exc:
        raise ValueError(str(exc)) from None
    for name, lib in (
        ("k4a_library", settings.k4a_library),
        ("k4abt_library", settings.k4abt_library),
    ):
        if lib is not None and not lib.is_file():
            raise ValueError(f"source 'k4abt': {name} {lib} does not exist")


def open_source(settings: Settings, ctx: SourceContext) -> LiveFrames:
    return LiveFrames(settings, ctx)
