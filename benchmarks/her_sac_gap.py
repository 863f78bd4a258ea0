"""Why HER+SAC (20 gradient steps per episode) trails the thesis' cell on the ShadowHand tasks.

The thesis' HER+SAC is "vanilla SAC, adapted to work with HER, code based on TianhongDai"
(Table 5.1): the DDPG+HER code of ``TianhongDai/hindsight-experience-replay``. That code, like
the HER paper's baselines, clips the critic's TD target to [-1 / (1 - γ), 0], the range of
returns a -1/0 sparse reward allows; its targets track the online nets by one soft update
of 1 - 0.95 after each cycle of 40 gradient steps (2 episodes); and its goal normalizer is
fitted on HER-relabelled goals. Table B.3 lists none of these. This
script trains HER+SAC side by side, same seeds, with and without these two details, to say
how much of the gap they explain:

- ``her-sac``: lcer's HER+SAC as it was (Table B.3: SBX SAC, τ 0.005 after every gradient
  step; SB3's ``VecNormalize``, one mean/std per key: ``goal_statistics = "per-key"``);
- ``her-sac + clip``: the same with the TD target clipped to [-1 / (1 - γ), 0];
- ``her-sac + clip + cycle targets``: also the target nets' pace of the reference code: its
  one soft update of 0.05 per 40 gradient steps, as a per-step τ of 1 - 0.95^(1/40) = 0.00128
  (SBX updates the targets after every gradient step);
- ``her-sac + shared goal statistics``: achieved and desired goals normalized with one running
  mean and std, as the reference code's goal normalizer (fitted on HER-relabelled goals),
  instead of VecNormalize's one per key: lcer's default since (``lcer/normalization.py``).

    python benchmarks/her_sac_gap.py [--env ShadowHandReachHard-v1] [--seeds 0 1 2]
        [--steps 10000] [--out results/her-sac-gap]

Runs resume: rerunning the command reuses finished runs. Prints, per variant, the success
rate μ EMA over seeds at each 2.5k steps (the thesis' smoothing) and the raw mean at the end.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_line


def clipped_target_sac() -> type:
    """SBX SAC whose critic regresses on TD targets clipped to [-1 / (1 - γ), 0]."""
    import flax
    import jax
    import jax.numpy as jnp
    from sbx import SAC

    class ClippedTargetSAC(SAC):
        @staticmethod
        @jax.jit
        def update_critic(
            actor_state: Any,
            qf_state: Any,
            ent_coef_state: Any,
            observations: jax.Array,
            actions: jax.Array,
            next_observations: jax.Array,
            rewards: jax.Array,
            dones: jax.Array,
            discounts: jax.Array,
            key: jax.Array,
        ) -> Any:
            key, noise_key, dropout_target, dropout_current = jax.random.split(key, 4)
            dist = actor_state.apply_fn(actor_state.params, next_observations)
            next_actions = dist.sample(seed=noise_key)
            alpha = ent_coef_state.apply_fn({"params": ent_coef_state.params})
            next_q = qf_state.apply_fn(
                qf_state.target_params,
                next_observations,
                next_actions,
                rngs={"dropout": dropout_target},
            )
            soft_next = jnp.min(next_q, axis=0) - alpha * dist.log_prob(next_actions)[:, None]
            target = rewards[:, None] + (1 - dones[:, None]) * discounts[:, None] * soft_next
            # the returns a -1/0 reward allows: [-1 / (1 - γ), 0] (discounts hold γ)
            target = jnp.clip(target, -1.0 / (1.0 - discounts[:, None]), 0.0)

            def loss(params: flax.core.FrozenDict, dropout_key: jax.Array) -> jax.Array:
                q = qf_state.apply_fn(params, observations, actions, rngs={"dropout": dropout_key})
                return 0.5 * ((target - q) ** 2).mean(axis=1).sum()

            value, grads = jax.value_and_grad(loss)(qf_state.params, dropout_current)
            return qf_state.apply_gradients(grads=grads), (value, alpha), key

    return ClippedTargetSAC


@contextmanager
def patched(variant: dict[str, Any]) -> Iterator[None]:
    """Make lcer's training build (and reload) the variant's SAC class."""
    import lcer.training as training

    original = training.agent_class
    if variant.get("clip"):
        cls = clipped_target_sac()
        training.agent_class = lambda config: cls  # type: ignore[assignment]
    try:
        yield
    finally:
        training.agent_class = original


PER_KEY = {"goal_statistics": "per-key"}  # lcer's goal normalization before the fix
VARIANTS: dict[str, dict[str, Any]] = {
    "her-sac": {"settings": PER_KEY},
    "her-sac + clip": {"clip": True, "settings": PER_KEY},
    # one soft update of 0.05 per 40 gradient steps has the time constant of 1 - 0.95^(1/40)
    "her-sac + clip + cycle targets": {
        "clip": True,
        "settings": {**PER_KEY, "tau": 1 - 0.95 ** (1 / 40)},
    },
    "her-sac + shared goal statistics": {"settings": {"goal_statistics": "shared"}},
}


def run_variant(name: str, env: str, seed: int, steps: int, out: Path) -> list[tuple[int, float]]:
    """(step, success rate) of one run, training (or resuming) it unless it finished before."""
    import lcer.training as training

    variant = VARIANTS[name]
    run_name = f"{env}_{name.replace(' + ', '+').replace(' ', '-')}_s{seed}"
    path = out / run_name
    with patched(variant):
        if (path / "config.json").is_file():
            if not (path / "state.json").is_file():
                training.resume(path, progress=False)
        else:
            overrides = variant.get("settings", {})
            training.train(
                env,
                "her-sac",
                steps=steps,
                seed=seed,
                out=out,
                name=run_name,
                progress=False,
                **overrides,
            )
    with (path / "progress.csv").open(newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["eval_success_rate"]]
    return [(int(r["timesteps"]), float(r["eval_success_rate"])) for r in rows]


def ema(values: list[float], factor: float = 0.75) -> list[float]:
    smoothed: list[float] = []
    for x in values:
        smoothed.append(x if not smoothed else factor * smoothed[-1] + (1 - factor) * x)
    return smoothed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env", default="ShadowHandReachHard-v1")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--out", type=Path, default=Path("results/her-sac-gap"))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = parser.parse_args()
    print(machine_line())
    marks = [m for m in (2_500, 5_000, 7_500, 10_000, args.steps) if m <= args.steps]
    marks = sorted(set(marks))
    print(f"\n## HER+SAC on {args.env}: success % μ EMA over seeds {args.seeds}\n")
    print(
        "| variant | "
        + " | ".join(f"{m // 1000 if m % 1000 == 0 else m / 1000}k" for m in marks)
        + " | raw μ at the end | per seed at the end |"
    )
    print("|---|" + "---|" * (len(marks) + 2))
    for name in args.variants:
        curves = {}
        for seed in args.seeds:
            rows = run_variant(name, args.env, seed, args.steps, args.out)
            steps_seen = [s for s, _ in rows]
            curves[seed] = dict(zip(steps_seen, ema([v for _, v in rows]), strict=True))
            curves[seed]["raw"] = rows[-1][1]
        cells = [
            f"{100 * np.mean([curves[s].get(m, np.nan) for s in args.seeds]):.0f}" for m in marks
        ]
        raw = [curves[s]["raw"] for s in args.seeds]
        print(
            f"| {name} | "
            + " | ".join(cells)
            + f" | {100 * np.mean(raw):.0f} | "
            + ", ".join(f"{100 * r:.0f}" for r in raw)
            + " |",
            flush=True,
        )


if __name__ == "__main__":
    main()
