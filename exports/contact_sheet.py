"""Tiling pictures into a labelled contact sheet, and writing PNG / GIF / MP4 files atomically.

Pillow draws the labels (its default font, FreeType when available) and encodes PNG and GIF;
MP4 is written only when `imageio-ffmpeg` is importable, otherwise `write_animation` falls back
to a GIF next to the requested name. Every file goes through `scenes.atomic`.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from scenes.atomic import atomic_output, write_bytes_atomic
from scenes.errors import InputError

SHEET_BACKGROUND = (245, 245, 243)
LABEL_COLOR = (40, 40, 44)
TITLE_COLOR = (20, 20, 24)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except (TypeError, ValueError, OSError):  # Pillow without FreeType: bitmap font, fixed size
        return ImageFont.load_default()


def _check_image(image, where: str) -> np.ndarray:
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3 or 0 in a.shape:
        raise ValueError(f"{where}: expected an (H, W, 3) uint8 image, got {a.dtype} {a.shape}")
    return a


def contact_sheet(
    images: Sequence[np.ndarray],
    labels: Sequence[str] | None = None,
    columns: int | None = None,
    *,
    title: str | None = None,
    padding: int = 8,
    font_size: int = 15,
) -> np.ndarray:
    """Tile `images` (each (H, W, 3) uint8, all the same size) row by row, `columns` per row
    (default: all in one row up to 4), each with its label centred below it, and an optional
    `title` above; returns the sheet (H', W', 3) uint8."""
    from PIL import Image, ImageDraw

    if not images:
        raise ValueError("images: expected at least one image")
    imgs = [_check_image(im, f"images[{i}]") for i, im in enumerate(images)]
    h, w = imgs[0].shape[:2]
    if any(im.shape[:2] != (h, w) for im in imgs):
        raise ValueError("images: expected all images to have the same size")
    if labels is not None and len(labels) != len(imgs):
        raise ValueError(f"labels: expected {len(imgs)} labels, got {len(labels)}")
    n = len(imgs)
    cols = min(n, 4) if columns is None else int(columns)
    if cols < 1:
        raise ValueError(f"columns: expected a positive integer, got {columns!r}")
    rows = -(-n // cols)
    font = _font(font_size)
    label_h = int(font_size * 1.6) if labels is not None else 0
    title_font = _font(int(font_size * 1.25))
    title_h = int(font_size * 2.2) if title else 0
    width = cols * w + (cols + 1) * padding
    height = title_h + rows * (h + label_h) + (rows + 1) * padding
    sheet = Image.new("RGB", (width, height), SHEET_BACKGROUND)
    draw = ImageDraw.Draw(sheet)
    if title:
        draw.text(
            (width / 2, padding + title_h / 2),
            title,
            fill=TITLE_COLOR,
            font=title_font,
            anchor="mm",
        )
    for i, im in enumerate(imgs):
        r, c = divmod(i, cols)
        x = padding + c * (w + padding)
        y = title_h + padding + r * (h + label_h + padding)
        sheet.paste(Image.fromarray(im), (x, y))
        if labels is not None:
            draw.text(
                (x + w / 2, y + h + label_h / 2),
                str(labels[i]),
                fill=LABEL_COLOR,
                font=font,
                anchor="mm",
            )
    return np.asarray(sheet)


def png_bytes(image: np.ndarray) -> bytes:
    """The PNG encoding of an (H, W, 3) uint8 image."""
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    info = PngInfo()
    info.add_text("Software", "anatomorph")  # marks the file as ours (sim.app.commands.outputs)
    buf = io.BytesIO()
    Image.fromarray(_check_image(image, "image")).save(
        buf, format="PNG", optimize=False, pnginfo=info
    )
    return buf.getvalue()


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write `image` (H, W, 3) uint8 as a PNG at `path` atomically; returns the path."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise InputError(f"{path}: expected a .png file name")
    return write_bytes_atomic(path, png_bytes(image))


def mp4_available() -> bool:
    """True if `imageio-ffmpeg` (which brings an ffmpeg binary) can be imported."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def write_animation(path: str | os.PathLike, images: Sequence[np.ndarray], fps: float) -> Path:
    """Write `images` (each (H, W, 3) uint8, same size) as an animation at `fps` frames per
    second: `.gif` with Pillow (looping), `.mp4` (H.264) if `mp4_available()`, else a `.gif`
    of the same name. Returns the path written."""
    from PIL import Image

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise InputError(f"{path}: expected a .gif or .mp4 file name")
    if not images:
        raise ValueError("images: expected at least one frame")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    imgs = [_check_image(im, f"images[{i}]") for i, im in enumerate(images)]
    if any(im.shape != imgs[0].shape for im in imgs):
        raise ValueError("images: expected all frames to have the same size")
    if suffix == ".mp4" and mp4_available():
        return _write_mp4(path, imgs, fps)
    path = path.with_suffix(".gif")
    frames = [
        Image.fromarray(im).quantize(colors=255, method=Image.Quantize.MEDIANCUT) for im in imgs
    ]
    buf = io.BytesIO()
    frames[0].save(
        buf,
        format="GIF",
        save_all=True,
        append_images=frames[1:],
        duration=max(20, round(1000.0 / fps)),
        loop=0,
        disposal=1,
        comment=b"anatomorph",
    )
    return write_bytes_atomic(path, buf.getvalue())


def _write_mp4(path: Path, imgs: list[np.ndarray], fps: float) -> Path:
    import imageio_ffmpeg

    h, w = imgs[0].shape[:2]
    # H.264 in yuv420p needs even sizes; pad by one pixel where needed.
    ph, pw = h + h % 2, w + w % 2
    with atomic_output(path, suffix=".mp4") as tmp:
        writer = imageio_ffmpeg.write_frames(
            str(tmp),
            (pw, ph),
            fps=float(fps),
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=1,
            quality=7,
            output_params=["-metadata", "comment=anatomorph"],
        )
        writer.send(None)
        try:
            for im in imgs:
                if (ph, pw) != (h, w):
                    im = np.pad(im, ((0, ph - h), (0, pw - w), (0, 0)), mode="edge")
                writer.send(np.ascontiguousarray(im).tobytes())
        finally:
            writer.close()
    return path
