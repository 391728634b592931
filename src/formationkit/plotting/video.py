"""Frame sinks of the animations: a GIF by Pillow, an MP4 by the ffmpeg of imageio-ffmpeg.

Each sink is a context manager yielding a function that takes one ``(height, width, 3)``
uint8 RGB frame; the file appears at its path, atomically, only when the block ends
without an error (:func:`formationkit.atomic.atomic_target`). A frame that is the RGB view
of a contiguous RGBA array (as :meth:`AnimationScene.render
<formationkit.plotting.animate.AnimationScene.render>` gives) is read without a copy.

The GIF has one palette for all its frames: ``GIF_COLORS`` colours chosen by Pillow's
median cut from ``GIF_PALETTE_SAMPLE`` frames spread over the animation, and each pixel
drawn in its nearest palette colour (no dithering), so that a frame is not quantised on
its own. After the first frame, a pixel that has not changed is written transparent (one
more palette index): it shows the previous frame's, and compresses to little.
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from formationkit.atomic import atomic_target
from formationkit.errors import ScenarioError

SUFFIXES = (".gif", ".mp4")
GIF_COLORS = 255  # a GIF palette holds 256: one more index is the transparent one
GIF_PALETTE_SAMPLE = 4  # frames whose pixels choose the palette: first, last, evenly between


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


def rgba_frame(rgb: np.ndarray) -> np.ndarray:
    """The ``(height, width, 4)`` C-contiguous uint8 RGBA array, alpha 255, of an RGB frame:
    a view of ``rgb``'s memory when it is the RGB view of such an array, else a new one."""
    from numpy.lib.array_utils import byte_bounds

    rgb = np.asarray(rgb)
    h, w = rgb.shape[:2]
    owner = rgb.base  # an RGBA array: its pixels are 4 bytes from its start
    if (
        rgb.dtype == np.uint8
        and rgb.shape == (h, w, 3)
        and rgb.strides == (4 * w, 4, 1)
        and isinstance(owner, np.ndarray)
        and owner.dtype == np.uint8
        and owner.flags.c_contiguous
        and owner.shape[-1:] == (4,)
    ):
        low, high = byte_bounds(owner)
        start = rgb.__array_interface__["data"][0]
        if (start - low) % 4 == 0 and start + 4 * h * w <= high:
            rgba = np.lib.stride_tricks.as_strided(rgb, (h, w, 4), (4 * w, 4, 1), writeable=False)
            if (rgba[..., 3] == 255).all():
                return rgba
    rgba = np.empty((h, w, 4), dtype=np.uint8)
    rgba[..., :3] = rgb
    rgba[..., 3] = 255
    return rgba


def _keys(rgba: np.ndarray) -> np.ndarray:
    """``(height, width)`` uint32 colour keys ``r + 256 g + 65536 b`` of an RGBA array."""
    return rgba.view("<u4")[..., 0] & 0xFFFFFF


def gif_palette(frames: list[np.ndarray]) -> np.ndarray:
    """The ``(colours, 3)`` uint8 palette of a GIF of the RGBA ``frames`` (module docstring)."""
    from PIL import Image

    picks = np.unique(np.linspace(0, len(frames) - 1, GIF_PALETTE_SAMPLE).round().astype(int))
    sample = np.concatenate([frames[k][..., :3] for k in picks])
    palette = Image.fromarray(sample).quantize(GIF_COLORS).getpalette()
    return np.asarray(palette, dtype=np.uint8).reshape(-1, 3)[:GIF_COLORS]


class _Nearest:
    """Index of the nearest palette colour (least squared RGB distance) of colour keys."""

    def __init__(self, palette: np.ndarray) -> None:
        self.palette = palette.astype(np.float32)  # integer distances < 2**24: exact
        self.lut = np.zeros(1 << 24, dtype=np.uint16)  # key -> index + 1; 0: not yet known

    def __call__(self, keys: np.ndarray) -> np.ndarray:
        found = self.lut[keys]
        if not found.all():
            new = np.unique(keys[found == 0])
            rgb = np.stack([new & 255, (new >> 8) & 255, new >> 16], axis=1).astype(np.float32)
            p = self.palette
            distance = (p * p).sum(1) - 2.0 * rgb @ p.T  # + |rgb|^2, the same for every colour
            self.lut[new] = distance.argmin(axis=1) + 1
            found = self.lut[keys]
        return (found - 1).astype(np.uint8)


def gif_indices(frames: list[np.ndarray], palette: np.ndarray):
    """``(height, width)`` uint8 palette indices of each RGBA frame, in order; only the pixels
    that changed since the previous frame are looked up."""
    nearest = _Nearest(palette)
    last_keys = last = None
    for rgba in frames:
        keys = _keys(rgba).reshape(-1)
        if last is None or keys.shape != last_keys.shape:
            index = nearest(keys)
        else:
            changed = np.flatnonzero(keys != last_keys)
            index = last.copy()
            index[changed] = nearest(keys[changed])
        last_keys, last = keys, index
        yield index.reshape(rgba.shape[:2])


@contextmanager
def gif_sink(out: Path, fps: float):
    """A frame sink writing ``out`` as a looping GIF (Pillow) once every frame has come."""
    from PIL import Image

    frames: list[np.ndarray] = []
    with atomic_target(out) as tmp:
        yield lambda rgb: frames.append(rgba_frame(rgb).copy())
        palette = gif_palette(frames)
        clear = len(palette)  # the transparent index: a pixel as in the previous frame
        colours = np.concatenate([palette, np.zeros((1, 3), np.uint8)]).tobytes()
        images, last = [], None
        for index in gif_indices(frames, palette):
            delta = index
            if last is not None:
                delta = np.full_like(index, clear)
                changed = index != last
                delta[changed] = index[changed]
            image = Image.fromarray(delta)
            image.putpalette(colours)
            images.append(image)
            last = index
        frames.clear()
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=round(1000 / fps), loop=0, optimize=False,
                       transparency=clear)  # fmt: skip


@contextmanager
def mp4_sink(out: Path, fps: float):
    """A frame sink streaming to ffmpeg (H.264, yuv420p), written atomically to ``out``."""
    import imageio_ffmpeg

    state: dict = {}

    def send(rgb: np.ndarray) -> None:
        rgba = rgba_frame(rgb)
        h, w = rgba.shape[:2]  # yuv420p needs even sides: pad with one white row / column
        if h % 2 or w % 2:
            rgba = np.pad(rgba, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255)
        if "writer" not in state:
            state["writer"] = imageio_ffmpeg.write_frames(
                str(state["tmp"]), (rgba.shape[1], rgba.shape[0]), pix_fmt_in="rgba", fps=fps,
                codec="libx264", pix_fmt_out="yuv420p", macro_block_size=2,
                ffmpeg_log_level="error", output_params=["-f", "mp4"],
            )  # fmt: skip
            with warnings.catch_warnings():
                # starting ffmpeg forks and at once execs: JAX's warning that a fork of a
                # threaded process may deadlock is about a child that goes on running Python
                warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
                state["writer"].send(None)
        state["writer"].send(np.ascontiguousarray(rgba))  # no copy: it is already

    with atomic_target(out) as tmp:
        state["tmp"] = tmp
        try:
            yield send
        finally:
            if "writer" in state:
                state["writer"].close()
