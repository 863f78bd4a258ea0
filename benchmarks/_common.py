"""Helpers shared by the benchmarks: machine description, timing, real transition streams."""

from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def machine_line() -> str:
    """CPU model, usable cores and the thread settings that affect the timings."""
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0))
    threads = {k: os.environ.get(k, "-") for k in ("OMP_NUM_THREADS", "OPENBLAS_CORETYPE")}
    return f"CPU: {model}; usable cores: {cores}; {threads}"


def median_time(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in seconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def record_stream(env_id: str, n_steps: int, seed: int = 0, env_kwargs: dict | None = None):
    """Real transitions and episode boundaries of an SBX SAC run (UTD 1), cached as .npz.

    The cluster-update benchmarks replay this stream, so that the update schedule is that of
    a learning agent (episodes lengthen as it improves), not of a random policy.
    """
    tag = env_id + "".join(f"_{k}={v}" for k, v in sorted((env_kwargs or {}).items()))
    path = RESULTS / f"stream_{tag}_{n_steps}_s{seed}.npz"
    if path.exists():
        return dict(np.load(path))
    import gymnasium as gym
    from sbx import SAC

    env = gym.make(env_id, **(env_kwargs or {}))
    model = SAC("MlpPolicy", env, learning_starts=5000, buffer_size=n_steps, seed=seed)
    model.learn(n_steps)
    rb = model.replay_buffer  # SB3's ReplayBuffer keeps the stream in order
    data = {
        "obs": rb.observations[:n_steps, 0],
        "actions": rb.actions[:n_steps, 0],
        "rewards": rb.rewards[:n_steps, 0],
        "next_obs": rb.next_observations[:n_steps, 0],
        "dones": rb.dones[:n_steps, 0].astype(bool),
        "truncated": rb.timeouts[:n_steps, 0].astype(bool),
    }
    RESULTS.mkdir(exist_ok=True)
    np.savez_compressed(path, **data)
    return data


def spaces_for(data: dict):
    """Box observation and action spaces matching a recorded stream."""
    from gymnasium import spaces

    obs_space = spaces.Box(-np.inf, np.inf, shape=data["obs"].shape[1:], dtype=np.float64)
    act_space = spaces.Box(-1.0, 1.0, shape=data["actions"].shape[1:], dtype=np.float32)
    return obs_space, act_space


def feed(buf, data: dict, steps: int, with_dones: bool = True):
    """Add the first ``steps`` transitions of a stream, one ``add`` per env step.

    Yields the number of transitions added after each step, so callers can read the buffer
    at checkpoints (or stop early). ``with_dones=False`` stores no episode end, so that no
    cluster update runs while filling.
    """
    no_done = np.zeros(1, dtype=bool)
    for t in range(steps):
        done = data["dones"][t : t + 1] if with_dones else no_done
        info = [{"TimeLimit.truncated": bool(data["truncated"][t]) and with_dones}]
        buf.add(
            data["obs"][t : t + 1],
            data["next_obs"][t : t + 1],
            data["actions"][t : t + 1],
            data["rewards"][t : t + 1],
            done,
            info,
        )
        yield t + 1


def oldest_first_slots(buffer) -> np.ndarray:
    """A replay buffer's stored slots, oldest first: once it has wrapped, the oldest row is
    the one written next (one slot per env in a row)."""
    n = buffer.view.n_stored
    if buffer.full:
        return (np.arange(n) + buffer.pos * buffer.n_envs) % n
    return np.arange(n)


def load_cc_checkpoint(checkpoint: Path):
    """An LCER-CC checkpoint's replay buffer and its run's config, or exit naming the file."""
    path = checkpoint / "replay_buffer.pkl"
    if not path.is_file():
        sys.exit(f"{path}: no replay buffer in this checkpoint")
    with path.open("rb") as f:
        buffer = pickle.load(f)
    if getattr(buffer, "variant", None) != "cc":
        sys.exit(f"{path}: not an LCER-CC buffer")
    return buffer, json.loads((checkpoint.parent.parent / "config.json").read_text())


def result_name(text: str) -> str:
    """The argparse type of ``--out NAME``: part of a file name in benchmarks/results/."""
    if not text or "/" in text or text in (".", ".."):
        raise argparse.ArgumentTypeError(f"expected a name for benchmarks/results/, not {text!r}")
    return text


def print_and_write(text: str, prefix: str, out: str | None) -> None:
    """Print a benchmark's report; with ``out``, also write results/PREFIX_OUT.md."""
    print(text)
    if out:
        (RESULTS / f"{prefix}_{out}.md").write_text(text, encoding="utf-8")
