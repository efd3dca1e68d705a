"""Write one episode of an ``rgb_array`` environment to a GIF (or an MP4 when a writer exists)."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

_FORMATS = (".gif", ".mp4")


def _mp4_writer_available() -> bool:
    # imageio writes MP4 through imageio-ffmpeg or PyAV; neither is a dependency of qnav.
    return any(importlib.util.find_spec(m) is not None for m in ("imageio_ffmpeg", "av"))


def record_episode(
    env,
    policy: Callable[[Any], Any],
    path: str | Path,
    *,
    seed: int | None = None,
    options: dict | None = None,
    max_steps: int | None = None,
    fps: float | None = None,
) -> dict:
    """Run one episode with ``policy(obs) -> action`` and write its frames to ``path``.

    :param env: an environment created with ``render_mode="rgb_array"`` (wrapped or not)
    :param path: ``*.gif``, or ``*.mp4`` when imageio-ffmpeg or PyAV is installed
    :param seed, options: passed to ``env.reset``
    :param max_steps: stop after this many steps even if the episode goes on
    :param fps: frames per second of the file; default the env's ``metadata["render_fps"]``
        (real time for the pedestrian-crossing env)
    :return: ``{"path", "frames", "steps", "return", "terminated", "truncated", "info"}``
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _FORMATS:
        raise ValueError(f"path={str(path)!r}: unsupported extension {suffix!r}; use one of {_FORMATS}")
    if suffix == ".mp4" and not _mp4_writer_available():
        raise ValueError(
            f"path={str(path)!r}: writing MP4 needs imageio-ffmpeg or PyAV, neither is installed; "
            "use a .gif path or install one of them"
        )
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError(
            f"env.render_mode={getattr(env, 'render_mode', None)!r}; record_episode needs an env "
            'created with render_mode="rgb_array"'
        )
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps={max_steps!r} must be >= 1 or None")

    obs, info = env.reset(seed=seed, options=options)
    frames = [env.render()]
    total, steps = 0.0, 0
    terminated = truncated = False
    while not (terminated or truncated) and (max_steps is None or steps < max_steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        total += float(reward)
        steps += 1
        frames.append(env.render())

    fps = float(fps or env.metadata.get("render_fps", 20))
    path.parent.mkdir(parents=True, exist_ok=True)
    import imageio.v3 as iio  # imported here: only needed when recording

    stack = np.stack(frames)
    if suffix == ".gif":
        # Pillow's GIF writer takes the frame duration in milliseconds; loop=0 repeats forever.
        iio.imwrite(path, stack, extension=".gif", duration=1000.0 / fps, loop=0)
    else:
        iio.imwrite(path, stack, extension=".mp4", fps=fps)
    return {
        "path": str(path),
        "frames": len(frames),
        "steps": steps,
        "return": total,
        "terminated": bool(terminated),
        "truncated": bool(truncated),
        "info": info,
    }
