"""TEEN, RECONSTRUCTED (Li, Gong, He, Hou, NeurIPS 2023, arXiv 2310.11138: "Keep Various Trajectories").

TEEN has no public code and only its abstract is available; this is the spec's reconstruction (section
3.1), a TD3-based ensemble of N members, each an actor with its own twin critic:

- acting: one member, drawn uniformly at each episode start, acts for the whole episode (plus noise);
- "different samples per actor": member k trains on its own minibatch B_k, drawn independently;
- critic k: y_k = r_k + gamma * not_done * min(Q'_k1, Q'_k2)(s', pi'_k(s') + clipped noise);
- actor k (delay 2): -Q_k1(s, pi_k(s)) on B_k, plus beta * RDR against the others on B_k;
- `teen_variant=full` adds the trajectory-diversity bonus r_k = r + alpha log D(k | s, a) <= 0, where the
  discriminator D learns which member acted from the agent's own transitions; `no_disc` is the plain
  ensemble (alpha = 0, no discriminator). The bonus is the mutual-information reward log D(k|s,a) - log p(k)
  without its constant log p(k) = -log N: a constant per step changes nothing but the value of living
  longer, and a positive one pays a member to stay out of a terminal goal (docs/fidelity.md, "TEEN");
  `log_n_offset=true` restores the constant (the spec's literal bonus), for the sensitivity of that choice;
- evaluation (`eval_rule`): the mean action over the members (SUNRISE's evaluation, the default),
  argmax_k Q_k1(s, pi_k(s)) per state, or argmax_k of the mean of all critics at pi_k(s) per state (SUNRISE's
  UCB selection without its bonus); TEEN's own is unverified.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from rdr.algos.base import ActorCritic
from rdr.config.schema import AlgoConfig, Check, at_least, one_of, positive
from rdr.learning.nets import CriticEnsemble, EnsembleMLP, adam
from rdr.storage.buffer import Batch, ReplayBuffer

VARIANTS = ("full", "no_disc")
EVAL_RULES = ("mean_action", "argmax_q", "argmax_mean_q")
LOG_D_FLOOR = math.log(1e-3)  # log D is clipped here, so one confident "not k" cannot dominate the reward


@dataclass
class TEENConfig(AlgoConfig):
    default_actors: int = 5
    teen_variant: str = "full"  # full: with the discriminator bonus; no_disc: the plain ensemble
    alpha: float = 0.05  # bonus weight; the spec's value for the navigation tasks (0.2 for locomotion)
    disc_lr: float = 1e-3
    # true: the bonus is the mutual-information reward alpha (log D + log N), positive where D recognises the
    # member; false: alpha log D <= 0 (docs/fidelity.md, "TEEN's bonus and termination")
    log_n_offset: bool = False
    # mean_action: the members' mean action (SUNRISE's evaluation; the spec's); argmax_q: at each state the member
    # whose action its own critic values most, argmax_k Q_k1(s, pi_k(s)) (the spec's secondary metric);
    # argmax_mean_q: the member whose action all 2N critics value most on average (SUNRISE's UCB pick, lambda 0)
    eval_rule: str = "mean_action"

    def checks(self, n_actors: int) -> dict[str, Check]:
        return {**super().checks(n_actors), "teen_variant": one_of(self.teen_variant, VARIANTS),
                "eval_rule": one_of(self.eval_rule, EVAL_RULES),
                "alpha": at_least(self.alpha, 0), "disc_lr": positive(self.disc_lr)}


class TEEN(ActorCritic):
    name = "teen"
    compilable = False  # untested with the discriminator step around the shared update
    config_class = TEENConfig
    min_actors = 2
    max_actors = None
    paired = True  # member k = actor k + its critics + minibatch k

    def setup(self) -> None:
        spec, cfg, n, device = self.spec, self.cfg, self.n_actors, self.device
        # A twin critic per member: critic h * N + k is head h of member k, trained on minibatch k. The
        # paired layout of the base builds one critic per member, so the critics are rebuilt here.
        self.n_critics = 2 * n
        self.critics = CriticEnsemble(2 * n, spec.obs_dim, spec.act_dim, cfg.hidden).to(device)
        self.critic_target = copy.deepcopy(self.critics).requires_grad_(False)
        self.critic_opt = adam(self.critics.parameters(), cfg.critic_lr)
        self.critic_batch = torch.arange(2 * n, device=device) % n
        self.actor_critic = slice(0, n)  # actor k follows its first head Q_k1
        self.member = self.draw_member()
        self.discriminator: EnsembleMLP | None = None
        # Discriminator data: which member acted in each buffer slot, for the agent's own transitions (the
        # loop's random start steps have no member); created at the first update, when the buffer is known.
        self.labels: Tensor | None = None
        self.own_steps = 0
        if cfg.teen_variant == "full":
            self.discriminator = EnsembleMLP(1, spec.obs_dim + spec.act_dim, cfg.hidden, n).to(device)
            self.disc_opt = adam(self.discriminator.parameters(), cfg.disc_lr)

    # ----- acting ---------------------------------------------------------------------------------------
    def draw_member(self) -> int:
        return int(self.rng.integers(self.n_actors))

    def select(self, obs: Tensor, actions: Tensor) -> Tensor:
        return actions[self.member]

    def on_episode_end(self, episode_return: float) -> None:
        self.member = self.draw_member()

    def eval_act(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
            actions, _ = self.actors(obs_t)
            if self.cfg.eval_rule == "mean_action":
                return actions.mean(dim=0)[0].cpu().numpy()
            if self.cfg.eval_rule == "argmax_q":
                values = self.actor_values(obs_t)[:, 0]
            else:  # every member's action under all 2N critics: [2N, N], averaged over the critics
                values = self.critics(obs_t.expand(self.n_actors, -1), actions[:, 0]).mean(dim=0)
            best = values.argmax()  # the first maximum: ties go to member 1
        return actions[best, 0].cpu().numpy()

    # ----- critics ------------------------------------------------------------------------------------------
    def next_values(self, batch: Batch) -> Tensor:
        """min(Q'_k1, Q'_k2) at target actor k's smoothed action, on minibatch k: [1, N, B]."""
        actions, _ = self.actor_target(batch.next_obs)  # member k on its own next states
        actions = self.clip_action(actions + self.smoothing_noise(actions))
        q = self.critic_target(batch.next_obs[self.critic_batch], actions[self.critic_batch])
        return q.reshape(2, self.n_actors, -1).min(dim=0).values.unsqueeze(0)

    def critic_targets(self, batch: Batch) -> Tensor:
        """y_k = r + alpha log D(k | s, a) + gamma not_done V_k(s'): the bonus is a reward of the transition's
        own (s, a), so a terminal transition gets its own step's bonus and nothing is bootstrapped past it."""
        y = super().critic_targets(batch)
        if self.discriminator is None:
            return y
        return y + self.cfg.alpha * self.diversity_bonus(batch.obs, batch.act)

    def diversity_bonus(self, obs: Tensor, act: Tensor) -> Tensor:
        """log D(k | s, a) on member k's minibatch, [N, B], clipped below at log 1e-3: in [-6.9, 0], near 0
        where (s, a) is recognisably member k's and -log N where D cannot tell the members apart. Never
        positive, so a longer episode never earns more bonus: no incentive to avoid termination."""
        n, b, _ = obs.shape
        logits, _ = self.discriminator(torch.cat([obs, act], dim=-1).reshape(n * b, -1))
        log_d = F.log_softmax(logits[0].reshape(n, b, n), dim=-1)
        own = torch.arange(n, device=obs.device)
        bonus = log_d[own, :, own].clamp_min(LOG_D_FLOOR)
        return bonus + math.log(n) if self.cfg.log_n_offset else bonus

    # ----- the update ----------------------------------------------------------------------------------
    def update(self, buffer: ReplayBuffer) -> dict[str, Tensor]:
        if self.discriminator is None:
            return super().update(buffer)
        self.own_steps += 1
        if self.labels is None:
            self.labels = torch.zeros(buffer.capacity, dtype=torch.long, device=self.device)
        # The loop stores the transition, then calls update, then on_episode_end: the member is the one
        # that acted in the newest slot.
        self.labels[(buffer.ptr - 1) % buffer.capacity] = self.member
        disc_loss = self.update_discriminator(buffer)
        return {**super().update(buffer), "disc_loss": disc_loss}

    def update_discriminator(self, buffer: ReplayBuffer) -> Tensor:
        """One cross-entropy step of D on the agent's own transitions, the newest min(own_steps, size)."""
        labelled = min(self.own_steps, buffer.size)
        age = torch.randint(0, labelled, (self.cfg.batch_size,), device=self.device)
        idx = (buffer.ptr - 1 - age) % buffer.capacity
        logits, _ = self.discriminator(torch.cat([buffer.data["obs"][idx], buffer.data["act"][idx]], dim=-1))
        loss = F.cross_entropy(logits[0], self.labels[idx])
        self.disc_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.disc_opt.step()
        return loss.detach()

    # ----- state ---------------------------------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module | torch.optim.Optimizer]:
        parts = super().modules()
        if self.discriminator is not None:
            parts.update(discriminator=self.discriminator, disc_opt=self.disc_opt)
        return parts

    def state_dict(self) -> dict:
        return {**super().state_dict(), "member": self.member, "own_steps": self.own_steps,
                "labels": self.labels}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.member, self.own_steps = int(state["member"]), int(state["own_steps"])
        self.labels = None if state["labels"] is None else state["labels"].to(self.device)
