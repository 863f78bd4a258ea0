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

Runs of every SBX learner (SAC, DroQ, TD3, CrossQ, TQC) and of SB3's SAC, with Box
observations, are supported; Q and the TD loss are each learner's own (``critic_values.py``):
the minimum over twin critics, or TQC's truncated quantile mixture and quantile Huber loss.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_line
from critic_values import td_loss_and_grad_norm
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
                    if tag == "train/actor_loss" and scalar.value == 0.0:
                        # a call without an actor update: SBX's delayed-policy learners
                        # (CrossQ, TD3) log their loop's initial 0 for it
                        continue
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
