"""physmotion.video.decode on small videos written here with PyAV, and on the in-repo sample."""

from __future__ import annotations

import numpy as np
import pytest
from conftest_video import (
    SAMPLE_VIDEO,
    write_audio_only,
    write_size_change,
    write_truncated,
    write_unknown_codec,
    write_video,
    write_zero_frames,
)

from physmotion.video.decode import Video, VideoError, probe, scaled_size


@pytest.mark.parametrize(
    "ext,codec",
    [("mp4", "libx264"), ("mov", "libx264"), ("mkv", "libx264"), ("webm", "libvpx-vp9"), ("mkv", "libsvtav1")],
)
def test_containers_and_codecs_decode_every_frame(tmp_path, ext, codec):
    size = (64, 64) if codec == "libsvtav1" else (64, 48)
    path = write_video(tmp_path / f"clip.{ext}", codec=codec, n=12, size=size)
    info = probe(path)
    assert (info.width, info.height, info.frame_count) == (size[0], size[1], 12)
    assert info.fps == pytest.approx(10.0)
    assert not info.variable_frame_rate
    frames = list(Video(path).frames())
    assert [f.index for f in frames] == list(range(12))
    assert np.allclose([f.time_s for f in frames], np.arange(12) / 10.0)
    assert frames[0].image.shape == (size[1], size[0], 3) and frames[0].image.dtype == np.uint8


@pytest.mark.parametrize("ext,codec", [("mp4", "libx264"), ("mkv", "libx264"), ("webm", "libvpx-vp9")])
def test_frame_by_index_matches_streamed_frame(tmp_path, ext, codec):
    path = write_video(
        tmp_path / f"clip.{ext}", codec=codec, n=25, stream_options={"g": "8"}
    )  # a keyframe every 8 frames
    video = Video(path)
    streamed = {f.index: f.image for f in video.frames()}
    for i in (0, 7, 13, 24):
        # the blue channel encodes the frame number (7 grey levels a frame)
        assert abs(int(video.frame(i)[-1, -1, 2]) - int(streamed[i][-1, -1, 2])) <= 2
        assert abs(int(streamed[i][-1, -1, 2]) - (i * 7) % 256) <= 6
    assert [f.index for f in video.frames(10, 14)] == [10, 11, 12, 13]


@pytest.mark.parametrize("rotation,bright_corner", [(90, (-1, 0)), (-90, (0, -1)), (180, (-1, -1))])
def test_rotation_flag_turns_frames_upright(tmp_path, rotation, bright_corner):
    path = write_video(tmp_path / "phone.mp4", n=3, size=(64, 48), rotation=rotation)
    info = probe(path)
    assert info.rotation_deg == rotation
    expect = (64, 48) if rotation == 180 else (48, 64)
    assert (info.width, info.height) == expect and info.coded_size == (64, 48)
    img = Video(path).frame(0)
    assert img.shape == (expect[1], expect[0], 3)
    # the bright top-left quadrant of the stored frame, after a counter-clockwise turn by `rotation`
    r, c = bright_corner
    assert img[r, c, 0] > 200 and img[0, 0, 0] < 50


def test_variable_frame_rate_keeps_real_timestamps(tmp_path):
    pts_ms = [0, 100, 150, 400, 450, 500, 900, 1000, 1033, 1066]
    for ext in ("mkv", "mp4"):
        path = write_video(tmp_path / f"vfr.{ext}", n=10, pts_ms=pts_ms)
        info = probe(path)
        assert info.variable_frame_rate
        assert np.allclose(info.timestamps_s, np.array(pts_ms) / 1000.0, atol=1e-3)
        assert np.allclose([f.time_s for f in Video(path).frames()], np.array(pts_ms) / 1000.0, atol=1e-3)
        assert info.fps == pytest.approx(9 / 1.066, rel=1e-3)


def test_resize_on_decode_and_scaled_size(tmp_path):
    path = write_video(tmp_path / "big.mp4", n=3, size=(320, 180))
    info = probe(path)
    assert scaled_size(info, 160) == (160, 90)
    assert scaled_size(info, 1000) == (320, 180)
    imgs = [f.image for f in Video(path).frames(size=(160, 90))]
    assert imgs[0].shape == (90, 160, 3)


def test_sample_video_probes():
    info = probe(SAMPLE_VIDEO)
    assert (info.width, info.height, info.frame_count, info.codec) == (1080, 1920, 100, "h264")
    assert info.fps == pytest.approx(60.0)


# --- bad input: a VideoError that says what is wrong ------------------------------------------


def test_not_a_video(tmp_path):
    path = tmp_path / "notes.mp4"
    path.write_text("these are not frames")
    with pytest.raises(VideoError, match="not a readable video"):
        probe(path)
    with pytest.raises(VideoError, match="no such file"):
        probe(tmp_path / "missing.mp4")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(VideoError, match="empty"):
        probe(tmp_path / "empty.mp4")


def test_audio_only(tmp_path):
    with pytest.raises(VideoError, match="audio only"):
        probe(write_audio_only(tmp_path / "voice.m4a"))


@pytest.mark.parametrize("ext", ["mp4", "mkv"])
def test_zero_frames(tmp_path, ext):
    with pytest.raises(VideoError, match="zero-frame"):
        probe(write_zero_frames(tmp_path / f"zero.{ext}"))


@pytest.mark.parametrize(
    "ext,options", [("mp4", None), ("mp4", {"movflags": "faststart"}), ("mkv", None), ("webm", None)]
)
def test_truncated(tmp_path, ext, options):
    codec = "libvpx-vp9" if ext == "webm" else "libx264"
    src = write_video(tmp_path / f"whole.{ext}", codec=codec, n=30, noise=True, options=options)
    cut = write_truncated(tmp_path / f"cut.{ext}", src)
    with pytest.raises(VideoError, match="truncated"):
        list(Video(cut).frames())


def test_unsupported_codec(tmp_path):
    with pytest.raises(VideoError, match="unsupported video codec"):
        probe(write_unknown_codec(tmp_path / "odd.avi", tmp_path))


def test_size_change_mid_stream(tmp_path):
    video = Video(write_size_change(tmp_path / "switch.ts", tmp_path))
    with pytest.raises(VideoError, match=r"size changes mid-stream at frame 6: 64x48 -> 96x64"):
        list(video.frames())


def test_frame_index_out_of_range(tmp_path):
    video = Video(write_video(tmp_path / "clip.mp4", n=5))
    with pytest.raises(VideoError, match="outside the video's 5 frames"):
        video.frame(5)
