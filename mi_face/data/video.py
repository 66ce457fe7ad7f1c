"""Video clips and image sequences: frames in, an encoded video out.

    clip = open_clip("talk.mp4")               # or a folder of images (sorted by name)
    for frame in clip.frames(start=0, end=None, stride=1, max_size=512):
        frame.index, frame.time, frame.image   # (H, W, 3) float32 linear RGB
    clip.problems                              # what stopped the decoding early, if anything

Videos are decoded by PyAV (`pip install mi_face[video]`): its wheel ships FFmpeg with its
codecs (H.264, HEVC, VP8/9, AV1, ProRes, MPEG-4), decodes in the process, and raises a Python
exception for a corrupt or truncated stream, so a bad file ends in one line and the frames
decoded before the damage are kept; imageio-ffmpeg pipes a separate ffmpeg binary, whose errors
arrive as text on a closed pipe. OpenCV's reader (which MediaPipe brings) returns "no frame" for
a corrupt stream and for its end alike. Frames are scaled by FFmpeg (area filter) in sRGB bytes
before they are linearised, which is several times faster than resizing float images. Frame
numbers count decoded frames from 0; times come from the stream's timestamps.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError, ImageError

VIDEO_SUFFIXES = {".mp4", ".mov", ".webm", ".mkv", ".avi", ".m4v", ".mpg", ".mpeg", ".gif"}
INSTALL_HINT = "install the video extra: pip install 'mi_face[video]'"
# The frame rate given to an image sequence, which has none of its own.
SEQUENCE_FPS = 30.0


def _av():
    try:
        import av
    except ImportError:
        raise ConfigError(f"reading videos needs PyAV: {INSTALL_HINT}") from None
    return av


@dataclass(frozen=True)
class Frame:
    index: int  # frame number in the clip, from 0
    time: float  # seconds from the clip's start
    image: np.ndarray  # (H, W, 3) float32 linear RGB


def is_clip(path: str | os.PathLike) -> bool:
    """Whether `path` names a video file (by its suffix) or a folder of images."""
    from .images import IMAGE_SUFFIXES

    p = Path(path)
    if p.is_dir():
        return any(q.suffix.lower() in IMAGE_SUFFIXES for q in p.iterdir())
    return p.suffix.lower() in VIDEO_SUFFIXES


@dataclass
class Clip:
    """A video file or an image sequence. `fps`: frames per second; `count`: the number of
    frames the container states (an estimate for some formats, None when unknown); `size`:
    (width, height) of the decoded frames; `problems`: one line per decoding stop."""

    path: Path
    fps: float
    count: int | None
    size: tuple[int, int]
    problems: list = field(default_factory=list)

    def frames(self, start: int = 0, end: int | None = None, stride: int = 1,
               max_size: int | None = None) -> Iterator[Frame]:
        """Frames start, start + stride, ... before `end` (None: to the clip's end), the longer
        side reduced to `max_size` px (None: as decoded). A decoding error ends the frames
        and is recorded in `problems`."""
        check_range(start, end, stride)
        width, height = scaled_size(self.size, max_size)
        if self.path.is_dir():
            yield from self._sequence(start, end, stride, (width, height))
            return
        av = _av()
        try:
            container = av.open(str(self.path))
        except (av.error.FFmpegError, OSError) as e:
            raise ImageError(f"{self.path}: cannot open the video ({_reason(e)})") from None
        from .color import encoded_to_linear

        with container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            base = stream.start_time or 0
            k = -1
            try:
                for frame in container.decode(stream):
                    k += 1
                    if end is not None and k >= end:
                        break
                    if k < start or (k - start) % stride:
                        continue
                    rgb = frame.to_ndarray(format="rgb24", width=width, height=height,
                                           interpolation="AREA")
                    t = float((frame.pts - base) * stream.time_base) if frame.pts is not None \
                        else k / self.fps
                    yield Frame(k, t, encoded_to_linear(rgb).astype(np.float32))
            except av.error.FFmpegError as e:
                self.problems.append(f"decoding stopped after frame {k}: {_reason(e)}")

    def _sequence(self, start, end, stride, size) -> Iterator[Frame]:
        from .images import area_resize, read_image

        files = sequence_files(self.path)
        for k in range(start, len(files) if end is None else min(end, len(files)), stride):
            try:
                image = read_image(files[k])
            except ImageError as e:
                self.problems.append(f"stopped at frame {k}: {e}")
                return
            if image.shape[:2] != (self.size[1], self.size[0]):
                self.problems.append(f"stopped at frame {k}: {files[k].name} is "
                                     f"{image.shape[1]}x{image.shape[0]}, the sequence "
                                     f"{self.size[0]}x{self.size[1]}")
                return
            if size != self.size:
                image = area_resize(image, *size)
            yield Frame(k, k / self.fps, image)


def check_range(start: int, end: int | None, stride: int) -> None:
    if start < 0 or stride < 1 or (end is not None and end <= start):
        raise ConfigError(f"frames {start} to {end} every {stride}: give start >= 0, an end "
                          "after the start and a stride >= 1")


def scaled_size(size: tuple[int, int], max_size: int | None) -> tuple[int, int]:
    """(width, height) with the longer side at most `max_size`, both even (what H.264 and
    the other 4:2:0 codecs need of the overlay video)."""
    w, h = size
    s = 1.0 if max_size is None or max(w, h) <= max_size else max_size / max(w, h)
    return max(2, round(w * s / 2) * 2), max(2, round(h * s / 2) * 2)


def sequence_files(folder: Path) -> list[Path]:
    from .images import IMAGE_SUFFIXES

    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
                  and p.is_file())


def open_clip(path: str | os.PathLike) -> Clip:
    """The clip at `path` (a video file or a folder of images), checked: it exists, decodes,
    and has a video stream with frames."""
    p = Path(path)
    if not p.exists():
        raise ImageError(f"{p}: no such video file or folder")
    if p.is_dir():
        files = sequence_files(p)
        if not files:
            raise ImageError(f"{p}: the folder holds no images")
        from .images import read_image

        first = read_image(files[0])
        return Clip(p, SEQUENCE_FPS, len(files), (first.shape[1], first.shape[0]))
    if p.stat().st_size == 0:
        raise ImageError(f"{p}: empty file")
    av = _av()
    try:
        with av.open(str(p)) as container:
            if not container.streams.video:
                raise ImageError(f"{p}: the file has no video stream")
            stream = container.streams.video[0]
            if stream.codec_context is None or not stream.codec_context.name:
                raise ImageError(f"{p}: no decoder for its video codec")
            fps = float(stream.average_rate or stream.guessed_rate or SEQUENCE_FPS)
            count = int(stream.frames) or None
            # the first frame proves the stream decodes (a header can be intact over junk)
            first = next(container.decode(stream), None)
            if first is None:
                raise ImageError(f"{p}: the video has no frames")
            return Clip(p, fps, count, (first.width, first.height))
    except av.error.FFmpegError as e:
        raise ImageError(f"{p}: cannot read the video ({_reason(e)})") from None


def _reason(e: Exception) -> str:
    """An FFmpeg error in a few words (PyAV's messages repeat the path)."""
    text = getattr(e, "strerror", None) or str(e)
    return str(text).splitlines()[0] if text else type(e).__name__


class VideoWriter:
    """Frames ((H, W, 3) linear RGB, even sizes) encoded to an H.264 MP4 (MPEG-4 Part 2 where
    the FFmpeg of PyAV has no H.264 encoder), at `fps`."""

    def __init__(self, path: str | os.PathLike, fps: float, size: tuple[int, int]):
        from fractions import Fraction

        av = _av()
        self._container = av.open(str(path), mode="w")
        codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
        rate = Fraction(fps).limit_denominator(1001)
        self._stream = self._container.add_stream(codec, rate=rate)
        self._stream.width, self._stream.height = size
        self._stream.pix_fmt = "yuv420p"
        if codec == "libx264":
            self._stream.options = {"crf": "23", "preset": "veryfast"}
        self._av = av

    def write(self, image: np.ndarray) -> None:
        from .color import linear_to_srgb8

        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(linear_to_srgb8(image)),
                                                 format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
