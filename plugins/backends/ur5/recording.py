"""Recording of a ur5 run (frames, poses, commands) and reading it back for replay.

A recording folder holds

* ``log.jsonl``: one JSON object per observation: ``step``, ``kind`` (``reset``, ``apply``,
  ``move``), ``t`` (clock time, s), ``r`` (6,) measured grasped DOFs in the cell frame,
  ``tcp`` (2, 6) measured TCP poses in each base frame, ``u_commanded``, ``u_sent`` (after
  the safety layer), ``u_applied`` (measured change of r), ``saturated``, ``clamped``,
  ``dry_run``, ``frame`` (the PNG file name, or the frame index in the video, or null);
* ``frames/000000.png ...`` (``frames: png``) or ``frames.mp4`` (``frames: video``);
* ``meta.json``: the backend config and the DOF names.

:class:`ReplayLog` reads it back; ``camera_sources.ReplayCamera`` and ``arms.ReplayArm`` turn
it into a camera and arms again, so a recorded run can be fed through other centerline
extractors and features offline.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.data import to_jsonable
from rodexp.interfaces import RodexpError

__all__ = ["Recorder", "ReplayLog", "RecordingError", "TornRecordingWarning", "read_log"]


class Recorder:
    """Appends observations to a recording folder (see the module docstring)."""

    def __init__(self, path: str | Path, frames: str = "png", fps: float = 2.0,
                 meta: dict[str, Any] | None = None) -> None:
        if frames not in ("png", "video", "none"):
            raise ValueError(f"record_frames {frames!r} not in ('png', 'video', 'none')")
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.frames = frames
        self.fps = float(fps)
        log = self.path / "log.jsonl"
        torn = log.is_file() and log.stat().st_size > 0 and not log.read_bytes().endswith(b"\n")
        self._log = open(log, "a", buffering=1)  # noqa: SIM115
        if torn:  # a crashed recording's cut-off line stays a line of its own
            self._log.write("\n")
        self._video: Any = None
        self.n_frames = 0
        if self.frames == "png":
            (self.path / "frames").mkdir(exist_ok=True)
            self.n_frames = len(list((self.path / "frames").glob("*.png")))
        if meta is not None:
            (self.path / "meta.json").write_text(json.dumps(to_jsonable(meta), indent=2))

    def _write_frame(self, image: np.ndarray | None) -> Any:
        if image is None or self.frames == "none":
            return None
        import cv2

        idx = self.n_frames
        self.n_frames += 1
        if self.frames == "png":
            name = f"frames/{idx:06d}.png"
            cv2.imwrite(str(self.path / name), image)
            return name
        if self._video is None:
            h, w = image.shape[:2]
            fourcc = cv2.VideoWriter_fourcc(*"mp4v")
            self._video = cv2.VideoWriter(str(self.path / "frames.mp4"), fourcc, self.fps,
                                          (w, h))
        self._video.write(image)
        return idx

    def log(self, entry: dict[str, Any], image: np.ndarray | None = None) -> None:
        entry = dict(entry)
        entry["frame"] = self._write_frame(image)
        self._log.write(json.dumps(to_jsonable(entry)) + "\n")

    def close(self) -> None:
        if self._video is not None:
            self._video.release()
            self._video = None
        if not self._log.closed:
            self._log.close()


class RecordingError(RodexpError, FileNotFoundError):
    """A recording folder that is missing or damaged (named with the file and line)."""


class TornRecordingWarning(UserWarning):
    """The last line of a ``log.jsonl`` was cut off (a recording that ended in a crash)."""


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """The entries of a ``log.jsonl``. A torn LAST line (what a crash while writing leaves)
    is skipped with a :class:`TornRecordingWarning`; a bad line anywhere else means a damaged
    file: RecordingError naming the file and the line."""
    import warnings

    path = Path(path)
    lines = path.read_text(errors="replace").split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    entries = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
            if not isinstance(entry, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            if n == len(lines):
                warnings.warn(
                    f"{path}: the last line ({n}) is incomplete ({len(line)} characters, "
                    f"{exc}): the recording ended while it was written; replaying the "
                    f"{len(entries)} complete entries", TornRecordingWarning, stacklevel=3)
                break
            raise RecordingError(f"{path}: line {n} of {len(lines)} is not a JSON object "
                                 f"({exc}); the file is damaged") from None
        entries.append(entry)
    return entries


class ReplayLog:
    """A recording read back: ``entries`` (dicts), ``frame(entry)`` the BGR frame."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise RecordingError(f"no recording folder {self.path} (no such folder)")
        log = self.path / "log.jsonl"
        if not log.is_file():
            raise RecordingError(f"no recording in {self.path} (log.jsonl missing)")
        self.entries = read_log(log)
        meta = self.path / "meta.json"
        try:
            self.meta = json.loads(meta.read_text()) if meta.is_file() else {}
        except json.JSONDecodeError as exc:
            raise RecordingError(f"{meta}: not valid JSON ({exc})") from None
        self._video: Any = None
        self._video_pos = 0

    @property
    def R(self) -> np.ndarray:
        return np.array([e["r"] for e in self.entries], dtype=float)

    def tcp(self, arm: int) -> list[list[float]]:
        return [e["tcp"][arm] for e in self.entries]

    def frame(self, entry: dict[str, Any]) -> np.ndarray | None:
        import cv2

        f = entry.get("frame")
        if f is None:
            return None
        if isinstance(f, str):
            return cv2.imread(str(self.path / f), cv2.IMREAD_COLOR)
        if self._video is None or int(f) != self._video_pos:
            if self._video is None:
                self._video = cv2.VideoCapture(str(self.path / "frames.mp4"))
            self._video.set(cv2.CAP_PROP_POS_FRAMES, int(f))
            self._video_pos = int(f)
        ok, img = self._video.read()
        self._video_pos += 1
        return img if ok else None

    def __iter__(self):
        for e in self.entries:
            yield e, self.frame(e)

    def close(self) -> None:
        if self._video is not None:
            self._video.release()
            self._video = None
