"""Camera sources of the ur5 backend, one interface: ``read(newer_than, timeout_s) -> Frame``.

* :class:`VideoCaptureSource`: ``cv2.VideoCapture`` on a device index (``"0"``), a stream
  URL (``rtsp://...``, ``http://...``) or a video file. Devices and streams are read by a
  background thread that keeps only the newest frame and its capture time, so a frame is
  never one from the driver's buffer (which would be stale); a file is read in order.
* :class:`FolderSource`: the image files of a folder (png, jpg, bmp, tif), in name order.
* :class:`ReplayCamera`: the frames a recording saved (``recording.py``), in order.
* :class:`SimulatedCamera`: renders the simulated cell's rod with the sim ``Camera``.

``Frame.image`` is a BGR uint8 array or None (no frame: end of a folder, camera lost);
``Frame.stamp`` the capture time on the backend's clock; ``Frame.info`` extras (the
simulated camera puts ``centerline_px`` there: the true centerline in pixels).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .arms import Clock, ReplayExhausted

__all__ = ["Frame", "CameraSource", "VideoCaptureSource", "FolderSource", "ReplayCamera",
           "SimulatedCamera", "open_source", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class Frame:
    image: np.ndarray | None
    stamp: float | None
    info: dict[str, Any] = field(default_factory=dict)


class CameraSource(Protocol):
    def read(self, newer_than: float | None = None, timeout_s: float = 1.0) -> Frame: ...

    def close(self) -> None: ...


class VideoCaptureSource:
    """``cv2.VideoCapture`` on a device index, a URL or a video file (see module docstring)."""

    def __init__(self, spec: str | int, clock: Clock, width: int = 0, height: int = 0,
                 fps: float = 0.0, threaded: bool | None = None) -> None:
        import cv2

        self.clock = clock
        target: Any = int(spec) if str(spec).isdigit() else str(spec)
        self.cap = cv2.VideoCapture(target)
        if not self.cap.isOpened():
            raise OSError(f"camera {spec!r} cannot be opened by cv2.VideoCapture")
        if width:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps:
            self.cap.set(cv2.CAP_PROP_FPS, fps)
        is_file = isinstance(target, str) and Path(target).is_file()
        self.threaded = (not is_file) if threaded is None else threaded
        self._latest = Frame(None, None)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self.threaded:
            self._thread = threading.Thread(target=self._run, name="rodexp-camera", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ok, img = self.cap.read()
            stamp = self.clock.now()
            if not ok:
                self._stop.wait(0.01)
                continue
            with self._cond:
                self._latest = Frame(img, stamp)
                self._cond.notify_all()

    def read(self, newer_than: float | None = None, timeout_s: float = 1.0) -> Frame:
        if not self.threaded:
            ok, img = self.cap.read()
            return Frame(img if ok else None, self.clock.now() if ok else None)
        deadline = self.clock.now() + timeout_s
        with self._cond:
            while True:
                f = self._latest
                if f.image is not None and (newer_than is None or f.stamp > newer_than):
                    return f
                left = deadline - self.clock.now()
                if left <= 0:
                    return f  # possibly stale or None: the watchdog decides
                self._cond.wait(left)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.cap is not None:
            self.cap.release()
            self.cap = None


class FolderSource:
    """The image files of ``path`` in name order; ``loop`` starts over at the end, else
    frames after the last are None (the watchdog then stops the arms)."""

    def __init__(self, path: str | Path, clock: Clock, loop: bool = False) -> None:
        self.files = sorted(p for p in Path(path).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise OSError(f"no image files ({', '.join(IMAGE_SUFFIXES)}) in {path}")
        self.clock = clock
        self.loop = loop
        self.i = 0

    def read(self, newer_than: float | None = None, timeout_s: float = 1.0) -> Frame:
        import cv2

        if self.i >= len(self.files):
            if not self.loop:
                return Frame(None, None)
            self.i = 0
        path = self.files[self.i]
        self.i += 1
        return Frame(cv2.imread(str(path), cv2.IMREAD_COLOR), self.clock.now(),
                     {"file": str(path)})

    def close(self) -> None:
        pass


class ReplayCamera:
    """The frames of a recording (``recording.ReplayLog``), one per read, in order."""

    def __init__(self, record_dir: str | Path, clock: Clock) -> None:
        from .recording import ReplayLog

        self.log = ReplayLog(record_dir)
        self.entries = [e for e in self.log.entries if e.get("frame") is not None]
        self.clock = clock
        self.i = 0

    def read(self, newer_than: float | None = None, timeout_s: float = 1.0) -> Frame:
        if self.i >= len(self.entries):
            raise ReplayExhausted(f"replay camera: all {len(self.entries)} frames used")
        e = self.entries[self.i]
        self.i += 1
        return Frame(self.log.frame(e), self.clock.now(), {"step": e.get("step")})

    def close(self) -> None:
        self.log.close()


class SimulatedCamera:
    """Renders the simulated cell's rod (``cell.observe()``) with the sim camera.

    Test hooks: ``freeze()`` -- from now on every read returns the last frame with its old
    time stamp (a camera that stopped delivering); ``blackout(True)`` -- black frames;
    ``drop(True)`` -- no frames (None).
    """

    def __init__(self, cell: Any, clock: Clock) -> None:
        self.cell = cell
        self.clock = clock
        self._frozen: Frame | None = None
        self._last: Frame | None = None
        self.black = False
        self.dropped = False
        self.n_reads = 0

    def freeze(self) -> None:
        self._frozen = self._last

    def blackout(self, on: bool = True) -> None:
        self.black = on

    def drop(self, on: bool = True) -> None:
        self.dropped = on

    def read(self, newer_than: float | None = None, timeout_s: float = 1.0) -> Frame:
        self.n_reads += 1
        if self._frozen is not None:
            return self._frozen
        if self.dropped:
            return Frame(None, None)
        img, info = self.cell.observe()
        if self.black:
            img = np.zeros_like(img)
        self._last = Frame(img, self.clock.now(), info)
        return self._last

    def close(self) -> None:
        pass


def open_source(spec: str, clock: Clock, width: int = 0, height: int = 0, fps: float = 0.0,
                loop: bool = False) -> CameraSource:
    """A device index (``"0"``), a URL, a video file or a folder of frames."""
    if not str(spec).strip():
        raise OSError("ur5 backend: camera.source is empty (device index, URL or folder)")
    p = Path(str(spec)).expanduser()
    if p.is_dir():
        return FolderSource(p, clock, loop=loop)
    return VideoCaptureSource(spec, clock, width, height, fps)
