"""Writing rendered frames as a video: GIF with Pillow, the other types with imageio-ffmpeg."""

from __future__ import annotations

from pathlib import Path

import numpy as np

VIDEO_TYPES = (".gif", ".mp4", ".webm", ".mkv")


def check_video_path(path: str | Path) -> None:
    """A ValueError unless write_video can write `path` (its type, and imageio-ffmpeg for the non-GIF ones): play
    checks this before it simulates and renders."""
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_TYPES:
        raise ValueError(f"unknown video type {suffix!r} of {str(path)!r}; use .gif (or .mp4 with imageio-ffmpeg)")
    if suffix != ".gif":
        import importlib.util

        if importlib.util.find_spec("imageio") is None or importlib.util.find_spec("imageio_ffmpeg") is None:
            raise ValueError(f"{suffix} needs imageio + imageio-ffmpeg (not installed); use .gif")


def write_video(frames: list[np.ndarray], path: str | Path, fps: float = 25.0) -> Path:
    """GIF with Pillow (which merges identical consecutive frames into one longer frame); .mp4 only where imageio
    with its ffmpeg plugin is installed."""
    path = Path(path)
    if not frames:
        raise ValueError("write_video: no frames")
    check_video_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image

        imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
        # one adaptive palette, made from a few frames spread over the clip, keeps the colours steady across frames
        picks = [imgs[i] for i in np.linspace(0, len(imgs) - 1, min(len(imgs), 8)).round().astype(int)]
        sheet = Image.new("RGB", (picks[0].width, picks[0].height * len(picks)))
        for i, im in enumerate(picks):
            sheet.paste(im.convert("RGB"), (0, i * picks[0].height))
        pal = sheet.quantize(colors=255)
        imgs = [im.quantize(palette=pal, dither=Image.Dither.NONE) for im in imgs]
        imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(round(1000.0 / fps)), loop=0)
        return path
    import imageio.v3 as iio  # the other VIDEO_TYPES; check_video_path made sure it is installed

    iio.imwrite(path, np.stack(frames), fps=fps)
    return path
