"""CCEP's RDR gradient on its one shared network: the stop-gradient partners (the platform's default) against
the literal gradient of sum_k L_k (`algo.partner_gradient=true`), at the paper's network size.

    python benchmarks/ccep_partner_gradient.py [--actors 5] [--batch 256] [--seed 0]

Prints the ratio of the two gradients' norms over the representation's weights, their cosine, and the largest
entry of |literal - 2 x stop-gradient|. The factor is 2 on any weights, shared or not (d<phi_i, phi_k> reaches
both factors); what differs is what the paper's per-actor loss L_i means: with independent actors its gradient
is the stop-gradient one, on CCEP's shared weights it is the literal one (docs/fidelity.md).
"""

from __future__ import annotations

import argparse

import torch

from rdr.algos.ccep import CCEP, CCEPConfig
from rdr.envs import make_env
from rdr.loop.train import env_spec


def gradient(spec, obs: torch.Tensor, actors: int, literal: bool, seed: int) -> torch.Tensor:
    torch.manual_seed(seed)
    agent = CCEP(spec, CCEPConfig(name="ccep", partner_gradient=literal), actors, 0.001, torch.device("cpu"), seed)
    _, phi = agent.actors(obs)
    representation = [p for layer in agent.actors.net.net.hidden for p in layer.parameters()]
    grads = torch.autograd.grad(agent.rdr_loss(None, phi).sum(), representation)
    return torch.cat([g.flatten() for g in grads]).double()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--actors", type=int, default=5)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    spec = env_spec(make_env("RDR/Nav2D-v1", args.seed))
    obs = 0.5 * torch.randn(args.batch, spec.obs_dim, generator=torch.Generator().manual_seed(args.seed))
    stop, literal = (gradient(spec, obs, args.actors, flag, args.seed) for flag in (False, True))
    cosine = torch.nn.functional.cosine_similarity(literal, stop, dim=0)
    print(f"|literal| / |stop-gradient| = {literal.norm() / stop.norm():.6f}, cosine = {cosine:.8f}, "
          f"max |literal - 2 stop-gradient| = {(literal - 2 * stop).abs().max():.2e}")


if __name__ == "__main__":
    main()
