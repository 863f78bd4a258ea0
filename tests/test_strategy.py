"""Mixup strategies as one protocol: the README's own-strategy example runs as written,
strategies see a read-only view, bad strategies are refused, old NMER pickles load."""

import pickle
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import ACT_SPACE, OBS_SPACE, fill, make

from lcer import LCERReplayBuffer, MixupReplayBuffer, MixupStrategy, NMERReplayBuffer
from lcer.buffers.lcer import ClusterCenterStats, RandomMemberClusters
from lcer.buffers.nmer import NeighbourMixup

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_example() -> str:
    text = README.read_text(encoding="utf-8")
    block = re.search(r"<!-- custom-strategy -->\n```python\n(.*?)```", text, re.S)
    assert block is not None, "the README's own-strategy example is missing"
    return block.group(1)


def test_the_readme_strategy_example_runs_and_its_strategy_makes_the_samples():
    code = readme_example()
    assert len(code.strip().splitlines()) < 30 + 5  # the strategy itself is under 30 lines
    namespace: dict = {"__name__": "readme_example"}
    exec(compile(code, "README.md", "exec"), namespace)  # trains 300 steps on the pendulum
    model = namespace["model"]
    buffer = model.replay_buffer
    assert type(buffer.strategy).__name__ == "GlobalMixup" and buffer.ready
    assert model.num_timesteps == 300 and model._n_updates > 0
    # the batches are interpolations, not stored transitions
    batch = buffer.sample(256).observations.numpy()
    stored = {tuple(row) for row in buffer.observations[: buffer.n_stored, 0]}
    assert sum(tuple(row) not in stored for row in batch.astype(np.float32)) > 200


@pytest.mark.parametrize(
    "cls,kwargs,strategy_class",
    [
        (LCERReplayBuffer, {"variant": "rm", "n_clusters": 5}, RandomMemberClusters),
        (LCERReplayBuffer, {"variant": "cc", "n_clusters": 5}, ClusterCenterStats),
        (NMERReplayBuffer, {}, NeighbourMixup),
    ],
)
def test_the_shipped_methods_are_strategies_of_one_protocol(cls, kwargs, strategy_class):
    buf = make(cls, **kwargs)
    assert type(buf.strategy) is strategy_class and isinstance(buf.strategy, MixupStrategy)


def test_a_strategy_reads_the_storage_only_through_its_view():
    buf = make(MixupReplayBuffer, strategy=NeighbourMixup(400, 3, "faiss"))
    view = buf.view
    assert not hasattr(view, "observations") and not hasattr(view, "add")
    with pytest.raises(AttributeError):
        view.rng = np.random.default_rng(1)  # read-only
    fill(buf, 100)
    assert view.n_stored == 100 and view.z(np.arange(3)).shape == (3, 5)


def test_a_missing_or_incomplete_strategy_is_refused_by_name():
    with pytest.raises(ValueError, match="needs a mixup strategy"):
        MixupReplayBuffer(10, OBS_SPACE, ACT_SPACE, "cpu", termination_fn="Hopper-v5")

    class HalfStrategy:
        ready = True

        def synthesize(self, view, slots):
            return view.gather(slots)

    with pytest.raises(ValueError, match="lacks on_insert, update"):
        make(MixupReplayBuffer, strategy=HalfStrategy())


def test_an_nmer_buffer_pickled_before_strategies_loads_and_samples_the_same():
    buf = make(NMERReplayBuffer, n_neighbors=3)
    fill(buf, 200)
    state = buf.__dict__.copy()
    model = state.pop("model")  # the layout of lcer <= 0.1: arrays on the buffer
    state.update(neighbors=model.neighbors, indexed=model.indexed, _fitted=model.fitted)
    old = NMERReplayBuffer.__new__(NMERReplayBuffer)
    old.__dict__.update(state)
    restored = pickle.loads(pickle.dumps(old))
    assert isinstance(restored.strategy, NeighbourMixup) and restored.ready
    restored.rng = np.random.default_rng(5)
    buf.rng = np.random.default_rng(5)
    np.testing.assert_array_equal(
        restored.sample(64).observations.numpy(), buf.sample(64).observations.numpy()
    )
