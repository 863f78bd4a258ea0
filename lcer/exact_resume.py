"""What a checkpoint needs, beyond the model and the replay buffer, for a resume to continue
the very run that stopped: the running episode and the global random states.

An env cannot be pickled in general (MuJoCo's data can, PyBullet's cannot), but every env
here is deterministic given its seed stream and its actions. So :class:`EpisodeRecorder`
keeps, for the running episode only, the env's RNG state before its reset, the reset's
arguments and the actions since; a resume replays them on a fresh env and checks that it
reaches the observation the model was about to act on. Together with NumPy's, Python's and
PyTorch's global RNG states (SB3's uniform buffer and TD3's action noise draw from NumPy's,
SB3 samples actions with PyTorch's) and SBX's key (which SB3's ``load`` re-seeds), an
interrupted run then continues bit for bit as if it had never stopped.
"""

from __future__ import annotations

import copy
import pickle
import random
import sys
from typing import Any

import gymnasium as gym
import numpy as np

RESUME_STATE = "resume_state.pkl"


class EpisodeRecorder(gym.Wrapper):
    """Records how the running episode began and every action since (one episode's worth)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._start: dict[str, Any] | None = None
        self._actions: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        rng_state = copy.deepcopy(self.env.unwrapped.np_random.bit_generator.state)
        self._start = {"rng": rng_state, "seed": seed, "options": copy.deepcopy(options)}
        self._actions = []
        return super().reset(seed=seed, options=options)

    def step(self, action: Any) -> Any:
        self._actions.append(np.array(action, copy=True))
        return super().step(action)

    def episode(self) -> dict[str, Any] | None:
        """The running episode (``None`` before the first reset)."""
        if self._start is None:
            return None
        return {**self._start, "actions": list(self._actions)}


def capture(model: Any) -> bytes:
    """The resume state of ``model`` at a point between two env steps, pickled."""
    recorder = _recorder(model)
    state: dict[str, Any] = {
        "episode": None if recorder is None else recorder.episode(),
        "numpy": np.random.get_state(),  # noqa: NPY002 (SB3's uniform buffer draws from it)
        "python": random.getstate(),
    }
    if "torch" in sys.modules:
        state["torch"] = sys.modules["torch"].get_rng_state()
    if hasattr(model, "key"):  # SBX's: loading a model re-seeds it from the run's seed
        state["jax_key"] = model.key
    return pickle.dumps(state)


def restore(model: Any, blob: bytes) -> str | None:
    """Rebuild the running episode of a freshly loaded ``model`` (loaded without a forced
    reset) and its global random states; ``None`` on success, else why it cannot be exact
    (the caller then starts a new episode)."""
    state = pickle.loads(blob)  # our own checkpoint, checked by its SHA-256
    recorder, episode = _recorder(model), state.get("episode")
    if recorder is None or episode is None:
        return "the checkpoint holds no running episode"
    top = _single_env(model).envs[0]  # SB3's Monitor over our recorder: replay through both
    recorder.env.unwrapped.np_random.bit_generator.state = episode["rng"]
    obs, _ = top.reset(seed=episode["seed"], options=episode["options"])
    for action in episode["actions"]:
        obs, *_ = top.step(action)
    expected = model._last_original_obs if model.get_vec_normalize_env() else model._last_obs
    if not _same_observation(obs, expected):
        return "the replayed episode does not reach the checkpoint's observation"
    if "jax_key" in state:
        model.key = state["jax_key"]
    np.random.set_state(state["numpy"])  # noqa: NPY002
    random.setstate(state["python"])
    if "torch" in state:
        import torch

        torch.set_rng_state(state["torch"])
    return None


def _single_env(model: Any) -> Any:
    venv = model.get_env()
    while hasattr(venv, "venv"):  # VecNormalize and other VecEnv wrappers
        venv = venv.venv
    if len(getattr(venv, "envs", ())) != 1:
        raise ValueError("an exact resume needs one DummyVecEnv env")
    return venv


def _recorder(model: Any) -> EpisodeRecorder | None:
    env = _single_env(model).envs[0]
    while isinstance(env, gym.Wrapper):
        if isinstance(env, EpisodeRecorder):
            return env
        env = env.env
    return None


def _same_observation(obs: Any, batched: Any) -> bool:
    """``obs`` of one env equals row 0 of the VecEnv's batched observation, bit for bit."""
    if batched is None:
        return False
    if isinstance(obs, dict):
        return set(obs) == set(batched) and all(_same_array(obs[key], batched[key]) for key in obs)
    return _same_array(obs, batched)


def _same_array(obs: Any, batched: Any) -> bool:
    row = np.asarray(batched)[0]
    return np.array_equal(np.asarray(obs, dtype=row.dtype), row)  # as DummyVecEnv stores it
