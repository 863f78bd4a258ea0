"""``python -m lcer``: a small end-to-end run (SBX SAC + an lcer buffer), then evaluation.

The full training harness with the thesis' presets is ``lcer train`` (issue 3); this entry
point is the README's quick check that the install works and LCER trains.
"""

from __future__ import annotations

import argparse
import sys
import time

import gymnasium as gym
import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lcer", description=__doc__)
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--buffer", choices=["lcer-rm", "lcer-cc", "nmer"], default="lcer-rm")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--gradient-steps", type=int, default=10)
    parser.add_argument("--n-clusters", type=int, default=1000)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--framework", choices=["sbx", "sb3"], default="sbx")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.steps <= args.learning_starts:
        parser.error(
            f"--steps ({args.steps}) must exceed --learning-starts ({args.learning_starts})"
        )
    try:
        gym.spec(args.env)
    except gym.error.Error as exc:
        parser.error(f"--env: unknown gymnasium id {args.env!r} ({exc})")

    from lcer import LCERReplayBuffer, NMERReplayBuffer

    if args.framework == "sbx":
        from sbx import SAC
    else:
        from stable_baselines3 import SAC
    if args.buffer == "nmer":
        cls, kwargs = NMERReplayBuffer, {}
    else:
        cls, kwargs = LCERReplayBuffer, {"variant": args.buffer[-2:], "n_clusters": args.n_clusters}
    model = SAC(
        "MlpPolicy",
        args.env,
        gradient_steps=args.gradient_steps,
        learning_starts=args.learning_starts,
        replay_buffer_class=cls,
        replay_buffer_kwargs=kwargs,
        seed=args.seed,
    )
    start = time.perf_counter()
    model.learn(args.steps)
    wall = time.perf_counter() - start
    buf = model.replay_buffer
    env = gym.make(args.env)
    returns = []
    for episode in range(args.eval_episodes):
        obs, _ = env.reset(seed=10_000 + episode)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    print(
        f"{args.env} {args.buffer} ({args.framework}) {args.steps} steps in {wall:.1f} s; "
        f"{buf.n_cluster_updates} cluster updates, {buf.cluster_update_time:.2f} s in them"
    )
    print(
        f"eval return over {args.eval_episodes} episodes: mean {np.mean(returns):.1f}, "
        f"std {np.std(returns):.1f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
