"""Frame sinks of the animations: a GIF by Pillow, an MP4 by the ffmpeg of imageio-ffmpeg.

Each sink is a context manager yielding a function that takes one ``(height, width, 3)``
uint8 RGB frame; the file appears at its path, atomically, only when the block ends
without an error (:func:`formationkit.atomic.atomic_target`).
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from formationkit.atomic import atomic_target
from formationkit.errors import ScenarioError

SUFFIXES = (".gif", ".mp4")


def ffmpeg_exe() -> str | None:
    """The ffmpeg binary of imageio-ffmpeg, or ``None`` when that package is not installed."""
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    return imageio_ffmpeg.get_ffmpeg_exe()


def animation_formats() -> tuple[str, ...]:
    """The animation formats that can be written here: ``("gif", "mp4")`` or ``("gif",)``.

    GIF needs only Pillow; MP4 needs the optional ``imageio-ffmpeg`` package.
    """
    return ("gif",) if ffmpeg_exe() is None else ("gif", "mp4")


def check_out(out: Path) -> str:
    """Refuse an output ``animate`` cannot write; its suffix, ``".gif"`` or ``".mp4"``."""
    suffix = out.suffix.lower()
    if suffix not in SUFFIXES:
        raise ScenarioError(f"expected a .gif or .mp4 file, got {str(out)!r}", field="--out")
    if out.is_dir():
        raise ScenarioError(f"is a folder, expected a file: {str(out)!r}", field="--out")
    if suffix == ".mp4" and ffmpeg_exe() is None:
        raise ScenarioError("MP4 needs imageio-ffmpeg: pip install imageio-ffmpeg", field="--out")
    return suffix


@contextmanager
def gif_sink(out: Path, fps: float):
    """A frame sink writing ``out`` as a looping GIF (Pillow) once every frame has come."""
    from PIL import Image

    frames: list = []
    with atomic_target(out) as tmp:
        yield lambda rgb: frames.append(Image.fromarray(rgb))
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                       duration=round(1000 / fps), loop=0)  # fmt: skip


@contextmanager
def mp4_sink(out: Path, fps: float):
    """A frame sink streaming to ffmpeg (H.264, yuv420p), written atomically to ``out``."""
    import imageio_ffmpeg

    state: dict = {}

    def send(rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]  # yuv420p needs even sides: pad with one white row / column
        rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255)
        if "writer" not in state:
            state["writer"] = imageio_ffmpeg.write_frames(
                str(state["tmp"]), (rgb.shape[1], rgb.shape[0]), fps=fps, codec="libx264",
                pix_fmt_out="yuv420p", macro_block_size=2, ffmpeg_log_level="error",
                output_params=["-f", "mp4"],
            )  # fmt: skip
            with warnings.catch_warnings():
                # starting ffmpeg forks and at once execs: JAX's warning that a fork of a
                # threaded process may deadlock is about a child that goes on running Python
                warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
                state["writer"].send(None)
        state["writer"].send(np.ascontiguousarray(rgb))

    with atomic_target(out) as tmp:
        state["tmp"] = tmp
        try:
            yield send
        finally:
            if "writer" in state:
                state["writer"].close()
