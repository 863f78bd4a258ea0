"""The registry of replay methods: every entry parses, builds and trains in SBX and SB3,
and the README's agent table is the registry's."""

import pickle
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_RUN

from lcer.presets import parse_agent
from lcer.registry import BY_BUFFER, COMPUTE_TIME_METHODS, METHODS, agent_table, load
from lcer.rundir import RunDirectory
from lcer.training import train

README = Path(__file__).resolve().parents[1] / "README.md"
FLAT, GOAL = "InvertedPendulum-v5", "FetchReach-v4"
TINY = TINY_RUN
FORMS = [(m.name, FLAT) for m in METHODS] + [
    (f"her-{m.name}", GOAL) for m in METHODS if m.her_buffer is not None
]


def test_every_name_form_of_every_entry_parses_to_its_entry():
    for method in METHODS:
        for form in method.names():
            spec = parse_agent(form.replace("<N>", "3"))
            assert spec.method is method
            assert spec.her == form.startswith("her-")
            if "<N>" in form:
                assert spec.gradient_steps == 3
                assert spec.train_every == ("step" if "-utd" in form else "episode")
    assert set(BY_BUFFER) == {m.buffer for m in METHODS} | {
        m.her_buffer for m in METHODS if m.her_buffer
    }


@pytest.mark.parametrize("framework", ["sbx", "sb3"])
@pytest.mark.parametrize("agent,env", FORMS)
def test_every_entry_builds_and_trains_200_steps(tmp_path, agent, env, framework):
    spec = parse_agent(agent)
    result = train(env, agent, steps=100, out=tmp_path, progress=False, framework=framework, **TINY)
    rows = result.rows
    assert [r["timesteps"] for r in rows] == [100] and rows[0]["env_steps"] == 200
    assert rows[0]["gradient_steps"] > 0
    assert np.isfinite(rows[0]["eval_mean"])
    if spec.method.mixup or spec.method.model_rollouts:
        assert rows[0]["cluster_updates"] > 0
    checkpoint = RunDirectory(result.run_dir).latest_checkpoint()
    with (checkpoint / "replay_buffer.pkl").open("rb") as handle:
        buffer = pickle.load(handle)
    assert type(buffer) is load(spec.buffer_class)  # the entry's buffer trained the agent


def test_compute_time_methods_come_from_the_entries():
    assert COMPUTE_TIME_METHODS == {
        "lcer-rm": ("lcer", {"variant": "rm"}),
        "lcer-rm-sklearn": ("lcer", {"variant": "rm", "kmeans_backend": "sklearn"}),
        "lcer-cc": ("lcer", {"variant": "cc"}),
        "lcer-cc-sklearn": ("lcer", {"variant": "cc", "minibatch_backend": "sklearn"}),
        "nmer": ("nmer", {"knn_backend": "faiss"}),
        "nmer-sklearn": ("nmer", {"knn_backend": "sklearn"}),
        "mbpo-model": ("mbpo", {}),
    }


def test_the_readme_agent_table_is_the_registry():
    assert agent_table() in README.read_text(encoding="utf-8")


@pytest.mark.parametrize(
    "agent,env", [("her-lcer-rm", GOAL), ("her-nmer", GOAL), ("lcer-cc", FLAT)]
)
def test_lcer_train_hands_every_buffer_its_env_and_never_walks_the_stack(
    tmp_path, monkeypatch, agent, env
):
    import lcer.buffers.base
    import lcer.buffers.her

    def no_walk(*args, **kwargs):
        raise AssertionError("lcer train let a buffer walk the stack for its env")

    monkeypatch.setattr(lcer.buffers.base, "discover_agent_env_spec", no_walk)
    monkeypatch.setattr(lcer.buffers.her, "discover_agent_env_spec", no_walk)
    settings = {**TINY, "gradient_steps": 2}
    result = train(env, agent, steps=100, out=tmp_path, progress=False, **settings)
    assert [r["timesteps"] for r in result.rows] == [100]


def test_a_bare_agent_still_finds_its_env_on_the_stack():
    """The documented fallback: ``replay_buffer_class=`` alone, as in SB3's own examples."""
    from stable_baselines3 import SAC

    from lcer import HerLCERReplayBuffer, LCERReplayBuffer

    model = SAC(
        "MultiInputPolicy",
        GOAL,
        replay_buffer_class=HerLCERReplayBuffer,
        replay_buffer_kwargs={"n_clusters": 5},
        buffer_size=1000,
    )
    assert model.replay_buffer.reward_spec.id == GOAL
    model = SAC("MlpPolicy", "Hopper-v5", replay_buffer_class=LCERReplayBuffer, buffer_size=1000)
    assert model.replay_buffer.termination_fn.__name__ == "hopper"
