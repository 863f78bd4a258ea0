"""Q-value estimates against Monte-Carlo returns: is a run's critic over- or under-estimating?

For each given run directory (the final model, or the newest intact checkpoint of an
unfinished run) this plays ``--episodes`` deterministic evaluation episodes, and at every
step compares the critics' estimate Q(s, a) (the learner's own: the minimum over SAC's twin
critics, as the target uses; TQC's truncated quantile mean; ``critic_values.py``) with the
discounted return actually collected from that step on. A UTD-20 SAC that collapses
typically shows a large positive bias (Q far above the return); the issue's diagnosis of
``sac-utd20`` against ``lcer-rm`` on Hopper reads exactly this table.

Only steps at least ``1 / (1 - gamma)`` before a time-limit truncation are scored (the
return of a truncated tail is cut short); terminal steps end the sum exactly.

    python benchmarks/q_bias.py RUN_DIR [RUN_DIR ...] [--episodes 10]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_line
from critic_values import q_values


def load_run(run_dir: Path):
    from lcer.rundir import RunDirectory
    from lcer.training import agent_class, open_run, task_env

    config, run = open_run(run_dir)
    model_path = RunDirectory(run.path).model_path()
    env = task_env(config)
    model = agent_class(config).load(model_path, env=None, device="cpu")
    return config, model, env, model_path


def episode_bias(model, env, gamma: float, seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(Q estimates, discounted returns) of the scored steps of one deterministic episode,
    and its undiscounted return."""
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards = [], [], []
    terminated = truncated = False
    while not (terminated or truncated):
        action, _ = model.predict(obs, deterministic=True)
        observations.append(obs)
        actions.append(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(reward)
    returns = np.zeros(len(rewards))
    running = 0.0
    for t in reversed(range(len(rewards))):
        running = rewards[t] + gamma * running
        returns[t] = running
    scored = len(rewards) if terminated else max(0, len(rewards) - int(1 / (1 - gamma)))
    q = q_values(model, np.asarray(observations[:scored]), np.asarray(actions[:scored]))
    return q, returns[:scored], float(np.sum(rewards))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args()
    print(machine_line())
    print(
        "\n| run | model | return (undiscounted) | mean Q | mean MC return | bias Q - G "
        "| bias / abs(G) | scored steps |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for run_dir in args.runs:
        config, model, env, model_path = load_run(run_dir)
        qs, gs, totals = [], [], []
        for episode in range(args.episodes):
            q, g, total = episode_bias(model, env, config.gamma, seed=10_000 + episode)
            qs.append(q)
            gs.append(g)
            totals.append(total)
        q, g = np.concatenate(qs), np.concatenate(gs)
        bias = float(np.mean(q - g)) if len(q) else float("nan")
        relative = bias / max(float(np.mean(np.abs(g))), 1e-8) if len(g) else float("nan")
        where = "final" if model_path.parent == run_dir else model_path.parent.name
        print(
            f"| {run_dir.name} | {where} | {np.mean(totals):.0f} | {np.mean(q):.1f} "
            f"| {np.mean(g):.1f} "
            f"| {bias:+.1f} | {relative:+.2f} | {len(q)} |"
        )
        env.close()


if __name__ == "__main__":
    main()
