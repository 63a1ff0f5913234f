"""Population strategies for the evolutionary baselines (CMAES and CEPG).

Both strategies are small ask/tell objects over flat float parameter vectors: the caller flattens an
actor's parameters, ``ask`` returns candidate vectors, the caller evaluates (and, in CEM-RL, moves some of
them by gradient steps) and hands them back with their fitness to ``tell``. Fitness is maximised.

* :class:`SepCEM` is the separable cross-entropy method of CEM-RL (Pourchot & Sigaud, ICLR 2019,
  arXiv 1810.01222), as coded in the ``sepCEM`` class of apourchot/CEM-RL ``ES.py``; it is the search
  distribution of the CEPG baseline (spec sections 4.3 and 5).
* :class:`SepCMAES` is separable CMA-ES (Ros & Hansen, PPSN 2008, "A Simple Modification in CMA-ES
  Achieving Linear Time and Space Complexity"), with the constants and update order of the ``sepCMAES``
  class of the same ``ES.py``; it is the search distribution of the CMAES baseline (spec section 4.2).

Both keep float64 state, own a ``numpy.random.Generator`` and serialise to plain dicts of tensors and
python values, so that ``torch.load(..., weights_only=True)`` restores a run bit for bit. See
docs/population.md for the fidelity choices and for why SepCMAES does not wrap the ``cma`` package.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import torch

__all__ = ["PopulationStrategy", "SepCEM", "SepCMAES", "STRATEGIES", "log_rank_weights", "make_strategy"]


def log_rank_weights(parents: int) -> np.ndarray:
    """Recombination weights w_i proportional to ln((parents + 1) / i), i = 1..parents, summing to 1.

    These are the weights of both ``sepCEM`` and ``sepCMAES`` in CEM-RL's ES.py (the positive half of the
    usual CMA-ES weights). For parents = 5: about [0.430, 0.263, 0.166, 0.097, 0.044].
    """
    if parents < 1:
        raise ValueError(f"parents must be >= 1, got {parents}")
    ranks = np.arange(1, parents + 1, dtype=np.float64)
    raw = math.log(parents + 1) - np.log(ranks)
    return raw / raw.sum()


def _tensor(array: np.ndarray) -> torch.Tensor:
    """A float64 tensor owning a copy of ``array`` (safe for ``torch.save``; no numpy objects pickled)."""
    return torch.from_numpy(np.array(array, dtype=np.float64, copy=True))


def _vector(value: Any, dim: int, key: str) -> np.ndarray:
    """Read a length-``dim`` float64 vector from a tensor or array stored in a state dict."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    array = np.array(value, dtype=np.float64, copy=True)
    if array.shape != (dim,):
        raise ValueError(f"state entry {key!r} has shape {array.shape}, expected ({dim},)")
    return array


def _plain_rng_state(state: dict) -> dict:
    """Deep copy of a numpy bit-generator state with only python ints and strings (torch-loadable)."""
    return {
        k: _plain_rng_state(v) if isinstance(v, dict) else (v if isinstance(v, str) else int(v))
        for k, v in state.items()
    }


class PopulationStrategy(ABC):
    """Common interface and shared machinery of the diagonal-Gaussian population strategies.

    Subclasses hold a search distribution N(mean, diag(variance)) over ``dim`` parameters. They share the
    CEM-RL conventions: ``parents = pop_size // 2`` log-rank weights, antithetic (mirrored) sampling laid
    out as ``[eps_1..eps_h, -eps_1..-eps_h]`` when the requested population is even (so row i and row
    i + n/2 form a pair, and CEM-RL's "first n_grad individuals" are independent draws), and ranking by
    descending fitness with ties broken by position.
    """

    #: registry name, also stored in the state dict to refuse loading one strategy's state into another
    name: str

    def __init__(
        self,
        dim: int,
        init: np.ndarray | None,
        *,
        pop_size: int,
        parents: int | None,
        antithetic: bool,
        seed: int,
    ) -> None:
        if int(dim) != dim or dim < 1:
            raise ValueError(f"dim must be a positive integer, got {dim}")
        if int(pop_size) != pop_size or pop_size < 2:
            raise ValueError(f"pop_size must be an integer >= 2 (so parents >= 1), got {pop_size}")
        parents = pop_size // 2 if parents is None else parents
        if int(parents) != parents or not 1 <= parents <= pop_size:
            raise ValueError(f"parents must be an integer in [1, pop_size={pop_size}], got {parents}")
        self.dim = int(dim)
        self.pop_size = int(pop_size)
        self.parents = int(parents)
        self.antithetic = bool(antithetic)
        self.weights = log_rank_weights(self.parents)
        self.generation = 0  # number of completed tell() calls
        self._rng = np.random.default_rng(seed)
        if init is None:
            self._mean = np.zeros(self.dim)
        else:
            self._mean = np.array(init, dtype=np.float64, copy=True)
            if self._mean.shape != (self.dim,):
                raise ValueError(f"init must have shape ({self.dim},), got {self._mean.shape}")
            if not np.all(np.isfinite(self._mean)):
                raise ValueError("init must be finite")

    # ----------------------------------------------------------------- interface
    @property
    def mean(self) -> np.ndarray:
        """Copy of the distribution mean: the policy CEM-RL evaluates (spec 4.4, 'evaluate the mean')."""
        return self._mean.copy()

    @property
    @abstractmethod
    def variance(self) -> np.ndarray:
        """Per-parameter variance of the sampling distribution (a copy)."""

    @abstractmethod
    def ask(self, n: int | None = None) -> np.ndarray:
        """Sample ``n`` (default ``pop_size``) candidates, float64 array of shape [n, dim]."""

    @abstractmethod
    def tell(self, solutions: np.ndarray, fitness: np.ndarray) -> None:
        """Update the distribution from candidates [k, dim] (k >= parents) and their fitness [k]."""

    @abstractmethod
    def diagnostics(self) -> dict[str, float]:
        """Scalars worth logging each generation."""

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit: tensors, python numbers, strings, dicts, None."""
        return {
            "strategy": self.name,
            "dim": self.dim,
            "pop_size": self.pop_size,
            "parents": self.parents,
            "antithetic": self.antithetic,
            "generation": self.generation,
            "mean": _tensor(self._mean),
            "rng": _plain_rng_state(self._rng.bit_generator.state),
            **self._extra_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict`; the structural settings must match this object's."""
        if state.get("strategy") != self.name:
            raise ValueError(f"state dict is for strategy {state.get('strategy')!r}, not {self.name!r}")
        mismatched = [
            f"{k}: saved {state.get(k)!r}, here {getattr(self, k)!r}"
            for k in ("dim", *self._structural_keys())
            if state.get(k) != getattr(self, k)
        ]
        if mismatched:
            raise ValueError("state dict settings differ from this strategy's: " + "; ".join(mismatched))
        mean = _vector(state["mean"], self.dim, "mean")  # validate before changing anything
        self._load_extra_state(state)
        self._mean = mean
        self.generation = int(state["generation"])
        self._rng.bit_generator.state = _plain_rng_state(state["rng"])

    # ----------------------------------------------------------------- helpers for subclasses
    def _structural_keys(self) -> tuple[str, ...]:
        """Attributes that fix the algorithm (not its evolving state); they must match on load."""
        return ("pop_size", "parents", "antithetic")

    @abstractmethod
    def _extra_state(self) -> dict[str, Any]:
        """Subclass part of the state dict."""

    @abstractmethod
    def _load_extra_state(self, state: dict[str, Any]) -> None:
        """Restore the subclass part of the state dict."""

    def _standard_noise(self, n: int | None) -> np.ndarray:
        """Standard normal noise [n, dim], mirrored as in CEM-RL ES.py when antithetic and n is even."""
        n = self.pop_size if n is None else n
        if int(n) != n or n < 1:
            raise ValueError(f"ask(n) needs a positive integer n, got {n}")
        if self.antithetic and n % 2 == 0:
            half = self._rng.standard_normal((n // 2, self.dim))
            return np.concatenate([half, -half])
        return self._rng.standard_normal((n, self.dim))

    def _select(
        self, solutions: np.ndarray, fitness: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Validate a tell() call; return (solutions float64, fitness float64, indices best-first)."""
        x = np.asarray(solutions, dtype=np.float64)
        f = np.asarray(fitness, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"solutions must have shape [k, {self.dim}], got {x.shape}")
        if f.shape != (x.shape[0],):
            raise ValueError(f"fitness must have shape [{x.shape[0]}] to match solutions, got {f.shape}")
        if x.shape[0] < self.parents:
            raise ValueError(f"tell needs at least parents={self.parents} solutions, got {x.shape[0]}")
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(x))):
            raise ValueError("solutions and fitness must be finite")
        # Stable sort: equal returns keep their sampling order, which is what CEM-RL's np.argsort does for
        # populations of at most 16 (numpy sorts those by insertion).
        order = np.argsort(-f, kind="stable")
        return x, f, order


class SepCEM(PopulationStrategy):
    """Separable cross-entropy method of CEM-RL (apourchot/CEM-RL ES.py ``sepCEM``).

    Search distribution N(mean, diag(variance)), variance initialised to ``sigma_init`` (a variance, not a
    standard deviation). Per tell, with the ``parents`` best candidates x_(1..mu) and the mean m_old used
    to sample them:

    * damp <- damp_tau * damp + (1 - damp_tau) * damp_limit  (decayed *before* it is used, as in ES.py);
    * m' = sum_i w_i x_(i);
    * var' = (1 / mu) * sum_i w_i (x_(i) - m_old)^2 + damp.

    The 1/mu factor is in the code but not in the paper's equation (spec 4.3); it is kept for fidelity.
    With ``elitism`` the best candidate of the last tell replaces the last row of each ask.
    """

    name = "sepcem"

    def __init__(
        self,
        dim: int,
        init: np.ndarray | None = None,
        *,
        pop_size: int = 10,
        sigma_init: float = 1e-3,
        damp: float = 1e-3,
        damp_limit: float = 1e-5,
        damp_tau: float = 0.95,
        parents: int | None = None,
        elitism: bool = False,
        antithetic: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__(dim, init, pop_size=pop_size, parents=parents, antithetic=antithetic, seed=seed)
        if not sigma_init > 0:
            raise ValueError(f"sigma_init (initial variance) must be > 0, got {sigma_init}")
        if not (damp >= 0 and damp_limit >= 0):
            raise ValueError(f"damp and damp_limit must be >= 0, got {damp} and {damp_limit}")
        if not 0 <= damp_tau <= 1:
            raise ValueError(f"damp_tau must be in [0, 1], got {damp_tau}")
        self.damp = float(damp)
        self.damp_limit = float(damp_limit)
        self.damp_tau = float(damp_tau)
        self.elitism = bool(elitism)
        self._variance = np.full(self.dim, float(sigma_init))
        # No elite before the first tell. (ES.py starts from a uniform random vector near 0 instead.)
        self.elite: np.ndarray | None = None
        self.elite_score: float | None = None

    @property
    def variance(self) -> np.ndarray:
        return self._variance.copy()

    def ask(self, n: int | None = None) -> np.ndarray:
        """Sample candidates mean + eps * sqrt(variance); with elitism the last row is the elite."""
        x = self._mean + self._standard_noise(n) * np.sqrt(self._variance)
        if self.elitism and self.elite is not None:
            x[-1] = self.elite
        return x

    def tell(self, solutions: np.ndarray, fitness: np.ndarray) -> None:
        """CEM update of ES.py ``sepCEM.tell`` (see the class docstring for the formulas)."""
        x, f, order = self._select(solutions, fitness)
        parents = x[order[: self.parents]]
        self.damp = self.damp_tau * self.damp + (1.0 - self.damp_tau) * self.damp_limit
        deviation = parents - self._mean  # from the OLD mean, as in ES.py and the CEM-RL paper
        self._mean = self.weights @ parents
        self._variance = (self.weights @ (deviation * deviation)) / self.parents + self.damp
        if self.elitism:
            self.elite = x[order[0]].copy()
            self.elite_score = float(f[order[0]])
        self.generation += 1

    def diagnostics(self) -> dict[str, float]:
        return {
            "variance_mean": float(self._variance.mean()),
            "variance_max": float(self._variance.max()),
            "damp": self.damp,
        }

    def _structural_keys(self) -> tuple[str, ...]:
        return (*super()._structural_keys(), "damp_limit", "damp_tau", "elitism")

    def _extra_state(self) -> dict[str, Any]:
        return {
            "variance": _tensor(self._variance),
            "damp": self.damp,
            "damp_limit": self.damp_limit,
            "damp_tau": self.damp_tau,
            "elitism": self.elitism,
            "elite": None if self.elite is None else _tensor(self.elite),
            "elite_score": self.elite_score,
        }

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        variance = _vector(state["variance"], self.dim, "variance")
        elite = None if state["elite"] is None else _vector(state["elite"], self.dim, "elite")
        self._variance, self.elite = variance, elite
        self.damp = float(state["damp"])
        self.elite_score = None if state["elite_score"] is None else float(state["elite_score"])


class SepCMAES(PopulationStrategy):
    """Separable CMA-ES (Ros & Hansen 2008) with the constants of CEM-RL's ES.py ``sepCMAES``.

    Samples x = m + sigma * sqrt(C) .* eps with diagonal C. With n = dim, mu = parents, log-rank weights w
    and mu_eff = 1 / sum(w^2):

    * c_s = (mu_eff + 2) / (n + mu_eff + 3),  d_s = 1 + 2 max(0, sqrt((mu_eff - 1) / (n + 1)) - 1) + c_s;
    * c_c = 4 / (n + 4);
    * c_cov = (n + 2) / 3 * [ (1/mu_eff) 2 / (n + sqrt 2)^2
      + (1 - 1/mu_eff) min(1, (2 mu_eff - 1) / ((n + 2)^2 + mu_eff)) ], capped at 1;
    * chi_n = sqrt(n) (1 - 1/(4n) + 1/(21 n^2)), the expected norm of N(0, I).

    Per tell, with the mu best candidates x_(i), y_i = (x_(i) - m_old) / sigma and z_i = y_i / sqrt(C):
    m' = sum w_i x_(i); p_s <- (1 - c_s) p_s + sqrt(c_s (2 - c_s) mu_eff) z_w;
    h = [ ||p_s|| / sqrt(1 - (1 - c_s)^(2 (g + 1))) <= (1.4 + 2 / (n + 1)) chi_n ];
    p_c <- (1 - c_c) p_c + h sqrt(c_c (2 - c_c) mu_eff) sqrt(C) z_w;
    C <- (1 - c_cov) C + (c_cov / mu_eff) p_c^2 + c_cov (1 - 1/mu_eff) sum w_i y_i^2  (old C inside);
    sigma <- sigma exp((c_s / d_s) (||p_s|| / chi_n - 1)).

    Initial state (spec 4.2 recommendation): C = sigma_init * 1 (default 1e-3, CEM-RL's initial variance),
    sigma = step_size_init = 1, so the first population has the same per-parameter variance as CEM-RL's.
    Only the product sigma^2 C matters: the updates are invariant to moving a scale between the two.
    """

    name = "sepcmaes"

    def __init__(
        self,
        dim: int,
        init: np.ndarray | None = None,
        *,
        pop_size: int = 10,
        sigma_init: float = 1e-3,
        step_size_init: float = 1.0,
        parents: int | None = None,
        antithetic: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__(dim, init, pop_size=pop_size, parents=parents, antithetic=antithetic, seed=seed)
        if not sigma_init > 0:
            raise ValueError(f"sigma_init (initial variance) must be > 0, got {sigma_init}")
        if not step_size_init > 0:
            raise ValueError(f"step_size_init must be > 0, got {step_size_init}")
        n = float(self.dim)
        self.mu_eff = float(1.0 / np.sum(self.weights**2))
        mu_eff = self.mu_eff
        self.c_s = (mu_eff + 2.0) / (n + mu_eff + 3.0)
        # ES.py misplaces a parenthesis here (sqrt(x - 1) instead of sqrt(x) - 1); both give 0 inside the
        # max whenever (mu_eff - 1) / (n + 1) < 1, which holds for every pop_size this platform uses.
        self.d_s = 1.0 + 2.0 * max(0.0, math.sqrt((mu_eff - 1.0) / (n + 1.0)) - 1.0) + self.c_s
        self.c_c = 4.0 / (n + 4.0)
        c_cov = (1.0 / mu_eff) * 2.0 / (n + math.sqrt(2.0)) ** 2 + (1.0 - 1.0 / mu_eff) * min(
            1.0, (2.0 * mu_eff - 1.0) / ((n + 2.0) ** 2 + mu_eff)
        )
        # Ros & Hansen's (n + 2) / 3 boost. Capped at 1 so that (1 - c_cov) C stays >= 0: the cap binds only
        # when mu_eff is large for n (e.g. pop >= 100 at n = 10); with pop 10, c_cov <= 0.43 for every n.
        self.c_cov = min(1.0, c_cov * (n + 2.0) / 3.0)
        self.chi_n = math.sqrt(n) * (1.0 - 1.0 / (4.0 * n) + 1.0 / (21.0 * n * n))
        self.step_size = float(step_size_init)
        self._cov = np.full(self.dim, float(sigma_init))
        self._p_s = np.zeros(self.dim)
        self._p_c = np.zeros(self.dim)

    @property
    def variance(self) -> np.ndarray:
        """sigma^2 * C, the per-parameter sampling variance."""
        return self.step_size**2 * self._cov

    @property
    def cov_diag(self) -> np.ndarray:
        """Copy of the diagonal C (without the step size)."""
        return self._cov.copy()

    def ask(self, n: int | None = None) -> np.ndarray:
        """Sample candidates m + sigma * sqrt(C) * eps."""
        return self._mean + self._standard_noise(n) * (self.step_size * np.sqrt(self._cov))

    def tell(self, solutions: np.ndarray, fitness: np.ndarray) -> None:
        """sep-CMA-ES update of ES.py ``sepCMAES.tell`` (see the class docstring for the formulas)."""
        x, _, order = self._select(solutions, fitness)
        parents = x[order[: self.parents]]
        sqrt_cov = np.sqrt(self._cov)
        y = (parents - self._mean) / self.step_size
        z_w = self.weights @ (y / sqrt_cov)
        self._mean = self.weights @ parents

        self._p_s = (1.0 - self.c_s) * self._p_s + math.sqrt(self.c_s * (2.0 - self.c_s) * self.mu_eff) * z_w
        norm_p_s = float(np.linalg.norm(self._p_s))
        # h stalls the rank-one path while p_s is long (e.g. right after a jump of the mean), so that C
        # does not grow too fast along it; the denominator corrects p_s's start from 0.
        bias = math.sqrt(1.0 - (1.0 - self.c_s) ** (2 * (self.generation + 1)))
        h = float(norm_p_s / bias <= (1.4 + 2.0 / (self.dim + 1.0)) * self.chi_n)
        self._p_c = (1.0 - self.c_c) * self._p_c + (
            h * math.sqrt(self.c_c * (2.0 - self.c_c) * self.mu_eff)
        ) * sqrt_cov * z_w
        # C * z_i^2 = y_i^2, so the rank-mu term is computed from y directly.
        self._cov = (
            (1.0 - self.c_cov) * self._cov
            + (self.c_cov / self.mu_eff) * self._p_c * self._p_c
            + self.c_cov * (1.0 - 1.0 / self.mu_eff) * (self.weights @ (y * y))
        )
        # Cumulative step-size adaptation: sigma grows when p_s is longer than a random walk's.
        self.step_size *= math.exp((self.c_s / self.d_s) * (norm_p_s / self.chi_n - 1.0))
        self.generation += 1

    def diagnostics(self) -> dict[str, float]:
        return {
            "step_size": self.step_size,
            "cov_mean": float(self._cov.mean()),
            "variance_mean": float(self.variance.mean()),
            "p_s_norm": float(np.linalg.norm(self._p_s)),
            "p_s_norm_over_chi_n": float(np.linalg.norm(self._p_s)) / self.chi_n,
        }

    def _extra_state(self) -> dict[str, Any]:
        return {
            "cov": _tensor(self._cov),
            "p_s": _tensor(self._p_s),
            "p_c": _tensor(self._p_c),
            "step_size": self.step_size,
        }

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        cov, p_s, p_c = (_vector(state[k], self.dim, k) for k in ("cov", "p_s", "p_c"))
        self._cov, self._p_s, self._p_c = cov, p_s, p_c
        self.step_size = float(state["step_size"])


STRATEGIES: dict[str, type[PopulationStrategy]] = {SepCEM.name: SepCEM, SepCMAES.name: SepCMAES}


def make_strategy(name: str, dim: int, init: np.ndarray | None, **cfg: Any) -> PopulationStrategy:
    """Build a strategy by registry name ("sepcem" for CEPG, "sepcmaes" for CMAES); cfg goes to its class."""
    try:
        cls = STRATEGIES[name]
    except KeyError:
        raise ValueError(f"unknown population strategy {name!r}; choices: {sorted(STRATEGIES)}") from None
    return cls(dim, init, **cfg)
