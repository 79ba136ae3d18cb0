"""``trust critic``: judge the intuition per sample, where it acts, not per evidence row.

The per-row estimator of :mod:`shire_dsl.guide.trust` fits one gap D_e per row: the
advantage of following the intuition there. A row can be right in some of its states and
wrong in others; then D_e is near zero and the whole row is half trusted. ``critic`` adds a
learned per-state correction h(s), so that the gap at sample i is D_e + h(s_i).

The rule, once per rollout (``CriticTrust.step``):

1. The per-row estimator is updated exactly as for ``trust advantage`` (D_e, se_e, w_e).
2. Each sample gets a verdict from the heads as they were *before* this rollout (so a
   sample is never judged by a head that has fitted its own noise):

       z_i = rate * (D_e + m_i) / sqrt(se_e^2 + s_i^2),
       t_i = prior + w_e * g(z_i) * (Phi(z_i) - prior),

   m_i and s_i^2 the mean and variance of h(s_i) over an ensemble of K = 4 heads, and
   g the significance gate of ``trust gated`` (0 below one standard error, 1 from two
   on, linear between), never below the gate the sample's row has reached (it latches).
   Where the heads agree on nothing (s_i large) a sample keeps the prior or, once its
   row's gate is open, goes towards one half. Where they have learnt nothing (h = 0: at
   the start every head's last layer is zero) it is exactly ``trust gated``'s per-row
   verdict. So the per-row verdict is the per-sample one's prior: as decisive where the
   row's evidence is decisive, and a wrong row loses its pull as soon as its row's
   evidence is significant, heads or not.
3. Then the heads learn from the rollout: with x_i = f_i - pi_i (following minus the
   policy's probability of following, as in the per-row estimator) and the residual
   r_i = A_i - x_i D_e of the normalised advantage, each head k minimises

       mean_i b_ki (r_i - x_i h_k(s_i))^2 + RIDGE * mean_i h_k(s_i)^2

   for EPOCHS epochs of Adam (lr LR, minibatches of BATCH), b_ki ~ Poisson(1) bootstrap
   weights drawn per rollout; so h_k(s) estimates D(s) - D_e, the state's departure from
   its row, shrunk towards zero. Inputs are the raw observations standardised by running
   statistics. Samples in rows without an opinion do not train the heads.

trust.csv gets, per row, the mean of t_i over this rollout's samples in the row (a row with
no samples this rollout keeps its last value). Everything random (initialisation,
shuffling, bootstrap weights) comes from one generator seeded by ``seed``; its state, the
heads, the optimiser and the running statistics are all in ``state_dict`` so a resumed run
continues exactly.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.special import ndtr

from shire_dsl.guide.arrays import as_numpy
from shire_dsl.guide.policy_output import PolicyOutput
from shire_dsl.guide.trust import IntuitionTrust, TrustSettings, gate

HEADS = 4  # ensemble size: its spread is the per-sample uncertainty
HIDDEN = 32
EPOCHS = 4
BATCH = 256
LR = 1e-3
RIDGE = 0.1


class HeadEnsemble(torch.nn.Module):
    """K independent tanh MLPs [d -> HIDDEN -> HIDDEN -> 1], evaluated as one batched net."""

    def __init__(self, d: int, generator: torch.Generator, k: int = HEADS, hidden: int = HIDDEN):
        super().__init__()

        def init(*shape: int, fan_in: int) -> torch.nn.Parameter:
            w = (torch.rand(*shape, generator=generator, dtype=torch.float64) * 2 - 1)
            return torch.nn.Parameter(w / fan_in ** 0.5)

        self.w1, self.b1 = init(k, d, hidden, fan_in=d), init(k, 1, hidden, fan_in=d)
        self.w2, self.b2 = init(k, hidden, hidden, fan_in=hidden), init(k, 1, hidden, fan_in=hidden)
        # the last layer starts at zero: an untrained head says "as the row" (h = 0)
        self.w3 = torch.nn.Parameter(torch.zeros(k, hidden, 1, dtype=torch.float64))
        self.b3 = torch.nn.Parameter(torch.zeros(k, 1, 1, dtype=torch.float64))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """z [N, d] -> h [K, N]."""
        h = torch.tanh(torch.matmul(z.unsqueeze(0), self.w1) + self.b1)
        h = torch.tanh(torch.bmm(h, self.w2) + self.b2)
        return (torch.bmm(h, self.w3) + self.b3).squeeze(-1)


class CriticTrust(IntuitionTrust):
    """Per-sample trust (see the module docstring), behind IntuitionTrust's interface."""

    def __init__(self, intuition: Any, settings: TrustSettings, seed: int = 0):
        super().__init__(intuition, settings)
        self.seed = seed
        self._gen = torch.Generator().manual_seed(seed)
        self.heads: HeadEnsemble | None = None  # built at the first rollout (needs obs width)
        self.optim: torch.optim.Adam | None = None
        self._obs_n = 0.0
        self._obs_mean: np.ndarray | None = None
        self._obs_m2: np.ndarray | None = None
        self._rows = self.row_trust.values().numpy().copy()  # per-row summary of the last verdicts
        self.last_weights: np.ndarray | None = None

    # ------------------------------------------------------------ what it says
    def values(self) -> torch.Tensor:
        """Per row, the mean per-sample trust of the last rollout's samples there [E]."""
        return torch.from_numpy(self._rows)

    def mean(self) -> float:
        op = self.row_trust.opinion > 0
        return float(self._rows[op].mean()) if op.any() else float("nan")

    # ------------------------------------------------------------ the step
    def _standardise(self, obs: np.ndarray) -> torch.Tensor:
        """Update the running statistics with ``obs`` [N, d]; the standardised inputs."""
        if self._obs_mean is None:
            self._obs_mean = np.zeros(obs.shape[1])
            self._obs_m2 = np.zeros(obs.shape[1])
        n_b, mean_b = obs.shape[0], obs.mean(0)
        m2_b = np.square(obs - mean_b).sum(0)
        n = self._obs_n + n_b
        delta = mean_b - self._obs_mean
        self._obs_mean = self._obs_mean + delta * n_b / n
        self._obs_m2 = self._obs_m2 + m2_b + np.square(delta) * self._obs_n * n_b / n
        self._obs_n = n
        sd = np.sqrt(self._obs_m2 / max(n - 1.0, 1.0)) + 1e-8
        return torch.from_numpy((obs - self._obs_mean) / sd)

    def _per_sample(self, evidence: torch.Tensor) -> tuple[np.ndarray, ...]:
        """Each sample's row quantities (membership-weighted for soft evidence)."""
        gap, se, has, w = self.row_trust.row_stats()
        op, opened = self.row_trust.opinion, self.row_trust.opened
        if evidence.is_floating_point():
            m = as_numpy(evidence, np.float64)
            return (m @ gap, np.sqrt(m @ np.square(se * has)), m @ (w * has), m @ op,
                    m @ opened)
        e = as_numpy(evidence).reshape(-1).astype(np.int64, copy=False)
        return gap[e], se[e] * has[e], w[e] * has[e], op[e], opened[e]

    def _train(self, z: torch.Tensor, x: np.ndarray, r: np.ndarray, keep: np.ndarray) -> None:
        idx = torch.from_numpy(np.flatnonzero(keep))
        if idx.numel() < 2:
            return
        z, x_t, r_t = z[idx], torch.from_numpy(x[idx.numpy()]), torch.from_numpy(r[idx.numpy()])
        n = idx.numel()
        boot = torch.poisson(torch.ones(HEADS, n, dtype=torch.float64), generator=self._gen)
        for _ in range(EPOCHS):
            perm = torch.randperm(n, generator=self._gen)
            for start in range(0, n, BATCH):
                mb = perm[start:start + BATCH]
                h = self.heads(z[mb])  # [K, B]
                fit = boot[:, mb] * torch.square(r_t[mb] - x_t[mb] * h)
                loss = fit.mean(1).sum() + RIDGE * torch.square(h).mean(1).sum()
                self.optim.zero_grad()
                loss.backward()
                self.optim.step()

    def step(self, rows: torch.Tensor, raw_obs: Any, actions: torch.Tensor,
             advantages: torch.Tensor, output: PolicyOutput) -> torch.Tensor:
        with torch.no_grad():
            evidence = self.intuition.encode(raw_obs, torch.float64)
            self.row_trust.update(evidence, actions, advantages, output)
        if self.row_trust.last_contrast is None:  # too few samples to learn from
            weight = self.row_trust.sample_weights(evidence, rows.dtype)
            return self.intuition.scale_rows(rows, weight.to(rows.device))
        x, adv = self.row_trust.last_contrast
        obs = as_numpy(torch.as_tensor(raw_obs), np.float64).reshape(x.shape[0], -1)
        z = self._standardise(obs)
        if self.heads is None:
            self.heads = HeadEnsemble(z.shape[1], self._gen)
            self.optim = torch.optim.Adam(self.heads.parameters(), lr=LR)
        gap, se, w, op, opened = self._per_sample(evidence)
        with torch.no_grad():
            h = self.heads(z).numpy()  # [K, N]: the heads before this rollout
        m, s2 = h.mean(0), h.var(0, ddof=1)
        s = self.settings
        zs = s.rate * (gap + m) / np.maximum(np.sqrt(np.square(se) + s2), 1e-12)
        # as ``gated``: leave the prior only as far as zs is significant, or the row's
        # evidence ever was (the row's gate latches open)
        w = w * np.maximum(gate(zs), opened)
        t = np.clip((1.0 - w) * s.prior + w * ndtr(zs), 0.0, 1.0)
        t = np.where(op > 0, t, s.prior)
        self._summarise(evidence, t)
        self.last_weights = t  # this rollout's per-sample verdicts (tests, diagnostics)
        with torch.enable_grad():
            self._train(z, x, adv - x * gap, op > 0)
        weight = torch.from_numpy(t).to(device=rows.device, dtype=rows.dtype)
        return self.intuition.scale_rows(rows, weight)

    def _summarise(self, evidence: torch.Tensor, t: np.ndarray) -> None:
        E = self._rows.shape[0]
        if evidence.is_floating_point():
            m = as_numpy(evidence, np.float64)
            mass, total = m.sum(0), t @ m
        else:
            e = as_numpy(evidence).reshape(-1).astype(np.int64, copy=False)
            mass, total = np.bincount(e, minlength=E), np.bincount(e, t, E)
        self._rows = np.where(mass > 0, total / np.maximum(mass, 1e-300), self._rows)

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The per-row state plus ``critic``: tensors and plain values only (it loads with
        ``torch.load(weights_only=True)``, as SB3 loads a saved policy)."""
        state = self.row_trust.state_dict()
        t = torch.from_numpy
        state["critic"] = {
            "seed": self.seed, "generator": self._gen.get_state(), "rows": t(self._rows.copy()),
            "obs": None if self._obs_mean is None else
            [self._obs_n, t(self._obs_mean.copy()), t(self._obs_m2.copy())],
            "heads": None if self.heads is None else
            {k: v.detach().clone() for k, v in self.heads.state_dict().items()},
            "optim": None if self.optim is None else self.optim.state_dict()}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.row_trust.load_state_dict(state)
        c = state.get("critic")
        if c is None:  # an advantage/gated state: the heads start afresh from it
            self._rows = self.row_trust.values().numpy().copy()
            return
        self._gen.set_state(c["generator"])
        self._rows = as_numpy(torch.as_tensor(c["rows"]), np.float64).copy()
        if c["obs"] is not None:
            self._obs_n = float(c["obs"][0])
            self._obs_mean = as_numpy(torch.as_tensor(c["obs"][1]), np.float64).copy()
            self._obs_m2 = as_numpy(torch.as_tensor(c["obs"][2]), np.float64).copy()
        if c["heads"] is not None:
            d = c["heads"]["w1"].shape[1]
            self.heads = HeadEnsemble(d, torch.Generator().manual_seed(0))
            self.heads.load_state_dict(c["heads"])
            self.optim = torch.optim.Adam(self.heads.parameters(), lr=LR)
            self.optim.load_state_dict(c["optim"])
