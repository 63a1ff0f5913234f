"""Batched ensembles: N networks as stacked weights, evaluated with one batched matmul per layer.

Member n of an `EnsembleMLP` computes exactly what a plain `nn.Sequential` of Linear/ReLU layers holding
the same weights computes; stacking only removes the Python loop over members.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn


class EnsembleLinear(nn.Module):
    """`n` independent affine maps; weight [n, in, out], bias [n, 1, out]."""

    def __init__(self, n: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(n, 1, out_features))
        # nn.Linear's default init (kaiming_uniform with a=sqrt(5) reduces to U(-1/sqrt(in), 1/sqrt(in))).
        bound = 1.0 / math.sqrt(in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor, members: slice | None = None) -> Tensor:
        """x: [n, B, in], or [B, in] shared by all members; returns [n, B, out].

        `members` evaluates a contiguous subset of the ensemble (a view of the weights, no copy)."""
        weight, bias = (self.weight, self.bias) if members is None else (self.weight[members], self.bias[members])
        if x.dim() == 2:
            return torch.matmul(x, weight) + bias
        return torch.baddbmm(bias, x, weight)


class EnsembleMLP(nn.Module):
    """`n` MLPs with ReLU hidden layers; returns the output and the last hidden activation (phi)."""

    def __init__(self, n: int, in_dim: int, hidden: Sequence[int], out_dim: int) -> None:
        super().__init__()
        self.n = n
        sizes = [in_dim, *hidden]
        self.hidden = nn.ModuleList(EnsembleLinear(n, a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.head = EnsembleLinear(n, sizes[-1], out_dim)

    def activations(self, x: Tensor, members: slice | None = None) -> list[Tensor]:
        """The post-ReLU output of every hidden layer, first to last (the last is phi)."""
        out = []
        for layer in self.hidden:
            x = torch.relu(layer(x, members))
            out.append(x)
        return out

    def forward(self, x: Tensor, members: slice | None = None) -> tuple[Tensor, Tensor]:
        phi = self.activations(x, members)[-1]
        return self.head(phi, members), phi


class ActorEnsemble(nn.Module):
    """N deterministic actors: representation phi(s) (the hidden layers) and decision module (last layer,
    tanh, scaled by the action bound). One forward gives actions [N, B, A] and phi [N, B, D]."""

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: Sequence[int], max_action: Tensor) -> None:
        super().__init__()
        self.net = EnsembleMLP(n, obs_dim, hidden, act_dim)
        self.register_buffer("max_action", max_action.clone())

    @property
    def n(self) -> int:
        return self.net.n

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        out, phi = self.net(obs)
        return self.max_action * torch.tanh(out), phi

    def hidden(self, obs: Tensor) -> list[Tensor]:
        """Every hidden layer's activations [N, B, H_l], the representation's layers."""
        return self.net.activations(obs)


class CriticEnsemble(nn.Module):
    """M state-action value functions Q_m(s, a); returns [M, B]."""

    def __init__(self, m: int, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.net = EnsembleMLP(m, obs_dim + act_dim, hidden, 1)

    @property
    def m(self) -> int:
        return self.net.n

    def forward(self, obs: Tensor, act: Tensor, members: slice | None = None) -> Tensor:
        return self.net(torch.cat([obs, act], dim=-1), members)[0].squeeze(-1)


def adam(params, lr: float) -> torch.optim.Adam:
    """The optimiser of every network: Adam with torch's fused kernel (one kernel per parameter tensor, CPU
    and CUDA), faster than the default for-loop Adam (docs/performance.md, levers); it rounds differently in
    the last bits, and is deterministic."""
    return torch.optim.Adam(params, lr=lr, fused=True)


def off_diagonal(n: int, fn: Callable[..., Tensor], *inputs: Tensor) -> list[Tensor]:
    """Every member on every other member's input, without the diagonal: for s = 1 .. n-1, row i of result
    s is member (i + s) mod n evaluated on input row i. `fn` maps inputs [n, ...] to member-wise outputs.

    Rolling the inputs by s along the member axis feeds member k the input of row k - s; rolling the
    output back by -s puts it on row i = k - s. Each call is one batched forward of n rows, so the n - 1
    calls cost the n^2 - n member-input pairs needed, not the n^2 of evaluating every member on all inputs."""
    return [fn(*(x.roll(s, 0) for x in inputs)).roll(-s, 0) for s in range(1, n)]


def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Polyak averaging, target <- (1 - tau) target + tau online, as one fused foreach op."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)


class GaussianActorEnsemble(nn.Module):
    """N tanh-squashed Gaussian policies (SAC). The last layer outputs mean and log-std together, which is
    the same function as SAC's two separate heads on one trunk."""

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: Sequence[int], max_action: Tensor,
                 log_std_min: float, log_std_max: float) -> None:
        super().__init__()
        self.net = EnsembleMLP(n, obs_dim, hidden, 2 * act_dim)
        self.register_buffer("max_action", max_action.clone())
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    @property
    def n(self) -> int:
        return self.net.n

    def _heads(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        out, phi = self.net(obs)
        mean, raw = out.chunk(2, dim=-1)
        # Squash log-std smoothly into [min, max] (cleanrl's rescaling) rather than clamping its gradient away.
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(raw) + 1.0)
        return mean, log_std, phi

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Deterministic (evaluation) action tanh(mean) * bound, and phi."""
        mean, _, phi = self._heads(obs)
        return self.max_action * torch.tanh(mean), phi

    def hidden(self, obs: Tensor) -> list[Tensor]:
        return self.net.activations(obs)

    def sample(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """A reparameterised action [N, B, A] and its log-probability [N, B].

        The log-probability is that of the squashed action tanh(u) in [-1, 1]^A, before the scaling by the
        bound (the SAC authors' normalised action space, as in Stable-Baselines3 and Spinning Up): it does
        not depend on the bound, so one target entropy -dim(A) means the same on every task
        (docs/fidelity.md, "SAC")."""
        mean, log_std, _ = self._heads(obs)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        squashed = torch.tanh(u)
        gauss = -0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        jacobian = torch.log(1 - squashed**2 + 1e-6)
        return self.max_action * squashed, (gauss - jacobian).sum(dim=-1)
