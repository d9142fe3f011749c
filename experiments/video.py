"""Option-annotated videos: each frame labelled with the active option and the task potential,
with a timeline strip of option use under it (one colour per option, a cursor at the frame).

`annotate(frames, options, potentials, names)` works on any env's rendered frames (uint8
[H, W, 3]); `write(frames, path, fps)` writes mp4 through mediapy when ffmpeg is present and a GIF
through Pillow otherwise, and returns the path written.
"""

from __future__ import annotations

import os
import shutil

import numpy as np
from PIL import Image, ImageDraw

PALETTE = np.array(
    [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
    ],
    np.uint8,
)


def timeline(options: np.ndarray, width: int, height: int) -> np.ndarray:
    """A strip [height, width, 3] coloured by the option in use along the episode."""
    t = np.minimum((np.arange(width) * len(options)) // width, len(options) - 1)
    strip = PALETTE[np.asarray(options)[t] % len(PALETTE)]
    return np.repeat(strip[None], height, axis=0)


def annotate(frames, options, potentials, names, strip_height: int = 24) -> list[np.ndarray]:
    options = np.asarray(options)
    w = np.asarray(frames[0]).shape[1]
    strip = timeline(options, w, strip_height)
    out = []
    for t, frame in enumerate(frames):
        img = Image.fromarray(np.asarray(frame, np.uint8))
        draw = ImageDraw.Draw(img)
        o = int(options[t])
        label = f"option: {names[o]}   Phi_task = {float(potentials[t]):.2f}"
        draw.rectangle([0, 0, w, 16], fill=(0, 0, 0))
        draw.text((4, 2), label, fill=tuple(int(c) for c in PALETTE[o % len(PALETTE)]))
        bar = strip.copy()
        x = min(w - 1, (t * w) // len(options))
        bar[:, max(0, x - 1) : x + 1] = 255
        out.append(np.concatenate([np.asarray(img), bar], axis=0))
    return out


def write(frames, path: str, fps: int = 25) -> str:
    base, _ = os.path.splitext(path)
    if shutil.which("ffmpeg"):
        import mediapy

        mediapy.write_video(base + ".mp4", frames, fps=fps)
        return base + ".mp4"
    imgs = [Image.fromarray(np.asarray(f, np.uint8)) for f in frames]
    imgs[0].save(
        base + ".gif", save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0
    )
    return base + ".gif"
