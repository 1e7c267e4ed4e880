"""Measurements for docs/user/cli.md ("detect"): detection speed per video and detection size, decode memory.

    nice -n 10 .venv/bin/python -m physmotion.bench.tools.measure_video speed VIDEO [VIDEO ...] [--sides 0,1280,960,640]
    nice -n 10 .venv/bin/python -m physmotion.bench.tools.measure_video memory [--seconds 10] [--size 3840x2160]

speed: frames per second of decoding alone and of `detect_video` (decode + resize + MediaPipe
+ tracking), per max_side (0: frames as they are). memory: writes a synthetic noisy 4k H.264 video,
streams it through `Video.frames` and reports the resident set size along the way (Linux).
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from physmotion.video.decode import Video, scaled_size


def rss_mb() -> float:
    """Current resident set size, MiB (from /proc/self/statm)."""
    pages = int(open("/proc/self/statm").read().split()[1])
    return pages * resource.getpagesize() / 2**20


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def speed(videos: list[str], sides: list[int]) -> None:
    from physmotion.video.detect import detect_video

    for path in videos:
        v = Video(path)
        info = v.info
        for side in sides:
            size = scaled_size(info, side or None)
            t = time.perf_counter()
            n = sum(1 for _ in v.frames(size=size))
            dec = n / (time.perf_counter() - t)
            t = time.perf_counter()
            doc = detect_video(path, max_side=side or None)
            fps = len(doc["frames"]) / (time.perf_counter() - t)
            s = doc["source"]
            print(
                f"{Path(path).name:36s} {info.width}x{info.height} {info.codec:5s} max_side={side or 'full':>5}"
                f" ({size[0]}x{size[1]}): decode {dec:6.1f} fps, detect {fps:5.1f} fps, "
                f"{len(doc['frames']) - len(s['frames_without_person'])}/{len(doc['frames'])} frames with the subject",
                flush=True,
            )


def write_noise_video(path: Path, size: tuple[int, int], seconds: float, fps: int = 30) -> None:
    """Moving noise (hard to compress, so the decoder works for real), H.264 ultrafast."""
    import av

    w, h = size
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (h + 64, w + 64, 3), dtype=np.uint8)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps, options={"preset": "ultrafast", "crf": "28"})
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        for i in range(int(seconds * fps)):
            dx, dy = (3 * i) % 64, (2 * i) % 64
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(base[dy : dy + h, dx : dx + w]), format="rgb24")
            for p in s.encode(frame):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def memory(seconds: float, size: tuple[int, int]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "noise_4k.mp4"
        t = time.perf_counter()
        write_noise_video(path, size, seconds)
        print(
            f"wrote {path.name}: {size[0]}x{size[1]}, {seconds} s, {path.stat().st_size / 2**20:.0f} MiB "
            f"in {time.perf_counter() - t:.0f} s",
            flush=True,
        )
        base = rss_mb()
        v = Video(path)
        print(f"after probe: rss {rss_mb():.0f} MiB (before: {base:.0f})", flush=True)
        for label, out_size in (("full size", None), ("shrunk to 960", scaled_size(v.info, 960))):
            t = time.perf_counter()
            marks = []
            for f in v.frames(size=out_size):
                if f.index % 100 == 0 or f.index == v.info.frame_count - 1:
                    marks.append((f.index, round(rss_mb())))
            dt = time.perf_counter() - t
            print(
                f"decode {label}: {v.info.frame_count / dt:.1f} fps; rss (frame, MiB): {marks}; "
                f"peak so far {peak_mb():.0f} MiB",
                flush=True,
            )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    sp = sub.add_parser("speed")
    sp.add_argument("videos", nargs="+")
    sp.add_argument("--sides", default="0,1280,960,640")
    mp = sub.add_parser("memory")
    mp.add_argument("--seconds", type=float, default=10.0)
    mp.add_argument("--size", default="3840x2160")
    args = ap.parse_args(argv)
    if args.what == "speed":
        speed(args.videos, [int(s) for s in args.sides.split(",")])
    else:
        memory(args.seconds, tuple(int(v) for v in args.size.split("x")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
