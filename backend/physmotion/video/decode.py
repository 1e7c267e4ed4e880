"""Video decoding with PyAV: probe a file, stream its frames upright, fetch one frame by index.

Frames are decoded one at a time and never all held in memory. Time comes from each frame's
presentation timestamp (pts), so variable-frame-rate footage keeps its real timing.
Rotation: phones store a display matrix instead of rotating pixels; `rotation_deg` is the
counter-clockwise rotation (PyAV's `VideoFrame.rotation`) that every decoded image gets before
it is returned, so `width`, `height` and all images are as a player shows them.
Images are (H, W, 3) uint8 RGB.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

try:
    import av
except ImportError as e:  # `av` lives in the optional `video`/`detect` install groups
    raise ImportError(
        f"video decoding needs PyAV ({e}); install with `pip install 'physmotion[video]'` or run scripts/setup"
    ) from None


class VideoError(ValueError):
    """A file cannot be used as a video: says what is wrong with it and what to do."""


@dataclass(frozen=True)
class VideoInfo:
    """What a video holds, as displayed (after rotation)."""

    path: str
    width: int
    height: int
    coded_size: tuple[int, int]  # (W, H) as stored, before rotation
    rotation_deg: int  # counter-clockwise rotation applied for display: 0, 90, 180 or -90
    fps: float  # average rate: frames per second over the whole stream
    frame_count: int  # from the container's packets (a decode confirms it)
    timestamps_s: np.ndarray = field(repr=False)  # (T,) presentation time of each frame, first frame at 0
    pts: np.ndarray = field(repr=False)  # (T,) int64 stream timestamps, sorted (for seeking)
    codec: str = ""
    container_format: str = ""

    @property
    def duration_s(self) -> float:
        return float(self.timestamps_s[-1] + 1.0 / self.fps) if self.frame_count else 0.0

    @property
    def variable_frame_rate(self) -> bool:
        """True when frame intervals differ by more than 10 % from their median."""
        if self.frame_count < 3:
            return False
        dt = np.diff(self.timestamps_s)
        med = float(np.median(dt))
        return bool(med > 0 and np.max(np.abs(dt - med)) > 0.1 * med)


@dataclass(frozen=True)
class Frame:
    index: int
    time_s: float
    image: np.ndarray  # (H, W, 3) uint8 RGB, upright


def _open(path: str):
    """av.open with errors turned into VideoError."""
    if not os.path.exists(path):
        raise VideoError(f"{path}: no such file; expected a video file (mp4, mov, webm, mkv)")
    if os.path.isdir(path):
        raise VideoError(f"{path}: is a folder; expected a video file (mp4, mov, webm, mkv)")
    if os.path.getsize(path) == 0:
        raise VideoError(f"{path}: the file is empty (0 bytes); expected a video with at least one frame")
    try:
        return av.open(path, metadata_errors="ignore")
    except av.error.EOFError:
        raise VideoError(
            f"{path}: the file ends before any video frame (a zero-frame or truncated video); "
            "expected a video with at least one frame: re-export or re-download it"
        ) from None
    except (av.error.FFmpegError, UnicodeDecodeError) as e:
        raise VideoError(
            f"{path}: not a readable video ({e}); it is not a video, or it is truncated "
            "(an mp4/mov cut short loses its index); expected mp4, mov, webm or mkv"
        ) from None


def _video_stream(container, path: str):
    """The first video stream, checked to be decodable."""
    if not container.streams.video:
        kinds = [s.type for s in container.streams]
        if not kinds:
            raise VideoError(
                f"{path}: the container holds no streams (a zero-frame video); expected a video with at least one frame"
            )
        if all(k == "audio" for k in kinds):
            raise VideoError(
                f"{path}: audio only ({len(kinds)} audio stream(s), no video stream); "
                "expected a file with a video track"
            )
        raise VideoError(f"{path}: no video stream (streams: {', '.join(kinds)}); expected a file with a video track")
    stream = container.streams.video[0]
    if stream.codec_context is None:
        raise VideoError(
            f"{path}: unsupported video codec (FFmpeg does not know this stream's codec); "
            "this PyAV build cannot decode it. "
            "Re-encode to H.264 or VP9, e.g. `ffmpeg -i IN -c:v libx264 OUT.mp4`"
        )
    return stream


def _packet_pts(container, stream, path: str) -> list[int]:
    """Presentation timestamps of all video packets (demux only, no decoding), sorted."""
    pts: list[int] = []
    try:
        for packet in container.demux(stream):
            if packet.size == 0:
                continue  # flush packet
            pts.append(packet.pts if packet.pts is not None else (pts[-1] + 1 if pts else 0))
    except av.error.FFmpegError as e:
        raise VideoError(
            f"{path}: the file is truncated or corrupt after {len(pts)} frames ({e}); re-export or re-download it"
        ) from None
    return sorted(pts)


def _first_frame(container, stream, path: str):
    try:
        for frame in container.decode(stream):
            return frame
    except av.error.DecoderNotFoundError:
        raise VideoError(
            f"{path}: unsupported video codec {stream.codec_context.name!r}; this PyAV build has no decoder for it. "
            "Re-encode to H.264 or VP9, e.g. `ffmpeg -i IN -c:v libx264 OUT.mp4`"
        ) from None
    except av.error.FFmpegError as e:
        raise VideoError(f"{path}: the first frame cannot be decoded ({e}); the file is truncated or corrupt") from None
    return None


def _rotation(frame) -> int:
    """Display rotation of a decoded frame, snapped to a multiple of 90 degrees."""
    rot = int(round((frame.rotation or 0) / 90.0)) * 90
    return ((rot + 180) % 360) - 180 if rot % 360 != 180 else 180


def probe(path: str | os.PathLike) -> VideoInfo:
    """Open, check and describe a video; raises VideoError for anything unusable."""
    path = os.fspath(path)
    with _open(path) as container:
        stream = _video_stream(container, path)
        pts = _packet_pts(container, stream, path)
        if not pts:
            raise VideoError(f"{path}: the video stream has zero frames; expected a video with at least one frame")
        indexed = int(stream.frames or 0)
        if indexed > len(pts):
            raise VideoError(
                f"{path}: truncated: the index lists {indexed} frames but only {len(pts)} are in the file; "
                "re-export or re-download it"
            )
        container.seek(0)
        first = _first_frame(container, stream, path)
        if first is None:
            raise VideoError(f"{path}: no frame could be decoded from {len(pts)} packets (zero frames or corrupt data)")
        tb = float(stream.time_base) if stream.time_base else 1.0 / float(stream.average_rate or 30)
        t = (np.asarray(pts, dtype=np.float64) - pts[0]) * tb
        fps = _average_fps(t, stream)
        _check_not_cut_short(container, stream, t, fps, path)
        rot = _rotation(first)
        w, h = first.width, first.height
        disp = (h, w) if rot in (90, -90) else (w, h)
        return VideoInfo(
            path=path,
            width=disp[0],
            height=disp[1],
            coded_size=(w, h),
            rotation_deg=rot,
            fps=fps,
            frame_count=len(pts),
            timestamps_s=t,
            pts=np.asarray(pts, dtype=np.int64),
            codec=stream.codec_context.name,
            container_format=container.format.name,
        )


def _average_fps(t: np.ndarray, stream) -> float:
    """Frames per second: from the timestamps when there are enough, else the stream's rate."""
    if len(t) >= 2 and t[-1] > 0:
        return float((len(t) - 1) / t[-1])
    rate = stream.average_rate or stream.guessed_rate or stream.base_rate
    return float(rate) if rate else 30.0


def _check_not_cut_short(container, stream, t: np.ndarray, fps: float, path: str) -> None:
    """Containers without a frame index (mkv, webm) show truncation only as missing time."""
    if stream.frames:
        return  # indexed containers were checked against their index
    if stream.duration and stream.time_base:
        declared_s = float(stream.duration * stream.time_base)
    elif container.duration:
        declared_s = container.duration / 1e6  # all streams; audio may run a little longer
    else:
        return
    have_s = float(t[-1]) + 1.0 / fps
    if declared_s - have_s > max(1.0, 0.1 * declared_s):
        raise VideoError(
            f"{path}: truncated: the header says {declared_s:.2f} s but the video frames end at {have_s:.2f} s; "
            "re-export or re-download it"
        )


def _to_image(frame, out_size: tuple[int, int] | None, rotation: int) -> np.ndarray:
    """Decoded frame -> (H, W, 3) uint8 RGB, resized to out_size (W, H, upright) and rotated upright."""
    if out_size is None:
        img = frame.to_ndarray(format="rgb24")
    else:
        w, h = (out_size[1], out_size[0]) if rotation in (90, -90) else out_size
        img = frame.reformat(width=w, height=h, format="rgb24", interpolation="AREA").to_ndarray()
    if rotation:
        img = np.ascontiguousarray(np.rot90(img, k=rotation // 90))
    return img


def scaled_size(info: VideoInfo, max_side: int | None) -> tuple[int, int]:
    """(W, H) upright, scaled down (never up) so that the longer side is at most max_side; even sizes."""
    w, h = info.width, info.height
    if not max_side or max(w, h) <= max_side:
        return w, h
    s = max_side / max(w, h)
    return max(2, int(round(w * s / 2)) * 2), max(2, int(round(h * s / 2)) * 2)


class Video:
    """A video file opened for streaming. Use as a context manager or call close()."""

    def __init__(self, path: str | os.PathLike):
        self.info = probe(path)
        self.path = self.info.path

    def __enter__(self) -> "Video":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Nothing is held open between calls; kept for a uniform lifetime."""

    def __len__(self) -> int:
        return self.info.frame_count

    def frames(
        self, start: int = 0, stop: int | None = None, *, size: tuple[int, int] | None = None
    ) -> Iterator[Frame]:
        """Stream frames start..stop-1, upright, optionally resized to size (W, H).

        Raises VideoError when the frame size changes mid-stream or the data ends early.
        """
        n = self.info.frame_count
        stop = n if stop is None else min(stop, n)
        if not 0 <= start < max(stop, 1) or start >= n:
            raise VideoError(f"{self.path}: frame range {start}..{stop} is outside the video's {n} frames (0..{n - 1})")
        if size is not None and (self.info.width, self.info.height) == tuple(size):
            size = None
        with av.open(self.path, metadata_errors="ignore") as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            if start > 0:
                container.seek(int(self.info.pts[start]), stream=stream, backward=True)
            yield from self._decode(container, stream, start, stop, size)

    def _decode(self, container, stream, start: int, stop: int, size) -> Iterator[Frame]:
        """Decode from the current position; frames before `start` (after a seek) are skipped."""
        ts, pts = self.info.timestamps_s, self.info.pts
        coded = self.info.coded_size
        seq = 0  # decode-order index, used when reading from the start
        emitted = start
        try:
            for frame in container.decode(stream):
                if (frame.width, frame.height) != coded:
                    raise VideoError(
                        f"{self.path}: the frame size changes mid-stream at frame {max(seq, emitted)}: "
                        f"{coded[0]}x{coded[1]} -> {frame.width}x{frame.height}; expected one size throughout. "
                        f"Re-encode at one size, e.g. `ffmpeg -i IN -vf scale={coded[0]}:{coded[1]} OUT.mp4`"
                    )
                if start == 0 or frame.pts is None:
                    index = seq
                    seq += 1
                else:
                    index = int(np.searchsorted(pts, frame.pts))
                    if index < start:
                        continue
                if index >= stop:
                    return
                time_s = float(ts[index]) if index < len(ts) else float(ts[-1] + (index - len(ts) + 1) / self.info.fps)
                yield Frame(index=index, time_s=time_s, image=_to_image(frame, size, self.info.rotation_deg))
                emitted = index + 1
        except av.error.FFmpegError as e:
            raise VideoError(
                f"{self.path}: the file is truncated or corrupt at frame {emitted} ({e}); re-export or re-download it"
            ) from None
        if emitted < stop:
            raise VideoError(
                f"{self.path}: truncated: only {emitted} of {stop} frames could be decoded; re-export or re-download it"
            )

    def frame(self, index: int, *, size: tuple[int, int] | None = None) -> np.ndarray:
        """One frame (H, W, 3) uint8 by index (seeks to the keyframe before it)."""
        if not 0 <= index < self.info.frame_count:
            raise VideoError(
                f"{self.path}: frame {index} is outside the video's {self.info.frame_count} frames "
                f"(0..{self.info.frame_count - 1})"
            )
        for f in self.frames(index, index + 1, size=size):
            return f.image
        raise VideoError(f"{self.path}: frame {index} could not be decoded")
