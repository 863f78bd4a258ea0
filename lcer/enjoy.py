"""Play a trained run's policy: print episode returns, optionally record a video headless."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lcer.rundir import VEC_NORMALIZE, RunDirectory

VIDEO_SUFFIXES = (".mp4", ".gif")


def headless_rendering() -> None:
    """Off-screen MuJoCo rendering without a display: EGL on the surfaceless platform (works
    with Mesa's software renderer, so no GPU is needed). Explicit settings are kept."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] == "egl":
        os.environ.setdefault("EGL_PLATFORM", "surfaceless")


def enjoy(
    run_dir: str | Path,
    *,
    episodes: int = 3,
    video: str | Path | None = None,
    seed: int = 0,
    deterministic: bool = True,
) -> list[float]:
    """Returns of ``episodes`` episodes of the run's final (or latest checkpoint) policy."""
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if video is not None and Path(video).suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"video {str(video)!r}: the file must end in .mp4 or .gif")
    run = RunDirectory.open(run_dir)
    config = run.config()
    model_path = run.model_path()
    if video is not None:
        headless_rendering()
    from lcer.training import learner_class, task_env

    # playing needs no replay buffer: SB3's own, of one slot, instead of the run's
    no_buffer: dict[str, Any] = {
        "replay_buffer_class": None,
        "replay_buffer_kwargs": {},
        "buffer_size": 1,
    }
    model = learner_class(config).load(model_path, device=config.device, custom_objects=no_buffer)
    normalizer = _load_normalizer(model_path.parent / VEC_NORMALIZE)
    env = task_env(config, render_mode="rgb_array" if video is not None else None)
    frames: list[np.ndarray] = []
    returns = []
    try:
        for episode in range(episodes):
            obs, _ = env.reset(seed=seed + episode)
            total, done = 0.0, False
            if video is not None:
                frames.append(env.render())
            while not done:
                seen = obs if normalizer is None else normalizer.normalize_obs(obs)
                action, _ = model.predict(seen, deterministic=deterministic)
                obs, reward, terminated, truncated, _ = env.step(action)
                total += float(reward)
                done = terminated or truncated
                if video is not None:
                    frames.append(env.render())
            returns.append(total)
        fps = int(env.metadata.get("render_fps", 30))
    finally:
        env.close()
    if video is not None:
        write_video(Path(video), frames, fps)
    return returns


def _load_normalizer(path: Path) -> Any:
    """The run's observation statistics (``normalize_observations``), or ``None``."""
    if not path.is_file():
        return None
    import pickle

    with path.open("rb") as handle:
        return pickle.load(handle)  # VecNormalize without its env: normalize_obs only


def write_video(path: Path, frames: list[np.ndarray], fps: int) -> None:
    """mp4 through imageio's ffmpeg plugin, gif through Pillow."""
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    images: list[ArrayLike] = list(frames)
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, images, duration=1000 / fps, loop=0)
    else:
        imageio.mimsave(path, images, format="FFMPEG", fps=fps, macro_block_size=1)
