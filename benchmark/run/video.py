"""Frames to a captioned GIF or MP4, and frames of several policies tiled into one grid.

GIF needs only Pillow (matplotlib's dependency, always installed); MP4 needs the
``imageio-ffmpeg`` encoder (the ``video`` extra), and says so in one line without it.
Writes are atomic: a video is complete or absent.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from benchmark.common.fileio import atomic_output

CAPTION_HEIGHT = 36
"""Pixels of the caption band above each frame (two lines of the default font)."""
FORMATS = (".gif", ".mp4")


class VideoError(ValueError):
    """A video that cannot be written as asked (format, encoder, frames)."""


def captioned(frame: np.ndarray, caption: str) -> np.ndarray:
    """``frame`` (H x W x 3 uint8) under a black band with ``caption`` (\\n: a second line)."""
    height, width = frame.shape[:2]
    canvas = Image.new("RGB", (width, height + CAPTION_HEIGHT), "black")
    canvas.paste(Image.fromarray(np.ascontiguousarray(frame[..., :3])), (0, CAPTION_HEIGHT))
    ImageDraw.Draw(canvas).multiline_text((6, 3), caption, fill="white",
                                          font=ImageFont.load_default(), spacing=3)
    return np.asarray(canvas)


def tile(rows: Sequence[Sequence[np.ndarray]]) -> np.ndarray:
    """One frame from a grid of equal-sized frames (rows of columns)."""
    return np.concatenate([np.concatenate(list(row), axis=1) for row in rows], axis=0)


def check_video_path(path: Path | str) -> Path:
    """``path`` if its suffix is a format this module writes (else :class:`VideoError`)."""
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise VideoError(f"{path}: a video is written as {' or '.join(FORMATS)}; got "
                         f"suffix {path.suffix or '(none)'!r}")
    if path.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as error:
            raise VideoError(f"{path}: MP4 needs the imageio-ffmpeg encoder: pip install -c "
                             f"constraints.txt '.[video]' (or write a .gif)") from error
    return path


def write_video(path: Path | str, frames: Sequence[np.ndarray], fps: int = 25) -> Path:
    """Write ``frames`` (equal H x W x 3 uint8) as GIF or MP4 (by suffix), atomically."""
    path = check_video_path(path)
    if not frames:
        raise VideoError(f"{path}: no frames to write")
    shapes = {frame.shape for frame in frames}
    if len(shapes) != 1:
        raise VideoError(f"{path}: frames of several sizes {sorted(shapes)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as temporary:
        if path.suffix.lower() == ".gif":
            images = [Image.fromarray(frame) for frame in frames]
            images[0].save(temporary, format="GIF", save_all=True, append_images=images[1:],
                           duration=round(1000 / fps), loop=0)
        else:
            import imageio_ffmpeg

            height, width = frames[0].shape[:2]
            writer = imageio_ffmpeg.write_frames(str(temporary), (width, height), fps=fps,
                                                 macro_block_size=1, output_params=["-an"])
            writer.send(None)
            for frame in frames:
                writer.send(np.ascontiguousarray(frame))
            writer.close()
    return path
