"""Shared helpers: small Box spaces, a filler that adds structured transitions, and the
signal set-up of the interrupt tests' child processes."""

from __future__ import annotations

import atexit
import importlib.util
import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces


def _pin_parallel_worker() -> None:
    """Under ``pytest -n N`` (pytest-xdist) each worker gets its own share of the cores and as
    many BLAS / OpenMP / torch threads: two-thread PyTorch or JAX beside another busy process
    runs several times slower, so unpinned workers made the suite slower than one process.
    JAX obeys only the CPU affinity. Runs before any test module imports torch."""
    worker, count = (
        os.environ.get("PYTEST_XDIST_WORKER"),
        os.environ.get("PYTEST_XDIST_WORKER_COUNT"),
    )
    cores = sorted(os.sched_getaffinity(0))
    if worker is None or count is None or int(count) > len(cores):
        return
    share = cores[int(worker.removeprefix("gw")) :: int(count)]
    os.sched_setaffinity(0, share)
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = str(len(share))
    # numpy's OpenBLAS is loaded already (this module imports numpy) and read the variables
    # before they were set: two of its threads on one core made a 5 120-row sample five times
    # slower. threadpoolctl cuts the pools that are loaded; the variables serve the rest.
    import threadpoolctl

    threadpoolctl.threadpool_limits(limits=len(share))


_pin_parallel_worker()


def _session_folder(variable: str, prefix: str) -> bool:
    """Point ``variable`` at a new temporary folder removed at exit, unless it is set already
    (a pytest-xdist worker inherits its session's); whether this process made it."""
    if variable in os.environ:
        return False
    folder = tempfile.mkdtemp(prefix=prefix)
    os.environ[variable] = folder
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return True


def _share_jax_compilations() -> None:
    """One persistent JAX compilation cache for this test session, its pytest-xdist workers
    and the ``lcer`` processes the tests start: most training tests compile the same tiny
    SBX updates, and a cache hit loads in milliseconds what takes 3-9 s to compile. The folder
    is new for each session (made by the first process, inherited by the workers through the
    environment) and removed with it, so no test leans on what an earlier session left."""
    if _session_folder("JAX_COMPILATION_CACHE_DIR", "lcer-tests-jax-cache-"):
        os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"


_share_jax_compilations()  # before any test module imports JAX


def _keep_sb3_logs_in_the_session() -> None:
    """SB3's ``learn`` without a logger of its own (the drop-in agents' tests) makes an empty
    ``SB3-<time>`` folder in the system's temporary folder on every call, and those stayed;
    ``SB3_LOGDIR`` puts them all in one folder, removed with the session."""
    _session_folder("SB3_LOGDIR", "lcer-tests-sb3-logs-")


_keep_sb3_logs_in_the_session()

# the modules whose tests train several runs or start subprocesses, a minute or more each:
# under pytest-xdist they go first, so that no worker is left with one of them at the end
HEAVY_FIRST = ("test_suite.py", "test_learners.py", "test_train_cli.py", "test_exact_resume.py")


def pytest_collection_modifyitems(config, items):
    if os.environ.get("PYTEST_XDIST_WORKER") is not None:
        heavy = {name: rank for rank, name in enumerate(HEAVY_FIRST)}
        items.sort(key=lambda item: heavy.get(item.path.name, len(heavy)))


OBS_DIM, ACT_DIM = 3, 2
OBS_SPACE = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)
ACT_SPACE = spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)


# a run small enough for a test: one evaluation and one checkpoint after 100 policy steps
TINY_RUN = {
    "learning_starts": 100,
    "eval_every": 100,
    "checkpoint_every": 100,
    "eval_episodes": 1,
    "net_arch": [16, 16],
    "batch_size": 16,
    "n_clusters": 5,
    "n_neighbors": 2,
    "mbpo_rollout_samples": 50,
    "mbpo_model_train_freq": 50,
}


def first_coordinate_positive(obs, action, next_obs):
    """A termination function for the synthetic tasks of the tests (module-level: picklable)."""
    return next_obs[:, 0] > 0.5


def make(cls, buffer_size=400, n_envs=1, **kwargs):
    """A buffer on the synthetic task; it updates from the first episode end on (no wait for
    a first sample), so that tests can inspect the clusters after ``fill``."""
    kwargs.setdefault("termination_fn", first_coordinate_positive)
    kwargs.setdefault("defer_first_fit", False)
    kwargs.setdefault("seed", 0)
    return cls(buffer_size, OBS_SPACE, ACT_SPACE, device="cpu", n_envs=n_envs, **kwargs)


def fill(buf, n_steps, episode_len=25, seed=0, n_blobs=4, truncate=False):
    """Add ``n_steps`` rows of transitions drawn around ``n_blobs`` well separated blobs.

    Every ``episode_len`` rows env 0 ends its episode (terminated, or truncated by a time
    limit when ``truncate``), which triggers the buffers' cluster update.
    """
    rng = np.random.default_rng(seed)
    blobs = rng.normal(scale=5.0, size=(n_blobs, OBS_DIM))
    n_envs = buf.n_envs
    for t in range(n_steps):
        which = rng.integers(n_blobs, size=n_envs)
        obs = blobs[which] + rng.normal(scale=0.3, size=(n_envs, OBS_DIM))
        action = rng.uniform(-1, 1, size=(n_envs, ACT_DIM)).astype(np.float32)
        next_obs = obs + 0.1 * np.pad(action, ((0, 0), (0, OBS_DIM - ACT_DIM)))
        reward = obs.sum(axis=1).astype(np.float32)
        done = np.zeros(n_envs, dtype=bool)
        done[0] = (t + 1) % episode_len == 0
        infos = [{"TimeLimit.truncated": bool(truncate and d)} for d in done]
        buf.add(obs, next_obs, action, reward, done, infos)


def as_numpy(samples):
    """(obs, actions, rewards, next_obs, dones) of ReplayBufferSamples as float64 arrays."""
    return (
        samples.observations.numpy().astype(np.float64),
        samples.actions.numpy().astype(np.float64),
        samples.rewards.numpy()[:, 0].astype(np.float64),
        samples.next_observations.numpy().astype(np.float64),
        samples.dones.numpy()[:, 0],
    )


def stored_features(buf, slots):
    """(s, a, r, s') rows of stored slots, concatenated (float64)."""
    t = buf.gather(slots)
    return np.concatenate(
        [t.observations, t.actions, t.rewards[:, None], t.next_observations], axis=1
    ).astype(np.float64)


def sample_features(samples):
    obs, act, rew, nxt, _ = as_numpy(samples)
    return np.concatenate([obs, act, rew[:, None], nxt], axis=1)


def on_segment(x, a, b, atol=1e-4):
    """For each row: lam of x = a + lam (b - a) and the residual off that line."""
    d = b - a
    e = x - a
    dd = (d * d).sum(-1)
    lam = np.where(dd > 0, (e * d).sum(-1) / np.where(dd > 0, dd, 1.0), 0.0)
    resid = np.abs(e - lam[..., None] * d).max(-1)
    return lam, resid


def default_sigint() -> None:
    """``preexec_fn`` giving a child Ctrl-C's default: a shell starts background jobs
    (``cmd &``) with SIGINT ignored, children inherit that, and Python then never raises
    KeyboardInterrupt, so the interrupt tests would depend on how pytest was started."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def rng():
    return np.random.default_rng(123)


BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def load_benchmark(name: str):
    """A benchmark script as a module (the scripts are no package; their ``_common`` import
    needs benchmarks/ on the path)."""
    if str(BENCHMARKS) not in sys.path:
        sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, module)
    spec.loader.exec_module(module)
    return module
