"""Auxiliary reward model (LLIT Eq. 3): R_a(s) from one token per observation dimension.

token_i = [W_text · emb(D_t^i) ; MLP(s_i)]   (d/2 each; emb is the 384-dim sentence embedding)
R_a(s)  = head(masked mean over i of Transformer(tokens))
No positional embedding: a dimension is known by its text, so one model serves tasks whose
dimensions mean different things. Target (our choice; the paper does not say): the task's
return-to-go divided by its card's reward scale, i.e. a Monte-Carlo value of the expert's
behaviour, comparable across tasks. It is used as a shaping potential Φ = R_a when returns-to-go
are computed: r' = r + λ (Φ(s') − Φ(s)), so RTG'_t = RTG_t + λ (Φ(s_last) − Φ(s_t)).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
from scipy import stats


class AuxiliaryRewardModel(nn.Module):
    def __init__(self, text_dim: int = 384, d: int = 64, n_layer: int = 2, n_head: int = 4):
        super().__init__()
        self.text_proj = nn.Linear(text_dim, d // 2)
        self.value_embed = nn.Sequential(nn.Linear(1, d // 2), nn.GELU(), nn.Linear(d // 2, d // 2))
        layer = nn.TransformerEncoderLayer(d, n_head, 2 * d, dropout=0.0, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, n_layer, enable_nested_tensor=False)
        self.head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, 1))

    def forward(self, states: torch.Tensor, text: torch.Tensor, dim_mask: torch.Tensor) -> torch.Tensor:
        """states (B, S) normalised; text (B, S, 384) or (S, 384) if shared, embeddings of D_t^i;
        dim_mask (B, S) or (S,), 1 for real dims -> (B,)."""
        B = states.shape[0]
        t = self.text_proj(text)  # projected once when the batch shares one task's text
        if t.dim() == 2:
            t, dim_mask = t.expand(B, -1, -1), dim_mask.expand(B, -1)
        tok = torch.cat([t, self.value_embed(states[..., None])], dim=-1)  # (B, S, d)
        h = self.encoder(tok, src_key_padding_mask=dim_mask == 0)
        m = dim_mask[..., None]
        return self.head((h * m).sum(1) / m.sum(1).clamp(min=1)).squeeze(-1)


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Rank correlation (average ranks for ties; `scipy.stats.spearmanr`); NaN when a side is constant."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(stats.spearmanr(a, b).statistic)


class PotentialShaping:
    """Evaluation's shaping λ (Φ_k(s_t+1) − Φ_k(s_t)) with Φ computed once per state.

    A rollout asks, at every step, for the shaping of its live rows from s_t to s_t+1. The Φ_k(s_t)
    it needs is the Φ_k(s_t+1) it computed one step earlier, so each call keeps the Φ of the states
    it reached. The next call reuses them only where it asks for the very same rows, each at the
    state and task kept: then they are the numbers a fresh Φ(s_t) call would give bit for bit (the
    same inputs in the same batch). Otherwise (a new round, an episode ended, an inferred task
    changed) Φ(s_t) is computed for the whole batch, as before. The ARM then runs once per step
    instead of twice on all but a few steps of a round, and every result is the two-call one."""

    def __init__(self, phi, lam: float):
        self.phi, self.lam = phi, lam  # phi(states (n, S), k (n,)) -> (n,)
        self.rows: list[int] = []
        self.states = self.k = self.values = None

    def __call__(self, s_t: torch.Tensor, s_t1: torch.Tensor, k: torch.Tensor, rows: list[int]) -> torch.Tensor:
        k = torch.as_tensor(k).reshape(-1).expand(len(rows))  # one index for every row, or one each
        same = list(rows) == self.rows and torch.equal(self.k, k) and torch.equal(self.states, s_t)
        before = self.values if same else self.phi(s_t, k)
        after = self.phi(s_t1, k)
        self.rows, self.states, self.k, self.values = list(rows), s_t1.clone(), k.clone(), after
        return self.lam * (after - before)
