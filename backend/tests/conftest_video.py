"""Small videos written with PyAV for the video and detection tests (imported, not a pytest conftest)."""

from __future__ import annotations

import re
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

SAMPLES = Path(__file__).resolve().parents[1] / "data" / "samples"
SAMPLE_VIDEO = SAMPLES / "pose2sim_single_person_cam01.mp4"


def pattern(i: int, w: int, h: int) -> np.ndarray:
    """(h, w, 3) uint8 frame whose top-left quadrant is bright, with frame number i in its grey level."""
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 2] = (i * 7) % 256
    img[: h // 2, : w // 2] = 255  # marks the top-left corner, to check rotation
    return img


def write_video(
    path: Path,
    *,
    codec: str = "libx264",
    n: int = 10,
    size=(64, 48),
    fps: int = 10,
    rotation: int | None = None,
    pts_ms: list[int] | None = None,
    options=None,
    stream_options=None,
    noise=False,
) -> Path:
    """Encode n frames of `pattern` (or noise) at size (W, H); pts_ms gives variable timing in milliseconds.

    options go to the container (e.g. movflags), stream_options to the encoder (e.g. g: GOP size).
    """
    w, h = size
    with av.open(str(path), "w", options=options or {}) as c:
        s = c.add_stream(codec, rate=fps, options=stream_options or {})
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        if pts_ms is not None:
            s.time_base = Fraction(1, 1000)
            s.codec_context.time_base = Fraction(1, 1000)
        if rotation is not None:
            s.set_display_rotation(rotation)
        rng = np.random.default_rng(0)
        for i in range(n):
            img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8) if noise else pattern(i, w, h)
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            if pts_ms is not None:
                frame.pts = pts_ms[i]
                frame.time_base = Fraction(1, 1000)
            for p in s.encode(frame):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def write_audio_only(path: Path) -> Path:
    with av.open(str(path), "w") as c:
        s = c.add_stream("aac", rate=16000)
        s.layout = "mono"
        t = np.arange(1024 * 8) / 16000
        samples = (0.2 * np.sin(2 * np.pi * 440 * t)).astype(np.float32)[None]
        for k in range(8):
            f = av.AudioFrame.from_ndarray(samples[:, k * 1024 : (k + 1) * 1024], format="fltp", layout="mono")
            f.sample_rate = 16000
            for p in s.encode(f):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def write_zero_frames(path: Path) -> Path:
    """A container with its header written and no frame (PyAV's mp4 muxer then drops the empty track)."""
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=10)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        c.start_encoding()
    return path


def write_truncated(path: Path, src: Path) -> Path:
    data = src.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def write_unknown_codec(path: Path, tmp: Path) -> Path:
    """An AVI whose FourCC is patched to one no decoder knows."""
    src = write_video(tmp / "mpeg4.avi", codec="mpeg4", n=5)
    data = src.read_bytes()
    assert re.search(rb"FMP4", data), "expected the AVI to carry the FMP4 FourCC"
    path.write_bytes(data.replace(b"FMP4", b"QQQQ"))
    return path


def write_size_change(path: Path, tmp: Path) -> Path:
    """MPEG-TS segments of two sizes, concatenated (what a stream that switches resolution looks like)."""
    a = write_video(tmp / "a.ts", n=6, size=(64, 48))
    b = write_video(tmp / "b.ts", n=6, size=(96, 64))
    path.write_bytes(a.read_bytes() + b.read_bytes())
    return path
