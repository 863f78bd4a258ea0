"""Agent names (Table 5.1), the thesis tables as presets (B.2, B.3), and config resolution."""

import json

import pytest

from lcer.config import RunConfig, resolve_config
from lcer.presets import env_preset, parse_agent, preset_env_ids


@pytest.mark.parametrize(
    "name,buffer,steps,every",
    [
        ("sac", "uniform", 1, "step"),
        ("sac-utd20", "uniform", 20, "step"),
        ("SAC-nub200", "uniform", 200, "episode"),
        ("lcer-rm", "lcer-rm", None, None),
        ("lcer-cc", "lcer-cc", None, None),
        ("nmer", "nmer", None, None),
        ("per", "per", 1, "step"),
        ("per-utd10", "per", 10, "step"),
        ("mbpo", "mbpo", None, None),
        ("her-mbpo", "her-mbpo", None, None),
    ],
)
def test_agent_names(name, buffer, steps, every):
    spec = parse_agent(name)
    assert (spec.buffer, spec.gradient_steps, spec.train_every) == (buffer, steps, every)
    assert spec.needs_termination == (buffer not in ("uniform", "per", "her-mbpo"))


@pytest.mark.parametrize("bad", ["per-nub5", "per-utd0", "sac-utd", "sac-utd0", "lcer", "sac-utdx"])
def test_unknown_agent_names_are_errors(bad):
    with pytest.raises(ValueError, match="agent"):
        parse_agent(bad)


# (env, UTD, entropy target): Table B.2's per-environment columns
TABLE_B2 = [
    ("InvertedPendulum-v5", 10, -0.05),
    ("Hopper-v5", 20, -1.0),
    ("Walker2d-v5", 20, -3.0),
    ("AntTruncated-v5", 20, -4.0),
    ("HalfCheetah-v5", 40, -3.0),
]


@pytest.mark.parametrize("env,utd,entropy", TABLE_B2)
def test_table_b2_columns(env, utd, entropy):
    preset = env_preset(env)
    assert preset["gradient_steps"] == utd
    assert preset["target_entropy"] == entropy
    assert preset["train_every"] == "step"
    # the shared rows
    assert preset["net_arch"] == [256, 256]
    assert preset["learning_rate"] == 3e-4
    assert preset["gamma"] == 0.99
    assert preset["tau"] == 5e-3
    assert preset["batch_size"] == 256
    assert preset["buffer_size"] == 1_000_000
    assert preset["ent_coef_init"] == 0.2
    assert preset["n_clusters"] == 1000
    assert preset["alpha"] == 0.01
    assert preset["n_neighbors"] == 10
    assert preset["eval_episodes"] == 10
    assert all(c % preset["eval_every"] == 0 for c in preset["checkpoints"])
    assert preset["steps"] == preset["checkpoints"][-1]


def test_table_b3_columns():
    fetch, block = env_preset("FetchReach-v4"), env_preset("HandManipulateBlock-v1")
    assert (fetch["gradient_steps"], fetch["n_clusters"], fetch["train_every"]) == (
        200,
        50,
        "episode",
    )
    assert (block["gradient_steps"], block["n_clusters"]) == (400, 100)
    for preset in (fetch, block):
        assert preset["net_arch"] == [256, 256, 256]
        assert preset["learning_rate"] == 1e-3
        assert preset["gamma"] == 0.98
    assert set(preset_env_ids()) >= {row[0] for row in TABLE_B2}


def test_unlisted_env_gets_the_generic_preset():
    config = resolve_config("Swimmer-v5", "lcer-rm")
    assert config.preset == "generic"
    assert config.target_entropy == "auto"
    assert config.gradient_steps == 20


def test_resolution_order_preset_then_file_then_flags(tmp_path):
    toml = tmp_path / "run.toml"
    toml.write_text("learning-rate = 1e-3\nn_clusters = 50\nnet_arch = [64, 64]\n")
    config = resolve_config(
        "Hopper-v5", "lcer-rm", {"n_clusters": 70, "steps": 9000}, config_file=str(toml)
    )
    assert config.learning_rate == 1e-3  # file over preset
    assert config.n_clusters == 70  # flag over file
    assert config.net_arch == [64, 64]
    assert config.gradient_steps == 20  # preset
    assert config.termination == "Hopper-v5"
    assert (config.eval_every, config.checkpoint_every) == (1000, 5000)  # preset


def test_sac_agents_fix_their_schedule():
    config = resolve_config("Hopper-v5", "sac-nub200", {"steps": 9000})
    assert (config.gradient_steps, config.train_every) == (200, "episode")
    with pytest.raises(ValueError, match="gradient_steps: agent 'sac-utd10' fixes"):
        resolve_config("Hopper-v5", "sac-utd10", {"gradient_steps": 3})


@pytest.mark.parametrize(
    "overrides,message",
    [
        (
            {"steps": 900, "count_warmup": True},
            r"steps \(900\) must exceed learning_starts \(5000\) when count_warmup",
        ),
        ({"batch_size": 0}, "batch_size must be a positive integer"),
        ({"gamma": 1.5}, "gamma must lie in"),
        ({"checkpoint_every": 7500}, "checkpoint_every .* multiple of eval_every"),
        ({"framework": "tf"}, "framework must be one of"),
        ({"target_entropy": "high"}, "target_entropy must be a number, 'auto' or 'fixed'"),
    ],
)
def test_bad_settings_name_the_setting(overrides, message):
    with pytest.raises(ValueError, match=message):
        resolve_config("Hopper-v5", "lcer-rm", overrides)


def test_bad_config_files(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        resolve_config("Hopper-v5", "sac", config_file=str(tmp_path / "missing.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("learning_rat = 1\n")
    with pytest.raises(ValueError, match=r"unknown key.*learning_rat"):
        resolve_config("Hopper-v5", "sac", config_file=str(bad))
    broken = tmp_path / "broken.toml"
    broken.write_text("learning_rate = = 1\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        resolve_config("Hopper-v5", "sac", config_file=str(broken))


def test_unknown_env_id_is_an_error():
    with pytest.raises(ValueError, match=r"unknown environment id 'Hoper-v5'.*Hopper-v5"):
        resolve_config("Hoper-v5", "sac")


def test_config_json_round_trip(tmp_path):
    config = resolve_config("Walker2d-v5", "lcer-cc", {"seed": 3})
    path = tmp_path / "config.json"
    path.write_text(config.to_json())
    assert RunConfig.from_json_file(path) == config


def test_per_and_mbpo_presets_follow_table_b2():
    hopper, ip, fetch = (
        env_preset(e) for e in ("Hopper-v5", "InvertedPendulum-v5", "FetchReach-v4")
    )
    assert (hopper["per_alpha"], hopper["per_beta"], hopper["per_epsilon"]) == (0.4, 0.6, 1e-6)
    assert hopper["mbpo_rollout"] == [20, 100, 1, 15] and ip["mbpo_rollout"] == [1, 15, 1, 1]
    assert env_preset("AntTruncated-v5")["mbpo_rollout"] == [20, 100, 1, 25]
    assert fetch["mbpo_rollout"] == [0, 1, 3, 3]  # Table B.3: rollout length 3 throughout
    for preset in (hopper, ip, fetch):
        assert preset["mbpo_real_ratio"] == 0.05 and preset["mbpo_rollout_samples"] == 100_000
        assert (preset["mbpo_model_train_freq"], preset["mbpo_epoch_length"]) == (250, 1000)
    config = resolve_config("Hopper-v5", "mbpo")
    assert config.gradient_steps == 20 and config.train_every == "step"  # Table B.2's UTD
    with pytest.raises(ValueError, match="mbpo_rollout must be four integers"):
        resolve_config("Hopper-v5", "mbpo", {"mbpo_rollout": [1, 2, 5, 3]})


@pytest.mark.parametrize("framework", ["sbx", "sb3"])
def test_fixed_entropy_keeps_alpha_and_auto_learns_it(framework):
    """``target_entropy = 'fixed'`` holds α at ``ent_coef_init``; a number learns it."""
    import gymnasium as gym
    import numpy as np

    from lcer.training import build_model

    def alpha_after(target):
        overrides = {
            "steps": 400,
            "learning_starts": 100,
            "framework": framework,
            "target_entropy": target,
            "ent_coef_init": 0.05,
            "net_arch": [16],
            "device": "cpu",
        }
        config = resolve_config("InvertedPendulum-v5", "sac", overrides)
        model = build_model(config, gym.make("InvertedPendulum-v5"))
        model.learn(300)
        if framework == "sb3":
            coef = (
                model.ent_coef_tensor
                if model.ent_coef_optimizer is None
                else (model.log_ent_coef.exp())
            )
            return float(coef.detach())
        return float(model.ent_coef.apply({"params": model.ent_coef_state.params}))

    assert alpha_after("fixed") == pytest.approx(0.05)
    assert not np.isclose(alpha_after(-1.0), 0.05, rtol=1e-3)


# (env, warm-up, evaluation cadence, fixed α or None, normalized): the thesis' run protocol
THESIS_PROTOCOL = [
    ("InvertedPendulum-v5", 1000, 250, None, False),
    ("Hopper-v5", 5000, 1000, None, False),
    ("Walker2d-v5", 5000, 1000, None, False),
    ("AntTruncated-v5", 5000, 1000, None, False),
    ("HalfCheetah-v5", 5000, 1000, None, False),
    ("FetchReach-v4", 500, 500, 0.2, False),
    ("ShadowHandReach-v1", 500, 500, 0.01, True),
    ("ShadowHandReachHard-v1", 500, 500, 0.01, True),
    ("ShadowHandBlock-v1", 1000, 1000, 0.01, True),
]


@pytest.mark.parametrize("env,warmup,every,alpha,normalized", THESIS_PROTOCOL)
def test_the_thesis_protocol_is_the_preset(env, warmup, every, alpha, normalized):
    preset = env_preset(env)
    assert preset["count_warmup"] is False  # steps count policy steps after the warm-up
    assert (preset["learning_starts"], preset["eval_every"]) == (warmup, every)
    assert preset["checkpoint_every"] % every == 0
    assert all(c % every == 0 for c in preset["checkpoints"])
    assert preset["normalize_observations"] is normalized
    if alpha is None:
        assert isinstance(preset["target_entropy"], float)  # learned α (Table B.2)
    else:
        assert (preset["target_entropy"], preset["ent_coef_init"]) == ("fixed", alpha)


@pytest.mark.parametrize(
    "agent,steps,every",
    [
        ("sac", 20, "episode"),  # the plain "SAC" row on goal tasks: 20 after each episode
        ("sac-nub200", 200, "episode"),
        ("her-sac", 20, "episode"),
        ("her-sac-nub200", 200, "episode"),
        ("her-lcer-rm", 200, "episode"),
        ("her-nmer", 200, "episode"),
        ("her-mbpo", 200, "episode"),
    ],
)
def test_goal_task_update_schedules(agent, steps, every):
    config = resolve_config("FetchReach-v4", agent)
    assert (config.gradient_steps, config.train_every) == (steps, every)
    assert (config.gamma, config.learning_rate, config.batch_size, config.tau) == (
        0.98,
        1e-3,
        256,
        0.005,
    )
    assert config.net_arch == [256, 256, 256] and config.n_sampled_goal == 4


def test_block_steps_per_episode():
    """The ShadowHand envs arrive with the next issue; their presets are here already."""
    block = env_preset("ShadowHandBlock-v1")
    assert (block["gradient_steps"], block["her_gradient_steps"]) == (400, 20)
    assert env_preset("HandManipulateBlock-v1")["gradient_steps"] == 400


def test_steps_count_after_the_warm_up():
    config = resolve_config("Hopper-v5", "sac", {"steps": 30_000})
    assert (config.warmup_offset, config.total_env_steps) == (5000, 35_000)
    old = resolve_config("Hopper-v5", "sac", {"steps": 30_000, "count_warmup": True})
    assert (old.warmup_offset, old.total_env_steps) == (0, 30_000)
    assert resolve_config("Hopper-v5", "sac", {"steps": 100}).total_env_steps == 5100


def test_a_config_written_before_the_protocol_keeps_counting_the_warm_up(tmp_path):
    config = resolve_config("Hopper-v5", "sac", {"steps": 30_000})
    data = json.loads(config.to_json())
    del data["count_warmup"]
    path = tmp_path / "config.json"
    path.write_text(json.dumps(data))
    assert RunConfig.from_json_file(path).count_warmup is True


@pytest.mark.parametrize(
    ("framework", "agent", "refresh"),
    [("sbx", "per-utd20", "call"), ("sb3", "per-utd20", "step"), ("sb3", "sac", "call")],
)
def test_a_per_config_written_before_per_refresh_reads_as_what_it_trained(
    tmp_path, framework, agent, refresh
):
    # SBX's PER refreshed once per call before the field existed; SB3's always per step
    config = resolve_config("Hopper-v5", agent, {"framework": framework})
    data = json.loads(config.to_json())
    del data["per_refresh"]
    path = tmp_path / "config.json"
    path.write_text(json.dumps(data))
    assert RunConfig.from_json_file(path).per_refresh == refresh


def test_lcer_cc_asks_for_each_samples_label_as_algorithm_4_1():
    for env, agent in (("Hopper-v5", "lcer-cc"), ("FetchReach-v4", "her-lcer-cc")):
        assert resolve_config(env, agent, {}).label_mode == "predict"
        assert resolve_config(env, agent, {"label_mode": "stored"}).label_mode == "stored"
    assert resolve_config("Hopper-v5", "lcer-rm", {}).label_mode == "stored"  # not read


def test_a_config_written_before_the_clustering_settings_reads_as_what_it_trained(tmp_path):
    # every LCER run before these fields clustered with the engineered defaults
    for agent in ("lcer-rm", "lcer-cc"):
        data = json.loads(resolve_config("Hopper-v5", agent, {}).to_json())
        for key in ("kmeans_backend", "minibatch_backend", "label_mode"):
            del data[key]
        path = tmp_path / "config.json"
        path.write_text(json.dumps(data))
        config = RunConfig.from_json_file(path)
        assert (config.kmeans_backend, config.minibatch_backend, config.label_mode) == (
            "lloyd", "sculley", "stored"
        )  # fmt: skip


def test_a_given_eval_cadence_moves_the_preset_checkpoint_cadence_onto_it():
    config = resolve_config("Hopper-v5", "sac", {"eval_every": 3000})
    assert config.checkpoint_every == 6000  # 5000 rounded up to a multiple of 3000
