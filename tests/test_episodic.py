"""Episode-end insertion (the thesis' code): steps are held back until their episode ends,
then stored in order; samples then equal the base class'; pickles round-trip mid-episode."""

import glob
import pickle
import subprocess
import sys

import numpy as np
import pytest
from conftest import ACT_SPACE, OBS_SPACE, TINY_RUN, first_coordinate_positive

from lcer import (
    FiniteReplayBuffer,
    HerLCERReplayBuffer,
    LCERReplayBuffer,
    NMERReplayBuffer,
    PrioritizedReplayBuffer,
    episode_end_insert,
    train,
)
from lcer.buffers.episodic import EpisodeEndInsertMixin
from lcer.config import resolve_config

OBS_DIM, ACT_DIM = OBS_SPACE.shape[0], ACT_SPACE.shape[0]


def _steps(n, episode_len=7, seed=0):
    """``n`` single-env steps; every ``episode_len``-th ends its episode."""
    rng = np.random.default_rng(seed)
    for t in range(n):
        obs = rng.normal(size=(1, OBS_DIM))
        action = rng.uniform(-1, 1, size=(1, ACT_DIM)).astype(np.float32)
        yield (
            obs,
            obs + 0.1,
            action,
            rng.normal(size=1).astype(np.float32),
            np.array([(t + 1) % episode_len == 0]),
            [{}],
        )


def _make(cls, **kwargs):
    if issubclass(cls, (LCERReplayBuffer, NMERReplayBuffer)):
        kwargs.setdefault("termination_fn", first_coordinate_positive)
        kwargs.setdefault("seed", 0)
    return cls(300, OBS_SPACE, ACT_SPACE, device="cpu", **kwargs)


def test_steps_wait_for_their_episode_end_then_are_stored_in_order():
    buf, plain = _make(episode_end_insert(FiniteReplayBuffer)), _make(FiniteReplayBuffer)
    for t, step in enumerate(_steps(20, episode_len=7)):
        buf.add(*step)
        plain.add(*step)
        stored_episodes = (t + 1) // 7
        assert buf.size() == 7 * stored_episodes
        assert buf.n_staged == t + 1 - 7 * stored_episodes
    # what is stored is exactly what the step-by-step buffer holds for the ended episodes
    for name in ("observations", "next_observations", "actions", "rewards", "dones"):
        np.testing.assert_array_equal(getattr(buf, name)[:14], getattr(plain, name)[:14])
    assert buf.dones[13, 0] == 1 and buf.size() == 14


@pytest.mark.parametrize(
    "cls,kwargs",
    [
        (LCERReplayBuffer, {"variant": "rm", "n_clusters": 4}),
        (LCERReplayBuffer, {"variant": "cc", "n_clusters": 4}),
        (NMERReplayBuffer, {"n_neighbors": 3}),
    ],
)
def test_at_an_episode_end_samples_equal_the_base_class(cls, kwargs):
    episodic, plain = _make(episode_end_insert(cls), **kwargs), _make(cls, **kwargs)
    seen = 0
    for t, step in enumerate(_steps(120, episode_len=10)):
        episodic.add(*step)
        plain.add(*step)
        if t >= 29 and (t + 1) % 10 == 0:  # an episode just ended: both hold the same data
            a, b = episodic.sample(64), plain.sample(64)
            for x, y in zip(a, b, strict=True):
                if x is not None or y is not None:  # discounts: None in both
                    np.testing.assert_array_equal(x.numpy(), y.numpy())
            seen += 1
    assert seen == 10 and episodic.n_cluster_updates == plain.n_cluster_updates


def test_mid_episode_the_running_episode_is_not_sampled():
    episodic, plain = _make(episode_end_insert(FiniteReplayBuffer)), _make(FiniteReplayBuffer)
    for step in _steps(27, episode_len=10):  # two episodes ended, seven steps running
        episodic.add(*step)
        plain.add(*step)
    running = plain.observations[20:27, 0]

    def share_of_running(buf):
        np.random.seed(0)  # noqa: NPY002 (SB3's uniform sampling draws from the global state)
        obs = buf.sample(2000).observations.numpy()
        return np.isclose(obs[:, None], running[None]).all(-1).any(-1).mean()

    assert episodic.n_staged == 7 and episodic.size() == 20
    assert share_of_running(episodic) == 0
    assert 0.2 < share_of_running(plain) < 0.32  # 7 of 27 stored, step by step


def test_prioritized_replay_gets_new_priorities_when_the_episode_is_stored():
    buf = _make(episode_end_insert(PrioritizedReplayBuffer), alpha=0.4, beta=0.6)
    for step in _steps(10, episode_len=5):
        buf.add(*step)
    assert buf.size() == 10 and buf.n_staged == 0
    np.random.seed(0)  # noqa: NPY002 (SB3-style buffers draw from the global state)
    assert len(buf.sample(8).observations) == 8


def test_sampling_before_any_episode_ended_names_the_warm_up():
    buf = _make(episode_end_insert(FiniteReplayBuffer))
    for step in list(_steps(5, episode_len=10)):
        buf.add(*step)
    with pytest.raises(ValueError, match=r"no transition yet.*5 steps staged.*learning_starts"):
        buf.sample(4)


def test_a_pickle_taken_mid_episode_loads_in_a_new_process_with_its_staged_steps(tmp_path):
    buf = _make(episode_end_insert(FiniteReplayBuffer))
    for step in _steps(10, episode_len=7):
        buf.add(*step)
    path = tmp_path / "buffer.pkl"
    path.write_bytes(pickle.dumps(buf))
    code = (
        "import pickle, sys; b = pickle.loads(open(sys.argv[1], 'rb').read()); "
        "print(type(b).__name__, b.size(), b.n_staged)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(path)], check=True, capture_output=True, text=True
    )
    assert out.stdout.split() == ["EpisodeEndFiniteReplayBuffer", "7", "3"]
    again = pickle.loads(path.read_bytes())
    again.flush_episodes()  # a resume that starts a new episode keeps the unfinished steps
    assert again.size() == 10 and again.n_staged == 0


def test_the_class_is_made_once_and_found_by_name():
    import lcer.buffers.episodic as episodic

    cls = episode_end_insert(NMERReplayBuffer)
    assert episode_end_insert(NMERReplayBuffer) is cls and episode_end_insert(cls) is cls
    assert episodic.EpisodeEndNMERReplayBuffer is cls
    assert issubclass(cls, EpisodeEndInsertMixin) and issubclass(cls, NMERReplayBuffer)
    with pytest.raises(AttributeError, match="EpisodeEndNoSuch"):
        episodic.EpisodeEndNoSuch  # noqa: B018


def test_every_registered_flat_buffer_is_found_by_name_in_a_new_process():
    # SB3 cloudpickles `replay_buffer_class` by name; a fresh process finds the class only
    # through the by-name table, so a replay method added to the registry must be added there.
    import lcer.buffers.episodic as episodic
    from lcer.registry import METHODS

    registered = {
        method.buffer_class.split(":")[1]: method.buffer_class.split(":")[0] for method in METHODS
    }
    assert registered.items() <= episodic._KNOWN_BASES.items()


@pytest.mark.parametrize(
    "base,message",
    [
        (HerLCERReplayBuffer, "goal-conditioned"),
        (dict, "needs an SB3 ReplayBuffer subclass"),
    ],
)
def test_what_it_cannot_wrap_is_refused_by_name(base, message):
    with pytest.raises(ValueError, match=message):
        episode_end_insert(base)


def test_several_envs_are_refused():
    with pytest.raises(ValueError, match=r"needs n_envs=1.*got 2"):
        _make(episode_end_insert(FiniteReplayBuffer), n_envs=2)


def test_the_run_setting_is_checked():
    with pytest.raises(ValueError, match="insert must be one of"):
        resolve_config("Hopper-v5", "lcer-rm", {"insert": "later"})
    with pytest.raises(ValueError, match="applies to agents without HER"):
        resolve_config("FetchReach-v4", "her-lcer-rm", {"insert": "episode"})
    assert resolve_config("Hopper-v5", "lcer-rm").insert == "step"


@pytest.mark.parametrize("agent", ["sac", "lcer-rm"])
def test_a_run_with_episode_end_insertion_trains_on_ended_episodes_only(tmp_path, agent):
    result = train(
        "InvertedPendulum-v5", agent, steps=100, out=tmp_path, progress=False,
        insert="episode", framework="sb3", **TINY_RUN,
    )  # fmt: skip
    (row,) = result.rows
    assert row["gradient_steps"] > 0
    (saved,) = glob.glob(str(result.run_dir / "**" / "replay_buffer.pkl"), recursive=True)
    buf = pickle.loads(open(saved, "rb").read())
    assert type(buf).__name__.startswith("EpisodeEnd")
    # every env step is stored or staged, and the stored ones end with an episode end
    assert buf.size() + buf.n_staged == 200
    last = buf.pos - 1
    assert buf.dones[last, 0] == 1 or buf.timeouts[last, 0] == 1
