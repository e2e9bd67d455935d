"""Exploration noise of the options' actions: Gaussian (paper section 4.1) or the original code's OU process."""

from __future__ import annotations

import torch

__all__ = ["GaussianNoise", "OUNoise"]


class GaussianNoise:
    """Per-option additive Gaussian exploration noise ``a = pi_o(s) + N(0, sigma_t)`` (paper section 4.1).

    The global option's ``sigma_t`` anneals linearly from ``sigma_init`` to ``sigma_end`` over ``annealing_steps`` of
    its own steps. A learned option starts at the global option's sigma of the moment it joins
    (:meth:`start_option`, as the original code started each option's epsilon at the global agent's) and anneals at
    twice the global rate towards ``sigma_end`` (the original decays the global epsilon by 1e-5 per step and the
    options' by 2e-5).

    Examples:
        >>> noise = GaussianNoise(1.0, 0.1, annealing_steps=100)
        >>> noise.step(0, 50)
        >>> noise.start_option(1)  # joins at the global option's current sigma
        >>> round(noise.sigma(0), 3), round(noise.sigma(1), 3)
        (0.55, 0.55)
        >>> noise.step(1, 10)
        >>> round(noise.sigma(1), 3)  # twice the global rate: 0.018 per step
        0.37
    """

    def __init__(self, sigma_init: float = 1.0, sigma_end: float = 0.1, annealing_steps: int = 100_000) -> None:
        if sigma_init < 0 or sigma_end < 0:
            raise ValueError(f"GaussianNoise: sigmas must be >= 0, got {sigma_init}, {sigma_end}")
        if annealing_steps < 1:
            raise ValueError(f"GaussianNoise: annealing_steps must be >= 1, got {annealing_steps}")
        self.sigma_init, self.sigma_end = float(sigma_init), float(sigma_end)
        self.annealing_steps = int(annealing_steps)
        self._steps = [0]  # per option (Python ints: read at every step)
        self._start = [self.sigma_init]  # each option's sigma at its first step

    @property
    def steps(self) -> torch.Tensor:
        """Steps taken by each option so far, ``[n_options]`` int64 (a new tensor: assign ``steps`` to change
        them)."""
        return torch.tensor(self._steps, dtype=torch.long)

    @steps.setter
    def steps(self, value: torch.Tensor) -> None:
        self._steps = [int(v) for v in torch.as_tensor(value).reshape(-1).tolist()]
        self._grow(len(self._steps))

    def _grow(self, n: int) -> None:
        if len(self._steps) < n:
            self._steps.extend([0] * (n - len(self._steps)))
        if len(self._start) < n:
            self._start.extend([self.sigma_init] * (n - len(self._start)))

    def start_option(self, option: int, sigma: float | None = None) -> None:
        """Make ``option`` start from ``sigma`` (default: the global option's current sigma), with no steps taken."""
        self._grow(option + 1)
        self._start[option] = self.sigma(0) if sigma is None else float(sigma)
        self._steps[option] = 0

    def sigma(self, option: int) -> float:
        """``option``'s current sigma."""
        self._grow(option + 1)
        return self._sigma_at(option, self._steps[option])

    def _sigma_at(self, option: int, steps: int) -> float:
        horizon = self.annealing_steps if option == 0 else max(1, self.annealing_steps // 2)
        start, end = self._start[option], self.sigma_end
        value = start + (end - self.sigma_init) * (steps / horizon)  # the global option's rate, from its start
        return max(value, end) if start >= end else min(value, end)

    def step(self, option: int, n: int = 1) -> None:
        """Count ``n`` steps of ``option``."""
        self._grow(option + 1)
        self._steps[option] += int(n)

    def perturb(self, option: int, a: torch.Tensor) -> torch.Tensor:
        """``a + sigma_option * N(0, 1)`` for actions ``a`` ``[n, action_dim]`` (unclamped; one ``torch.randn_like``
        draw when sigma > 0, ``a`` itself otherwise); the option's schedule advances by ``n`` steps."""
        sigma = self.sigma(option)
        self.step(option, a.shape[0])
        return torch.randn_like(a).mul_(sigma).add_(a) if sigma > 0 else a

    def state_dict(self) -> dict:
        return {"steps": self.steps, "start": torch.tensor(self._start, dtype=torch.float64)}

    def load_state_dict(self, state: dict) -> None:
        self.steps = state["steps"]
        start = state.get("start")  # absent in checkpoints written before options inherited the global sigma
        self._start = ([self.sigma_init] * len(self._steps) if start is None
                       else [float(v) for v in torch.as_tensor(start).reshape(-1).tolist()])
        self._grow(len(self._steps))


class OUNoise(GaussianNoise):
    """The original code's exploration: ``a = pi_o(s) + eps_t * x_t`` with ``x_t`` an Ornstein-Uhlenbeck process per
    option, ``x <- x + theta (0 - x) dt + ou_sigma sqrt(dt) N(0, 1)`` (sigma 0.2, theta 0.15, dt 0.01, never
    reset), and ``eps_t`` the :class:`GaussianNoise` schedule (the original: 1.0 decaying linearly to 0 by 1e-5 per
    step for the global agent, 2e-5 for options, a new option starting at the global agent's epsilon).

    Examples:
        >>> import torch
        >>> noise = OUNoise(1.0, 0.0, annealing_steps=100_000)
        >>> _ = torch.manual_seed(0)
        >>> a = noise.perturb(0, torch.zeros(1, 2))
        >>> a.shape, bool((a.abs() < 0.1).all())  # a process starting at 0 moves by about ou_sigma sqrt(dt)
        (torch.Size([1, 2]), True)
    """

    def __init__(self, sigma_init: float = 1.0, sigma_end: float = 0.0, annealing_steps: int = 100_000,
                 ou_sigma: float = 0.2, ou_theta: float = 0.15, ou_dt: float = 0.01) -> None:
        super().__init__(sigma_init, sigma_end, annealing_steps)
        if ou_sigma < 0 or ou_theta < 0 or ou_dt <= 0:
            raise ValueError(f"OUNoise: ou_sigma, ou_theta must be >= 0 and ou_dt > 0, got {ou_sigma}, {ou_theta}, "
                             f"{ou_dt}")
        self.ou_sigma, self.ou_theta, self.ou_dt = float(ou_sigma), float(ou_theta), float(ou_dt)
        self._x: dict[int, torch.Tensor] = {}  # each option's process, [n, action_dim]

    def perturb(self, option: int, a: torch.Tensor) -> torch.Tensor:
        """``a + eps_option * x_option`` for actions ``a`` ``[n, action_dim]`` (unclamped); advances the process one
        step and the option's schedule by ``n`` steps."""
        eps = self.sigma(option)
        self.step(option, a.shape[0])
        x = self._x.get(option)
        if x is None or x.shape != a.shape:
            x = torch.zeros(a.shape, dtype=torch.float64)
        x = x - self.ou_theta * x * self.ou_dt + self.ou_sigma * self.ou_dt**0.5 * torch.randn(a.shape,
                                                                                            dtype=torch.float64)
        self._x[option] = x
        return a + (eps * x).to(a)

    def state_dict(self) -> dict:
        state = super().state_dict()
        state["ou_options"] = torch.tensor(sorted(self._x), dtype=torch.long)
        state["ou_state"] = [self._x[k] for k in sorted(self._x)]
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        keys = state.get("ou_options", torch.zeros(0, dtype=torch.long)).tolist()
        self._x = {int(k): torch.as_tensor(x, dtype=torch.float64) for k, x in zip(keys, state.get("ou_state", []))}
