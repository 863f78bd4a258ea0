"""The critic's health over a run: why a UTD-20 SAC run does (or does not) collapse.

Issue 17's diagnosis of ``lcer-rm`` against ``sac-utd20`` on Hopper. For every saved model of
each given run (its rotated checkpoints and its final model) this prints:

- the Q estimate against the Monte-Carlo return of deterministic evaluation episodes (the
  bias that ``q_bias.py`` measures, here at every saved step, not only at the end);
- the critics' TD loss and the global L2 norm of its gradient on a batch of *real* stored
  transitions (uniform over the buffer), and on the batch the run's own buffer hands the
  learner (LCER's synthetic mixup batch; the same uniform kind for SAC). A critic that fits its
  training batches but not the real transitions, or whose gradients grow, shows it here;

and from the run's TensorBoard log, binned per ``--bin`` steps, the means of the critic loss,
the actor loss (about -E[Q] + α log π, so it tracks the scale of the Q values) and α.

    python benchmarks/critic_health.py RUN_DIR [RUN_DIR ...] [--episodes 5] [--batch 1024]

SBX and SB3 SAC runs (Box observations) are supported; the TD loss is SAC's, with the entropy
term and the minimum over the target critics, as the learners compute it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_line
from q_bias import episode_bias


def saved_models(run_dir: Path) -> list[tuple[int, Path, Path | None]]:
    """(step, model.zip, replay_buffer.pkl or None) of each saved model of the run, oldest first."""
    from lcer.rundir import RunDirectory

    run = RunDirectory(run_dir)
    saved = []
    for checkpoint in run.checkpoints():
        if run.checkpoint_problem(checkpoint) is None:
            step = int(RunDirectory.checkpoint_state(checkpoint)["timesteps"])
            saved.append((step, checkpoint / "model.zip", checkpoint / "replay_buffer.pkl"))
    finished = run.finished_state()
    if finished is not None and run.final_model_path.is_file():
        step = int(finished["timesteps"])
        if not saved or step > saved[-1][0]:
            saved.append((step, run.final_model_path, None))
    return saved


def td_loss_and_grad_norm(model: Any, batch: Any, gamma: float, seed: int) -> tuple[float, float]:
    """SAC's critic loss on ``batch`` and the global L2 norm of its gradient."""
    obs, actions = np.asarray(batch.observations), np.asarray(batch.actions)
    next_obs = np.asarray(batch.next_observations)
    rewards = np.asarray(batch.rewards).reshape(-1)
    dones = np.asarray(batch.dones).reshape(-1)
    if hasattr(model.policy, "qf_state"):
        return _sbx_td(model, obs, actions, next_obs, rewards, dones, gamma, seed)
    return _sb3_td(model, obs, actions, next_obs, rewards, dones, gamma, seed)


def _sbx_td(model, obs, actions, next_obs, rewards, dones, gamma, seed) -> tuple[float, float]:
    import jax
    import jax.numpy as jnp

    qf, actor, ent = model.policy.qf_state, model.policy.actor_state, model.ent_coef_state
    _, noise_key, dropout_target, dropout_current = jax.random.split(jax.random.key(seed), 4)
    dist = actor.apply_fn(actor.params, next_obs)
    next_actions = dist.sample(seed=noise_key)
    alpha = ent.apply_fn({"params": ent.params})
    next_q = qf.apply_fn(qf.target_params, next_obs, next_actions, rngs={"dropout": dropout_target})
    target = rewards[:, None] + (1 - dones[:, None]) * gamma * (
        jnp.min(next_q, axis=0) - alpha * dist.log_prob(next_actions)[:, None]
    )

    def loss(params: Any) -> Any:
        q = qf.apply_fn(params, obs, actions, rngs={"dropout": dropout_current})
        return 0.5 * ((target - q) ** 2).mean(axis=1).sum()

    value, grads = jax.value_and_grad(loss)(qf.params)
    norm = jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree_util.tree_leaves(grads)))
    return float(value), float(norm)


def _sb3_td(model, obs, actions, next_obs, rewards, dones, gamma, seed) -> tuple[float, float]:
    import torch as th

    th.manual_seed(seed)
    as_tensor = lambda x: th.as_tensor(x, dtype=th.float32)  # noqa: E731
    obs, actions, next_obs = as_tensor(obs), as_tensor(actions), as_tensor(next_obs)
    rewards, dones = as_tensor(rewards)[:, None], as_tensor(dones)[:, None]
    learned = model.ent_coef_optimizer is not None
    alpha = th.exp(model.log_ent_coef.detach()) if learned else model.ent_coef_tensor
    with th.no_grad():
        next_actions, next_log_prob = model.actor.action_log_prob(next_obs)
        next_q = th.cat(model.critic_target(next_obs, next_actions), dim=1)
        next_q = next_q.min(dim=1, keepdim=True).values
        target = rewards + (1 - dones) * gamma * (next_q - alpha * next_log_prob.reshape(-1, 1))
    model.critic.zero_grad()
    q_values = model.critic(obs, actions)
    loss = 0.5 * sum(((q - target) ** 2).mean() for q in q_values)
    loss.backward()
    norm = th.sqrt(sum((p.grad**2).sum() for p in model.critic.parameters() if p.grad is not None))
    return float(loss), float(norm)


def model_rows(run_dir: Path, episodes: int, batch_size: int) -> list[str]:
    from stable_baselines3.common.buffers import ReplayBuffer

    from lcer.training import agent_class, open_run, task_env

    config, _ = open_run(run_dir)
    env = task_env(config)
    rows = []
    for step, model_path, buffer_path in saved_models(run_dir):
        model = agent_class(config).load(model_path, env=None, device="cpu")
        results = [episode_bias(model, env, config.gamma, seed=10_000 + e) for e in range(episodes)]
        q = np.concatenate([r[0] for r in results])
        g = np.concatenate([r[1] for r in results])
        score = np.mean([r[2] for r in results])
        cells = [f"{np.mean(q):.1f}", f"{np.mean(g):.1f}", f"{np.mean(q - g):+.1f}"]
        if buffer_path is not None:
            model.load_replay_buffer(buffer_path)
            buffer = model.replay_buffer
            np.random.seed(step)  # noqa: NPY002  (SB3's uniform sample uses numpy's global one)
            real_batch = ReplayBuffer.sample(buffer, batch_size)
            real = td_loss_and_grad_norm(model, real_batch, config.gamma, step)
            replayed = td_loss_and_grad_norm(model, buffer.sample(batch_size), config.gamma, step)
            cells += [f"{real[0]:.2f}", f"{real[1]:.1f}"]
            cells += [f"{replayed[0]:.2f}", f"{replayed[1]:.1f}"]
        else:
            cells += ["-"] * 4
        rows.append(f"| {run_dir.name} | {step} | {score:.0f} | " + " | ".join(cells) + " |")
    env.close()
    return rows


def log_rows(run_dir: Path, bin_steps: int) -> list[str]:
    """Binned means of the training scalars the run logged to TensorBoard."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = ("train/critic_loss", "train/actor_loss", "train/ent_coef")
    values: dict[str, dict[int, list[float]]] = {tag: {} for tag in tags}
    for events in sorted((run_dir / "tb").glob("events.out.tfevents.*")):
        accumulator = EventAccumulator(str(events))
        accumulator.Reload()
        for tag in tags:
            if tag in accumulator.Tags()["scalars"]:
                for scalar in accumulator.Scalars(tag):
                    values[tag].setdefault(scalar.step // bin_steps, []).append(scalar.value)
    bins = sorted(set().union(*(v.keys() for v in values.values())))
    rows = []
    for b in bins:
        cells = [f"{np.mean(values[t][b]):.3g}" if b in values[t] else "-" for t in tags]
        span = f"{b * bin_steps}-{(b + 1) * bin_steps}"
        rows.append(f"| {run_dir.name} | {span} | " + " | ".join(cells) + " |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--bin", type=int, default=5000, help="steps per bin of the log table")
    args = parser.parse_args()
    for run_dir in args.runs:
        if not (run_dir / "config.json").is_file():
            parser.error(f"{run_dir} is not a run directory (no config.json)")
    print(machine_line())
    print(
        f"\n## Saved models: Q against Monte-Carlo returns ({args.episodes} episodes), TD loss and "
        f"critic gradient norm on {args.batch} transitions\n"
    )
    print(
        "| run | step | return | mean Q | mean MC return | bias Q - G | TD loss, real "
        "| grad norm, real | TD loss, replayed batch | grad norm, replayed batch |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run_dir in args.runs:
        for row in model_rows(run_dir, args.episodes, args.batch):
            print(row, flush=True)
    print(f"\n## Training log, means per {args.bin} env steps (TensorBoard counts the warm-up)\n")
    print("| run | steps | critic loss | actor loss | α |")
    print("|---|---|---|---|---|")
    for run_dir in args.runs:
        for row in log_rows(run_dir, args.bin):
            print(row)


if __name__ == "__main__":
    main()
