"""What SER-DA's selective replay (rdr/algos/selective.py) costs per 1000 env steps, next to the training it serves.

    python benchmarks/selective_cost.py --size 1000000 --obs-dim 17 --act-dim 6 --device cpu

Per 1000 env steps the sampler does 1000 labellings of a new transition, 1000 selective draws (beyond what
a uniform draw costs), about two rebuilds of its cached CDF (when its window of 1024 slots is used up, and
after each JS estimate), one JS estimate (every 1000 gradient steps) and a fifth of a K-means refit
(every 5000 env steps). Each part is timed on a full buffer of --size random transitions and
compared with the time of 1000 updates of the base method (DARC, the default base) at the given network
size. Timings are wall clock: on a shared machine, repeat and take the smaller numbers.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch

from rdr.algos.base import EnvSpec
from rdr.algos.darc import DARC, DARCConfig
from rdr.algos.selective import SelectiveSampler, SelectiveSettings
from rdr.storage.buffer import ReplayBuffer


def seconds(fn: Callable[[], object], repeat: int, device: torch.device) -> float:
    """Mean wall time of fn over `repeat` calls, after one warm-up call."""
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(repeat):
        fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - start) / repeat


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=1_000_000, help="transitions in the (full) buffer")
    parser.add_argument("--obs-dim", type=int, default=17)
    parser.add_argument("--act-dim", type=int, default=6)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)

    buffer = ReplayBuffer(args.obs_dim, args.act_dim, args.size, device)
    for key, value in buffer.data.items():
        value.copy_(torch.randn_like(value) if key != "act" else torch.rand_like(value) * 2 - 1)
    buffer.size, buffer.ptr = args.size, 0
    spec = EnvSpec(args.obs_dim, args.act_dim, np.ones(args.act_dim, dtype=np.float32))
    agent = DARC(spec, DARCConfig(name="darc", hidden=[args.hidden] * 2, batch_size=args.batch), 2, 0.001,
                 device, 0)
    settings = SelectiveSettings()
    sampler = SelectiveSampler(settings, 2, agent.max_action, device)

    def behaviour(obs: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return agent.actors(obs)[0]

    sampler.inserted = settings.refit_every  # due: the first observe fits
    sampler.observe(buffer, behaviour)

    def one_step() -> None:  # what observe does on an ordinary env step: label one new transition
        buffer.ptr = (buffer.ptr + 1) % buffer.capacity
        sampler.observe(buffer, behaviour)

    sampler.updates = 1  # keep the JS estimate out of the per-step timing

    def uniform_draw() -> torch.Tensor:
        return torch.randint(0, buffer.size, (2, args.batch), device=device)

    def rebuild_and_draw() -> None:
        sampler.restart_window(buffer)
        sampler.sample(buffer, 2, args.batch)

    draw = seconds(lambda: sampler.sample(buffer, 2, args.batch), 200, device)
    parts = {
        "label new transition (x1000)": 1000 * seconds(one_step, 200, device),
        "selective draw (x1000)": 1000 * (draw - seconds(uniform_draw, 200, device)),
        "CDF rebuild (x2)": 2 * (seconds(rebuild_and_draw, 5, device) - draw),
        "JS estimate (x1)": seconds(lambda: sampler.estimate_js(buffer, behaviour), 5, device),
        "K-means refit (x0.2)": 0.2 * seconds(lambda: sampler.fit(buffer), 3, device),
    }
    total = sum(parts.values())
    train = 1000 * seconds(lambda: agent.update(buffer), 20, device)
    print(f"buffer {args.size} x obs {args.obs_dim}, DARC {args.hidden}-{args.hidden} batch {args.batch}, "
          f"{device}, {torch.get_num_threads()} threads; seconds per 1000 env steps:")
    for name, value in parts.items():
        print(f"  {name:32s} {value:8.3f}")
    print(f"  {'selective replay, total':32s} {total:8.3f}")
    print(f"  {'DARC updates (x1000)':32s} {train:8.3f}")
    print(f"  selective replay / training = {total / train:.1%}")


if __name__ == "__main__":
    main()
