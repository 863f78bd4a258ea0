"""The learner axis (``--algo``): every supported (learner, replay method) pair trains, the
learners get their own hyperparameters and schedules, and they train on the LCER buffer's
samples."""

from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_RUN

from lcer import LCERReplayBuffer
from lcer.config import resolve_config
from lcer.envs import make_env
from lcer.learners import LEARNERS, learner_table, split_run_label
from lcer.presets import env_preset
from lcer.registry import METHODS, load
from lcer.rundir import RunDirectory, default_run_name
from lcer.training import (
    build_model,
    check_runnable,
    learner_arguments,
    train,
)

README = Path(__file__).resolve().parents[1] / "README.md"
FLAT = "InvertedPendulum-v5"
WEIGHTED = {m.name for m in METHODS if m.agent_classes}  # PER: SAC's weighted loss only
PAIRS = [
    (algo, method.name, framework)
    for algo, item in LEARNERS.items()
    if algo != "sac"  # SAC's pairs: tests/test_registry.py
    for method in METHODS
    if method.name not in WEIGHTED
    for framework in item.classes
]


def steps_per_call(algo):
    """Gradient steps per call that keep SBX's update to one compile: its jitted update takes
    (updates so far + 1) mod policy delay as a static argument, so each new offset compiles it
    again; a multiple of the delay keeps one (DroQ's delay of 20 at 2 steps a call compiled it
    10 times: 90 s of the HER test)."""
    return max(2, LEARNERS[algo].kwargs.get("policy_delay", 1))


@pytest.mark.parametrize("algo,agent,framework", PAIRS)
def test_every_supported_pair_learns_100_steps(tmp_path, algo, agent, framework):
    """100 counted steps after the 100 of warm-up, at each pair's UTD (10-20): the same checks
    as 300 steps, at which the 7 slowest pairs took 34-58 s each (SB3's gradient steps)."""
    result = train(
        FLAT, agent, steps=100, out=tmp_path, progress=False, framework=framework, algo=algo,
        **TINY_RUN,
    )  # fmt: skip
    (row,) = result.rows
    assert row["timesteps"] == 100 and row["env_steps"] == 200
    # the pair's schedule: the learner's own UTD, else the method's (SB3 starts a step late)
    utd = LEARNERS[algo].utd or resolve_config(FLAT, agent, {"algo": "sac"}).gradient_steps
    assert row["gradient_steps"] == 99 * utd
    assert np.isfinite(row["eval_mean"])
    assert result.run_dir.name == f"{FLAT}_{algo}+{agent}_s0"
    model_class = load(LEARNERS[algo].classes[framework])
    model = model_class.load(RunDirectory(result.run_dir).latest_checkpoint() / "model.zip")
    assert model.gradient_steps == utd


class RecordingLCER(LCERReplayBuffer):
    """LCER-RM that keeps what it handed to the learner."""

    def sample(self, batch_size, env=None):
        samples = super().sample(batch_size, env)
        self.handed = [*getattr(self, "handed", []), samples.observations.cpu().numpy().copy()]
        return samples


@pytest.mark.parametrize(
    "algo,framework",
    [(a, fw) for a, item in LEARNERS.items() for fw in item.classes],
)
def test_the_learner_trains_on_the_lcer_buffers_synthetic_samples(algo, framework):
    env = make_env(FLAT)
    model = load(LEARNERS[algo].classes[framework])(
        "MlpPolicy",
        env,
        learning_starts=100,
        batch_size=32,
        gradient_steps=steps_per_call(algo),
        replay_buffer_class=RecordingLCER,
        replay_buffer_kwargs={"variant": "rm", "n_clusters": 4, "termination_fn": FLAT},
        policy_kwargs={"net_arch": [16, 16]},
        seed=3,
    )
    model.learn(300)
    buffer = model.replay_buffer
    handed = np.concatenate(buffer.handed)
    assert len(handed) == model._n_updates * 32  # every gradient step's batch came from it
    stored = buffer.observations[: buffer.pos, 0]
    matches = (handed[:, None, :] == stored[None, :, :]).all(axis=2).any(axis=1)
    assert buffer.ready and matches.mean() < 0.2  # mixup rows, not stored ones


def _built(algo, framework="sbx", agent="lcer-rm"):
    config = resolve_config(FLAT, agent, {"algo": algo, "framework": framework, "n_clusters": 5})
    return config, build_model(config, make_env(FLAT))


@pytest.mark.parametrize("framework", ["sbx", "sb3"])
def test_each_learner_gets_its_own_hyperparameters(framework):
    config, td3 = _built("td3", framework)
    assert (td3.policy_delay, td3.target_policy_noise, td3.target_noise_clip) == (2, 0.2, 0.5)
    assert td3.learning_rate == 1e-3 and td3.action_noise._sigma.tolist() == [0.1]
    config, tqc = _built("tqc", framework)
    dropped = getattr(tqc, "top_quantiles_to_drop_per_net", None)  # SBX: a policy keyword
    dropped = tqc.policy_kwargs.get("top_quantiles_to_drop_per_net", dropped)
    assert dropped == 2 and tqc.policy_kwargs["n_quantiles"] == 25
    assert tqc.learning_rate == config.learning_rate and tqc.gradient_steps == 10  # IP: UTD 10
    assert (config.ent_coef_init, config.target_entropy) == (1.0, "auto")
    hopper = resolve_config("Hopper-v5", "lcer-rm", {"algo": "tqc", "framework": framework})
    assert learner_arguments(hopper, make_env("Hopper-v5"))["top_quantiles_to_drop_per_net"] == 5
    config, crossq = _built("crossq", framework)
    assert crossq.policy_delay == 3 and crossq.learning_rate == 1e-3
    assert crossq.gradient_steps == 1  # its own UTD, where LCER-RM's preset is 10
    if framework == "sbx":
        config, droq = _built("droq")
        assert (droq.policy.dropout_rate, droq.policy.layer_norm) == (0.01, True)
        # DroQ's code: alpha from 1 towards the env preset's (MBPO's) target entropy
        target = env_preset(FLAT)["target_entropy"]
        assert (config.ent_coef_init, config.target_entropy) == (1.0, target)
        assert droq.policy_delay == 20 and droq.gradient_steps == 20


@pytest.mark.parametrize(
    "agent,algo,gradient_steps",
    [
        ("sac", "crossq", 1),
        ("lcer-rm", "crossq", 1),
        ("sac", "droq", 20),
        ("lcer-rm", "droq", 20),
        ("sac", "tqc", 1),  # the replay method's preset (Table B.2)
        ("lcer-rm", "tqc", 20),
        ("sac-utd20", "tqc", 20),
        ("sac-utd5", "crossq", 5),  # the name's own schedule wins
    ],
)
def test_a_pair_runs_at_one_schedule(agent, algo, gradient_steps):
    config = resolve_config("Hopper-v5", agent, {"algo": algo})
    assert (config.gradient_steps, config.train_every) == (gradient_steps, "step")
    bare = agent.split("-utd")[0]
    if bare != "sac" or LEARNERS[algo].utd is not None:  # bare "sac" under SAC-like: UTD 1
        override = resolve_config("Hopper-v5", bare, {"algo": algo, "gradient_steps": 7})
        assert override.gradient_steps == 7


def test_a_label_names_the_learner_and_the_run():
    config = resolve_config("Hopper-v5", "crossq/lcer-rm")
    assert (config.algo, config.agent, config.label) == ("crossq", "lcer-rm", "crossq/lcer-rm")
    assert default_run_name("Hopper-v5", config.label, 0) == "Hopper-v5_crossq+lcer-rm_s0"
    assert split_run_label("lcer-rm") == (None, "lcer-rm")
    assert resolve_config("Hopper-v5", "lcer-rm").label == "lcer-rm"
    with pytest.raises(ValueError, match="algo: the agent name 'crossq/lcer-rm'"):
        resolve_config("Hopper-v5", "crossq/lcer-rm", {"algo": "tqc"})


@pytest.mark.parametrize(
    "agent,overrides,message",
    [
        ("lcer-rm", {"algo": "dqn"}, "algo must be one of sac, td3, tqc, crossq, droq"),
        ("lcer-rm", {"algo": "droq", "framework": "sb3"}, "algo 'droq' has no sb3"),
        ("per", {"algo": "crossq"}, "PER's importance-weighted critic loss is implemented"),
        ("per-utd20", {"algo": "td3", "framework": "sb3"}, "for SAC only"),
    ],
)
def test_an_unsupported_combination_is_a_one_line_error(agent, overrides, message):
    with pytest.raises(ValueError, match=message):
        resolve_config("Hopper-v5", agent, overrides)


GOAL_PAIRS = [
    (algo, framework)
    for algo, item in LEARNERS.items()
    if algo != "sac"
    for framework in item.classes
    if (algo, framework) != ("crossq", "sb3")  # no MultiInputPolicy: the test below
]


@pytest.mark.parametrize("algo,framework", GOAL_PAIRS)
def test_her_lcer_trains_under_every_learner_with_dict_observations(tmp_path, algo, framework):
    per_call = steps_per_call(algo)
    settings = {**TINY_RUN, "gradient_steps": per_call, "train_every": "step"}
    result = train(
        "FetchReach-v4", "her-lcer-rm", steps=100, out=tmp_path, progress=False,
        framework=framework, algo=algo, **settings,
    )  # fmt: skip
    (row,) = result.rows
    assert row["gradient_steps"] == per_call * 99 and row["cluster_updates"] > 0
    assert 0 <= row["eval_success_rate"] <= 1


def test_a_learner_without_dict_observations_refuses_goal_tasks():
    config = resolve_config("FetchReach-v4", "her-lcer-rm", {"algo": "crossq", "framework": "sb3"})
    with pytest.raises(ValueError, match="no MultiInputPolicy"):
        check_runnable(config)


def test_the_readme_learner_table_is_the_registry():
    assert learner_table() in README.read_text(encoding="utf-8")


def test_the_run_records_the_learners_own_settings_and_a_flag_still_wins():
    config = resolve_config("Hopper-v5", "lcer-rm", {"algo": "crossq"})
    own = (config.learning_rate, config.net_arch, config.ent_coef_init, config.target_entropy)
    assert own == (1e-3, [], 1.0, "auto")
    assert resolve_config("Hopper-v5", "lcer-rm", {"algo": "td3"}).learning_rate == 1e-3
    assert resolve_config("Hopper-v5", "lcer-rm", {"algo": "tqc"}).learning_rate == 3e-4
    mine = resolve_config(
        "Hopper-v5", "lcer-rm", {"algo": "crossq", "learning_rate": 3e-4, "net_arch": [64, 64]}
    )
    assert (mine.learning_rate, mine.net_arch) == (3e-4, [64, 64])
    with pytest.raises(ValueError, match=r"^tau: algo 'crossq' has no use for it"):
        resolve_config("Hopper-v5", "lcer-rm", {"algo": "crossq", "tau": 0.01})
    with pytest.raises(ValueError, match=r"^target_entropy: algo 'td3' has no use for it"):
        resolve_config("Hopper-v5", "lcer-rm", {"algo": "td3", "target_entropy": -1.0})
