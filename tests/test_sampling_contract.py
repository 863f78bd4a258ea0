"""The sampling contract: every agent's buffer returns ``sample(n)`` rows in random order.

SBX's SAC samples ``batch_size * gradient_steps`` rows at once and cuts them into consecutive
mini-batches; each slice must be a fair sample of the whole call. For each agent the buffer
is the one ``lcer train`` builds, filled by the agent's own random warm-up on the task, and a
per-row marker (a relabelled goal, a model row, a stored slot, a state coordinate) must have
about the same share or mean in each of 20 slices of 256 rows as in the whole 5 120.
"""

import numpy as np
import pytest

from lcer.buffers.shuffled import ShuffledHerReplayBuffer
from lcer.config import resolve_config
from lcer.training import build_model, task_env

BATCH, SLICES = 256, 20
SENTINEL = 1000.0  # a model row's first observation coordinate (never reached by the tasks)
FLAT, GOAL = "InvertedPendulum-v5", "FetchReach-v4"


def filled_buffer(env_id: str, agent: str, steps: int):
    """The agent's buffer after ``steps`` random warm-up steps (no gradient step yet)."""
    config = resolve_config(
        env_id,
        agent,
        # only the random warm-up runs below
        {"framework": "sb3", "net_arch": [16, 16], "steps": steps, "learning_starts": steps},
    )
    env = task_env(config)
    model = build_model(config, env)
    model.learn(total_timesteps=steps)
    return model.replay_buffer


def add_model_rows(buffer, n: int = 20_000) -> None:
    """A pool of model rows marked by ``SENTINEL``, as a model update would leave it."""
    buffer.pool = buffer.pool.resized(n)
    rows = {name: np.zeros((n, dim), np.float32) for name, dim in buffer.pool.fields.items()}
    key = "obs" if "obs" in rows else "observation"
    rows[key][:, 0] = SENTINEL
    buffer.pool.add(rows)


def marker_relabelled(buffer, samples) -> np.ndarray:
    """1 where the desired goal is none of the stored episodes' own goals (HER relabelled)."""
    stored = buffer.observations["desired_goal"][: buffer.size()].reshape(-1, 3)
    own = {tuple(goal) for goal in stored.astype(np.float32)}
    goals = samples.observations["desired_goal"].numpy().astype(np.float32)
    return np.array([tuple(goal) not in own for goal in goals], dtype=float)


def marker_model_row(buffer, samples) -> np.ndarray:
    obs = samples.observations
    first = (obs["observation"] if isinstance(obs, dict) else obs).numpy()[:, 0]
    return (first == SENTINEL).astype(float)


def marker_stored_slot(buffer, samples) -> np.ndarray:
    return buffer.last_indices.astype(float)


def marker_first_coordinate(buffer, samples) -> np.ndarray:
    obs = samples.observations
    return (obs["observation"] if isinstance(obs, dict) else obs).numpy()[:, 0].astype(float)


CASES = [
    ("her-sac", GOAL, marker_relabelled),
    ("her-mbpo", GOAL, marker_model_row),
    ("mbpo", FLAT, marker_model_row),
    ("per", FLAT, marker_stored_slot),
    ("lcer-rm", FLAT, marker_first_coordinate),
    ("lcer-cc", FLAT, marker_first_coordinate),
    ("nmer", FLAT, marker_first_coordinate),
    ("her-lcer-rm", GOAL, marker_first_coordinate),
    ("her-lcer-cc", GOAL, marker_first_coordinate),
    ("her-nmer", GOAL, marker_first_coordinate),
]


@pytest.mark.parametrize(("agent", "env_id", "marker"), CASES, ids=[c[0] for c in CASES])
def test_every_slice_of_a_sample_is_a_fair_sample_of_the_whole(agent, env_id, marker):
    buffer = filled_buffer(env_id, agent, steps=1500)
    if "mbpo" in agent:
        add_model_rows(buffer)
    if agent == "per":  # priorities that differ by slot, as after some training
        slots = np.arange(buffer.n_stored)
        buffer.update_priorities(slots, np.random.default_rng(0).exponential(size=slots.size))
    samples = buffer.sample(BATCH * SLICES)
    values = marker(buffer, samples)
    whole, spread = values.mean(), values.std()
    assert spread > 0, "the marker must vary over the rows for the check to mean anything"
    slices = values.reshape(SLICES, BATCH).mean(axis=1)
    # a uniform random order puts each slice mean within a few standard errors of the whole
    limit = 5 * spread / np.sqrt(BATCH)
    assert np.all(np.abs(slices - whole) < limit), (whole, limit, np.round(slices, 3))


def test_her_sac_agents_use_the_shuffled_her_buffer():
    for agent in ("her-sac", "her-sac-nub200"):
        config = resolve_config(GOAL, agent, {"framework": "sb3", "net_arch": [16, 16]})
        model = build_model(config, task_env(config))
        assert type(model.replay_buffer) is ShuffledHerReplayBuffer


def test_shuffling_keeps_every_row_and_its_fields_together():
    """A permutation, not a redraw: the same multiset of rows, each row intact."""
    buffer = filled_buffer(GOAL, "her-sac", steps=500)
    np.random.seed(3)  # noqa: NPY002  (SB3 samples HER from the global generator)
    shuffled = buffer.sample(512)
    np.random.seed(3)  # noqa: NPY002  (SB3 samples HER from the global generator)
    plain = super(ShuffledHerReplayBuffer, buffer).sample(512)

    def rows(samples):
        parts = [samples.observations[key].numpy() for key in sorted(samples.observations)]
        parts += [samples.actions.numpy(), samples.rewards.numpy(), samples.dones.numpy()]
        return np.concatenate(parts, axis=1)

    a, b = rows(shuffled), rows(plain)
    assert not np.array_equal(a, b)  # the order changed
    np.testing.assert_array_equal(a[np.lexsort(a.T)], b[np.lexsort(b.T)])
