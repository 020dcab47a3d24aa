"""MP4 video encode/decode through PyAV (libx264, yuv420p by default), frame-indexed.

Frames are HWC ``uint8`` RGB arrays ``[T, H, W, 3]``. A file holds one constant-rate stream;
frame ``i`` has presentation time ``i / fps``, so several episodes can sit back to back in one
file (LeRobot v3.0) and be addressed by frame index. PyAV is imported lazily.

>>> import numpy as np, tempfile, os
>>> from ttp_rl.data.video import VideoFileWriter, decode_frames
>>> path = os.path.join(tempfile.mkdtemp(), "v.mp4")
>>> with VideoFileWriter(path, fps=30, height=16, width=16) as w:
...     w.write(np.full((5, 16, 16, 3), 128, np.uint8))
>>> decode_frames(path, fps=30, start=1, count=3).shape
(3, 16, 16, 3)
"""

from __future__ import annotations

import os
from fractions import Fraction

import numpy as np

__all__ = ["VideoFileWriter", "decode_frames", "count_frames", "video_shape"]


def _rate(fps: float) -> Fraction:
    return Fraction(fps).limit_denominator(1001)


class VideoFileWriter:
    """Append-only MP4 writer (one video stream, constant frame rate).

    Args:
        path: the ``.mp4`` file to create (parent folders are made).

    Keyword Args:
        fps: frame rate.
        height, width: frame size (even numbers for ``yuv420p``).
        codec: an encoder PyAV has (``libx264`` here; ``libsvtav1`` and ``mpeg4`` also exist).
        pix_fmt: the stored pixel format.
        crf: constant rate factor (lower is better quality; 18 is visually lossless for x264).
        gop: keyframe interval in frames (default ``2 * fps``), bounding the decode cost of a
            seek.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        fps: float,
        height: int,
        width: int,
        codec: str = "libx264",
        pix_fmt: str = "yuv420p",
        crf: int = 18,
        gop: int | None = None,
    ) -> None:
        import av

        if pix_fmt in ("yuv420p", "yuv422p") and (height % 2 or width % 2):
            raise ValueError(
                f"video {os.fspath(path)!r}: {pix_fmt} needs even frame sizes, got "
                f"{height}x{width}; resize the frames or pass pix_fmt='yuv444p'"
            )
        os.makedirs(os.path.dirname(os.fspath(path)) or ".", exist_ok=True)
        self.path = os.fspath(path)
        self.height, self.width = int(height), int(width)
        self.num_frames = 0
        self._container = av.open(self.path, mode="w")
        self._stream = self._container.add_stream(codec, rate=_rate(fps))
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, pix_fmt
        gop = gop if gop is not None else max(1, round(2 * fps))
        opts = {"g": str(gop)}
        if codec in ("libx264", "libx265", "libsvtav1"):
            opts["crf"] = str(crf)
        if codec == "libx264":
            opts["threads"] = "1"  # x264's threaded encoder is not byte-reproducible
        self._stream.options = opts
        self._av = av

    def write(self, frames: np.ndarray) -> None:
        """Append frames ``[T, H, W, 3]`` uint8."""
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[1:] != (self.height, self.width, 3):
            raise ValueError(
                f"video {self.path!r}: expected frames [T, {self.height}, {self.width}, 3], "
                f"got {list(frames.shape)}"
            )
        if frames.dtype != np.uint8:
            raise ValueError(f"video {self.path!r}: expected uint8 frames, got {frames.dtype}")
        for img in frames:
            frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = self.num_frames
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
            self.num_frames += 1

    def close(self) -> None:
        if self._container is None:
            return
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None

    def __enter__(self) -> VideoFileWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def decode_frames(
    path: str | os.PathLike, *, fps: float, start: int = 0, count: int | None = None
) -> np.ndarray:
    """Decode frames ``[start, start + count)`` of an MP4 file.

    Args:
        path: the video file.

    Keyword Args:
        fps: the dataset's frame rate (frame ``i`` is at time ``i / fps``).
        start: first frame index.
        count: number of frames (default: to the end of the file).

    Returns:
        uint8 ``[count, H, W, 3]``.

    Raises:
        FileNotFoundError: the file is missing.
        ValueError: the file holds fewer frames than asked for (names the file and the frames).
    """
    import av

    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"video {path!r} is missing")
    out: list[np.ndarray] = []
    stop = None if count is None else start + count
    with av.open(path) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        tb = stream.time_base
        if start > 0:
            container.seek(int(start / fps / tb), stream=stream, backward=True, any_frame=False)
        nxt = start
        for frame in container.decode(stream):
            idx = round(float(frame.pts * tb) * fps)
            if idx < nxt:
                continue
            if stop is not None and idx >= stop:
                break
            if idx != nxt:
                raise ValueError(
                    f"video {path!r}: frame {nxt} is missing (the next decoded frame is {idx})"
                )
            out.append(frame.to_ndarray(format="rgb24"))
            nxt += 1
    if stop is not None and nxt < stop:
        raise ValueError(
            f"video {path!r}: expected frames {start}..{stop - 1}, but the file ends after "
            f"frame {nxt - 1} (short video)"
        )
    if not out:
        with av.open(path) as container:
            s = container.streams.video[0]
            return np.zeros((0, s.height, s.width, 3), np.uint8)
    return np.stack(out)  # [count, H, W, 3]


def count_frames(path: str | os.PathLike) -> int:
    """Number of video frames in the file (counted from packets, without decoding)."""
    import av

    with av.open(os.fspath(path)) as container:
        stream = container.streams.video[0]
        return sum(1 for packet in container.demux(stream) if packet.size > 0)


def video_shape(path: str | os.PathLike) -> tuple[int, int]:
    """``(height, width)`` of the file's video stream."""
    import av

    with av.open(os.fspath(path)) as container:
        stream = container.streams.video[0]
        return int(stream.height), int(stream.width)
