"""Performance levers applied to a live agent (monkeypatching), to measure them next to the code as it is.

Each lever is a function agent -> None: the alternatives rdr/ did not take (for-loop or foreach Adam,
backward() in the actor step, a leaner act()) and the opt-in torch.compile. docs/performance.md records
what each gave; the levers that helped (fused Adam, DARC without discarded work) are now rdr/'s code.
"""

from __future__ import annotations

import types

import numpy as np
import torch
from torch import Tensor, nn

from rdr.algos.base import ActorCritic
from rdr.config.schema import AlgoConfig
from rdr.storage.buffer import Batch, ReplayBuffer


def _replace_adam(agent: ActorCritic, **options) -> None:
    for name in ("actor_opt", "critic_opt"):
        old = getattr(agent, name)
        group = old.param_groups[0]
        setattr(agent, name, torch.optim.Adam(group["params"], lr=group["lr"], **options))


def forloop_adam(agent: ActorCritic) -> None:
    """torch.optim.Adam's CPU default (a Python loop over parameters), which rdr.learning.nets.adam replaced."""
    _replace_adam(agent, foreach=False, fused=False)


def foreach_adam(agent: ActorCritic) -> None:
    """torch.optim.Adam(foreach=True): multi-tensor ops; torch's default only on CUDA."""
    _replace_adam(agent, foreach=True)


def plain_backward(agent: ActorCritic) -> None:
    """The actor step with loss.backward() (critic weight gradients computed and discarded) instead of
    autograd.grad(loss, actor_params): what base.py avoids, to measure what avoiding it is worth."""

    def update_actors(self: ActorCritic, batch: Batch) -> dict[str, Tensor]:
        loss, logs = self.actor_objective(batch)
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()  # the critics' .grad is cleared by critic_opt.zero_grad(set_to_none=True) next update
        self.actor_opt.step()
        return logs

    agent.update_actors = types.MethodType(update_actors, agent)


def compiled(agent: ActorCritic) -> None:
    """The opt-in `compile=true` (ActorCritic.compile: inductor on the two objectives)."""
    agent.compile()


def fast_act(agent: ActorCritic) -> None:
    """act() with torch.from_numpy (no dtype-checking copy), inference_mode, and the noise added in place."""

    def act(self: ActorCritic, obs: np.ndarray, explore: bool) -> np.ndarray:
        with torch.inference_mode():
            obs_t = torch.from_numpy(np.asarray(obs, dtype=np.float32)).unsqueeze(0)
            actions, _ = self.actors(obs_t)
            action = self.select(obs_t, actions[:, 0]).numpy()
        if explore:
            bound = self.spec.max_action
            action = action + self.rng.normal(0.0, self.cfg.expl_noise * bound, size=action.shape)
            np.clip(action, -bound, bound, out=action)
        return action.astype(np.float32, copy=False)

    agent.act = types.MethodType(act, agent)


LEVERS = {"forloop": forloop_adam, "foreach": foreach_adam, "backward": plain_backward, "compiled": compiled,
          "fast_act": fast_act}


# ----- the scaling probe: N independent actor-critic pairs, batched against a loop of nn.Modules ------------
class IndependentPairs(ActorCritic):
    """N independent (actor i, critic i, minibatch i) pairs, every pair updated every step (policy_freq 1),
    each with its own target actor and target critic: the project's batched ensembles, Adam and update
    schedule (ActorCritic.update) without any cross-pair term. Not registered (no `name`)."""

    paired = True
    max_actors = None

    def critic_targets(self, batch: Batch) -> Tensor:
        actions, _ = self.actor_target(batch.next_obs)  # [N, B, A], pair i on minibatch i
        actions = self.clip_action(actions + self.smoothing_noise(actions))
        q = self.critic_target(batch.next_obs, actions)  # [N, B]
        return batch.rew + self.cfg.gamma * batch.not_done * q


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1])


class LoopPairs:
    """The same N pairs as separate nn.Modules, each with its own Adams, updated one after another in Python:
    what a per-actor loop over plain modules costs. Same math and FLOPs as `IndependentPairs`."""

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: list[int], max_action: Tensor,
                 cfg: AlgoConfig, fused: bool = False) -> None:
        import copy

        self.n, self.cfg, self.max_action = n, cfg, max_action
        self.actors = [mlp([obs_dim, *hidden, act_dim]) for _ in range(n)]
        self.critics = [mlp([obs_dim + act_dim, *hidden, 1]) for _ in range(n)]
        self.actor_targets = [copy.deepcopy(a).requires_grad_(False) for a in self.actors]
        self.critic_targets = [copy.deepcopy(c).requires_grad_(False) for c in self.critics]
        opt = {"fused": True} if fused else {}
        self.actor_opts = [torch.optim.Adam(a.parameters(), lr=cfg.actor_lr, **opt) for a in self.actors]
        self.critic_opts = [torch.optim.Adam(c.parameters(), lr=cfg.critic_lr, **opt) for c in self.critics]

    def update(self, buffer: ReplayBuffer) -> None:
        c, bound = self.cfg, self.max_action
        batch = buffer.sample(self.n, c.batch_size)  # one [N, B] draw, as the batched version
        for i in range(self.n):
            obs, act, nxt = batch.obs[i], batch.act[i], batch.next_obs[i]
            with torch.no_grad():
                a2 = bound * torch.tanh(self.actor_targets[i](nxt))
                noise = (torch.randn_like(a2) * c.policy_noise * bound).clamp(-c.noise_clip * bound,
                                                                              c.noise_clip * bound)
                a2 = torch.max(torch.min(a2 + noise, bound), -bound)
                y = batch.rew[i] + c.gamma * batch.not_done[i] * self.critic_targets[i](torch.cat([nxt, a2], -1))[:, 0]
            q = self.critics[i](torch.cat([obs, act], -1))[:, 0]
            loss = ((q - y) ** 2).mean()
            self.critic_opts[i].zero_grad(set_to_none=True)
            loss.backward()
            self.critic_opts[i].step()
            params = list(self.actors[i].parameters())
            pi = bound * torch.tanh(self.actors[i](obs))
            actor_loss = -self.critics[i](torch.cat([obs, pi], -1)).mean()
            for p, g in zip(params, torch.autograd.grad(actor_loss, params)):
                p.grad = g
            self.actor_opts[i].step()
            with torch.no_grad():
                torch._foreach_lerp_(list(self.critic_targets[i].parameters()), list(self.critics[i].parameters()),
                                     c.tau)
                torch._foreach_lerp_(list(self.actor_targets[i].parameters()), params, c.tau)
