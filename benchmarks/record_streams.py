"""Record the real transition streams the cluster-update benchmarks replay (cached .npz).

python benchmarks/record_streams.py            # InvertedPendulum-v5 and Hopper-v5, 50k
"""

from __future__ import annotations

import argparse
import time

from _common import record_stream


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--envs", nargs="+", default=["InvertedPendulum-v5", "Hopper-v5"])
    parser.add_argument("--steps", type=int, default=50_000)
    args = parser.parse_args()
    for env_id in args.envs:
        start = time.perf_counter()
        data = record_stream(env_id, args.steps)
        print(
            f"{env_id}: {len(data['obs'])} transitions, {int(data['dones'].sum())} episode "
            f"ends, {time.perf_counter() - start:.0f} s"
        )


if __name__ == "__main__":
    main()
