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

__all__ = ["VideoFileWriter", "decode_frames", "count_frames", "video_shape", "has_frame"]

#: Errors PyAV raises on a corrupt file besides its own (a garbled index can yield a stream list
#: without a video stream, or undecodable metadata strings).
_CORRUPT = (IndexError, UnicodeDecodeError, OverflowError)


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
        ValueError: the file holds fewer frames than asked for, or is unreadable or corrupt: a
            container or decoder error, or a frame the decoder could only conceal errors in
            (names the file and the frame).
    """
    import av

    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"video {path!r} is missing")
    out: list[np.ndarray] = []
    stop = None if count is None else start + count
    nxt = start
    try:
        with av.open(path) as container:
            stream = _video_stream(container, path)
            if stream.codec_context is None:
                raise ValueError(f"video {path!r}: no decoder for its stream (expected a known codec; "
                                 "corrupt codec parameters?)")
            stream.thread_type = "AUTO"
            stream.codec_context.options = {"err_detect": "explode"}  # a decoder error raises
            tb = stream.time_base
            size = (int(stream.height), int(stream.width))
            if start > 0:
                container.seek(int(start / fps / tb), stream=stream, backward=True, any_frame=False)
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
                if getattr(frame, "is_corrupt", False):  # decoded with errors concealed
                    raise ValueError(f"video {path!r}: frame {idx} is corrupt (decoder errors)")
                out.append(frame.to_ndarray(format="rgb24", **_single_thread()))
                nxt += 1
    except (av.error.FFmpegError, *_CORRUPT) as err:
        raise ValueError(f"video {path!r}: unreadable or corrupt at frame {nxt} "
                         f"({type(err).__name__}: {err})") from err
    if stop is not None and nxt < stop:
        ends = f"ends after frame {nxt - 1}" if nxt > start else f"has no frame from {start} on"
        raise ValueError(
            f"video {path!r}: expected frames {start}..{stop - 1}, but the file {ends} (short video)"
        )
    if not out:
        return np.zeros((0, *size, 3), np.uint8)
    return np.stack(out)  # [count, H, W, 3]


def _single_thread() -> dict:
    """Keyword arguments for one swscale thread per frame conversion. PyAV >= 17 defaults to a
    thread pool, kept with a cached conversion context: a process forked after it converted a
    frame (a ``fork``-started DataLoader worker, a forked test) inherits that context without its
    threads and hangs in its first conversion. PyAV < 17 (no ``threads`` argument) converts
    single-threaded anyway."""
    import av

    return {"threads": 1} if int(av.__version__.split(".")[0]) >= 17 else {}


def _video_stream(container, path: str):
    if not container.streams.video:
        raise ValueError(f"video {path!r}: the file has no video stream (expected one; truncated or "
                         "not a video?)")
    return container.streams.video[0]


def _open(path: str | os.PathLike):
    """``av.open`` for reading, with a corrupt file's errors as ``ValueError`` naming it."""
    import av

    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"video {path!r} is missing")
    try:
        return av.open(path)
    except (av.error.FFmpegError, *_CORRUPT) as err:
        raise ValueError(f"video {path!r}: unreadable ({type(err).__name__}: {err})") from err


def count_frames(path: str | os.PathLike) -> int:
    """Number of video frames in the file (counted from packets, without decoding)."""
    import av

    with _open(path) as container:
        stream = _video_stream(container, os.fspath(path))
        try:
            return sum(1 for packet in container.demux(stream) if packet.size > 0)
        except (av.error.FFmpegError, *_CORRUPT) as err:
            raise ValueError(f"video {os.fspath(path)!r}: unreadable ({type(err).__name__}: {err})") from err


def has_frame(path: str | os.PathLike, *, fps: float, index: int) -> bool:
    """Whether the file holds a frame ``index`` or later (a seek and a few packets, no decoding)."""
    import av

    with _open(path) as container:
        stream = _video_stream(container, os.fspath(path))
        tb = stream.time_base
        try:
            container.seek(int(index / fps / tb), stream=stream, backward=True, any_frame=False)
            for packet in container.demux(stream):
                if packet.size > 0 and packet.pts is not None and round(float(packet.pts * tb) * fps) >= index:
                    return True
        except (av.error.FFmpegError, *_CORRUPT) as err:
            raise ValueError(f"video {os.fspath(path)!r}: unreadable ({type(err).__name__}: {err})") from err
    return False


def video_shape(path: str | os.PathLike) -> tuple[int, int]:
    """``(height, width)`` of the file's video stream."""
    with _open(path) as container:
        stream = _video_stream(container, os.fspath(path))
        return int(stream.height), int(stream.width)
