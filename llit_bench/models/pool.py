"""Modulation pool (L2M, Schmied et al. 2023; LLIT Eq. 4-6), as ml-jku/L2M's `L2MIA3` does it.

M keys, initialised U(-1, 1), each owning per-block (IA)^3 vectors l_k, l_v (d) and l_ff (4d),
initialised to ones (identity). For every sample:
  query  q = masked mean of the state-token embeddings of its window          (Eq. 4)
             (LLIT: [q / |q| ; α e_tn / |e_tn|], with e_tn the task-content embedding)
  score  = cos(q, k_j)                                     at evaluation
         = (cos(q, k_j) + 1) / 2 · inv_count_j             in training, from the second task on (Eq. 5)
  select j* = argmax score (top-1 per sample; a batch may mix keys)
  loss  += -pull · cos(q, k_j*)                            keys learn only through this term (Eq. 6)
The modulation vectors learn only through the action loss (selection is not differentiable).
`counts` is the running mean of the normalised histogram of selections, updated on every training
forward and never reset; at a task switch inv_count = (1 / (counts + 1e-6)) normalised to sum 1.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .dt import Modulation


def pick(table: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows `idx` (B,) of a parameter table (M, ...) -> (B, ...), as `table[idx]` but with a backward
    that is the same on every run. `table[idx]`'s gradient is an accumulating index_put, which on the
    CPU adds rows that share a key with atomic adds from several threads once the gradient has 32k
    elements: the sum's order, hence its last bits, then depends on thread timing (two runs of one
    seed differed beside a CPU-bound process). `index_select`'s gradient, an index_add, adds them in
    row order: what `torch.use_deterministic_algorithms` makes of the first."""
    return torch.index_select(table, 0, idx)


class KeyPool(nn.Module):
    """Keys, their selection counts and the selection rule; subclasses add what each key owns."""

    def __init__(self, size: int, key_dim: int):
        super().__init__()
        self.size = size
        self.keys = nn.Parameter(torch.empty(size, key_dim).uniform_(-1.0, 1.0))  # (M, q)
        self.register_buffer("counts", torch.zeros(size))  # running mean of the normalised bincount
        self.register_buffer("n_updates", torch.zeros((), dtype=torch.long))
        self.register_buffer("inv_counts", torch.full((size,), 1.0 / size))
        self.register_buffer("penalize", torch.zeros((), dtype=torch.bool))

    def begin_task(self, task: int) -> None:
        """L2M's `set_task_id`: the inverse-count penalty, fixed for the task, only for task > 0."""
        inv = 1.0 / (self.counts + 1e-6)
        self.inv_counts.copy_(inv / inv.sum())
        self.penalize.fill_(task > 0)

    def select(self, query: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Selected key per sample (B,) and its cosine with the query (B,), differentiable in the keys."""
        cos = F.normalize(query.float(), dim=-1) @ F.normalize(self.keys, dim=-1).T  # (B, M), fp32
        score = cos.detach()
        if self.training and bool(self.penalize):
            score = (score + 1) / 2 * self.inv_counts
        idx = score.argmax(dim=-1)  # (B,)
        if self.training:
            with torch.no_grad():
                hist = torch.bincount(idx, minlength=self.size).float() / idx.numel()
                self.n_updates += 1
                self.counts += (hist - self.counts) / self.n_updates
        return idx, cos.gather(1, idx[:, None]).squeeze(1)


class ModulationPool(KeyPool):
    """Each key owns per-block (IA)^3 vectors l_k, l_v (d) and l_ff (4d), initialised to ones."""

    adapter = "ia3"

    def __init__(self, size: int, n_layer: int, n_embd: int, key_dim: int):
        super().__init__(size, key_dim)
        self.l_k = nn.Parameter(torch.ones(size, n_layer, n_embd))  # (M, L, d)
        self.l_v = nn.Parameter(torch.ones(size, n_layer, n_embd))  # (M, L, d)
        self.l_ff = nn.Parameter(torch.ones(size, n_layer, 4 * n_embd))  # (M, L, 4d)

    def modulation(self, idx: torch.Tensor) -> Modulation:
        """The selected keys' vectors, laid out as the DT's hooks take them: (L, B, d|4d)."""
        l_k, l_v, l_ff = (pick(p, idx).transpose(0, 1) for p in (self.l_k, self.l_v, self.l_ff))
        return Modulation(l_k, l_v, l_ff)

    def key_vectors(self) -> torch.Tensor:
        """(M, P) what each key owns, as a deviation from doing nothing: (l_k, l_v, l_ff) − 1."""
        return torch.cat([self.l_k.flatten(1), self.l_v.flatten(1), self.l_ff.flatten(1)], dim=1) - 1.0


class LoRAPool(KeyPool):
    """Each key owns per-block LoRA adapters of rank r on the query and value projections and the first
    MLP layer (L2M's `l2m_lora`: rank 8 on q, v and the FF layer): W x + B A x, with A ~ N(0, 1/d) and
    B = 0, so a fresh key changes nothing (Hu et al. 2021). Scale α / r = 1 (peft's default α = r)."""

    adapter = "lora"

    def __init__(self, size: int, n_layer: int, n_embd: int, key_dim: int, rank: int):
        super().__init__(size, key_dim)
        d, r = n_embd, rank
        self.rank = r
        self.q_a = nn.Parameter(torch.randn(size, n_layer, d, r) / d**0.5)  # (M, L, d, r)
        self.q_b = nn.Parameter(torch.zeros(size, n_layer, r, d))  # (M, L, r, d)
        self.v_a = nn.Parameter(torch.randn(size, n_layer, d, r) / d**0.5)
        self.v_b = nn.Parameter(torch.zeros(size, n_layer, r, d))
        self.ff_a = nn.Parameter(torch.randn(size, n_layer, d, r) / d**0.5)
        self.ff_b = nn.Parameter(torch.zeros(size, n_layer, r, 4 * d))  # (M, L, r, 4d)

    def modulation(self, idx: torch.Tensor) -> Modulation:
        """The selected keys' adapters, (L, B, d, r) and (L, B, r, d|4d), as the DT's LoRA hooks take them."""
        lora = tuple(pick(getattr(self, n), idx).transpose(0, 1) for n in ("q_a", "q_b", "v_a", "v_b", "ff_a", "ff_b"))
        return Modulation(None, None, None, lora=lora)

    def key_vectors(self) -> torch.Tensor:
        """(M, P) what each key owns, as a deviation from doing nothing: every block's B A, flattened."""
        deltas = [
            torch.einsum("mldr,mlre->mlde", a, b).flatten(1)
            for a, b in ((self.q_a, self.q_b), (self.v_a, self.v_b), (self.ff_a, self.ff_b))
        ]
        return torch.cat(deltas, dim=1)


def state_query(tokens: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Masked mean over the window of the state tokens (B, 3K, d) -> (B, d); mask (B, K) of real steps."""
    s = tokens[:, 1::3].float()  # (B, K, d)
    if mask is None:
        return s.mean(dim=1)
    m = mask[..., None].float()
    return (s * m).sum(1) / m.sum(1).clamp(min=1.0)


class PromptPool(nn.Module):
    """L2P's prompt pool (Wang et al. 2022): M keys, each owning Lp prompt tokens of width d.

    A sample selects the N keys with the largest cosine to its query (the same query as the
    modulation pool's) and is prefixed with their N·Lp tokens in key order of similarity; the pull
    term -pull · mean cos(q, k_selected) moves the selected keys towards their queries. Keys and
    prompts are initialised U(-1, 1) (l2p-pytorch's `uniform` init)."""

    def __init__(self, size: int, length: int, top_n: int, n_embd: int, key_dim: int):
        super().__init__()
        self.size, self.length, self.top_n = size, length, top_n
        self.keys = nn.Parameter(torch.empty(size, key_dim).uniform_(-1.0, 1.0))  # (M, q)
        self.prompts = nn.Parameter(torch.empty(size, length, n_embd).uniform_(-1.0, 1.0))  # (M, Lp, d)

    def begin_task(self, task: int) -> None:
        """No per-task state (L2P's optional batch-wise frequency penalty is not used)."""

    def select(self, query: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The N selected keys per sample (B, N), most similar first, and their cosines (B, N), differentiable in the keys."""
        cos = F.normalize(query.float(), dim=-1) @ F.normalize(self.keys, dim=-1).T  # (B, M)
        idx = cos.detach().topk(self.top_n, dim=-1).indices  # (B, N)
        return idx, cos.gather(1, idx)

    def prompt(self, idx: torch.Tensor) -> torch.Tensor:
        """(B, N) selected keys -> their prompt tokens (B, N·Lp, d)."""
        return pick(self.prompts, idx.flatten()).unflatten(0, idx.shape).flatten(1, 2)
