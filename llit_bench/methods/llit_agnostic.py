"""LLIT, task-agnostic: it trains with its task's language, and at evaluation infers the task from what it sees.

Training is `llit-descriptor`'s (`llit.py`): the pool's query carries the content embedding e_tn of
the task being trained, the ARM grounds the task's tips and shapes its returns-to-go. At
evaluation the method gets observations only, no task index and no text, and does three things:

1. **Task inference.** Each task seen so far has a prototype of the state queries its data gives:
   the mean μ_k and per-dimension variance σ²_k of q̂ = q_s / |q_s| over `prototype_windows`
   windows of its dataset, fitted by the frozen backbone when the task begins (and again when it
   ends, for a backbone that trained in it): 2d floats per task, d² more for `full`. An
   episode's evidence for task k is the sum over its steps so far of the Gaussian log-likelihood log N(q̂_t; μ_k, Σ), Σ
   each task's full covariance Σ_k shrunk towards its diagonal (`variance=full`, the default),
   diagonal with the seen tasks' mean variance (`shared`, the default of every llit result before
   2026-12-18), or each task's own diagonal σ²_k (`task`); k̂ = argmax of that sum (a sequential
   Bayes classifier with a flat prior over seen tasks).
   This is the design's "map from the state query to the content embedding": q̂ → k̂ → e_k̂.
2. **Language in the query.** The pool's query is [q̂ ; α e_k̂], as llit-descriptor's with the
   inferred task's content in place of the evaluated task's.
3. **The inferred task's keys.** Selection is restricted to the keys k̂ chose in at least 1 % of
   its training batches (`protocol/routing.py`'s ownership rule, from the method's own counts).
   Why: under llit-descriptor 13 % of push-wall's final steps ran on later tasks' keys, and barring
   those keys alone restored its task-end success (analysis/results/llit_shaping_ablation.json).

The ARM's shaping at evaluation uses k̂'s grounded tips. An unseen task is served by the seen task
its states resemble most. `diagnostics()["task_inference"]` reports how often single windows of
each task's data are inferred as each seen task (a lower bound: episodes accumulate evidence).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
import torch
import torch.nn.functional as F

from ..data.windows import sample_windows
from ..models.arm import PotentialShaping
from ..models.pool import state_query
from .config import AT_LEAST_0, Range
from .l2m import L2M
from .llit import LLITConfig, LLITDescriptor

VAR_FLOOR = 1e-4
"""smallest per-dimension variance of a prototype (q̂ is unit-norm: its dims are O(1/sqrt(d)))"""
SHRINK = 0.1
"""`variance=full`: Σ_k = (1 - SHRINK) S_k + SHRINK diag(S_k) + VAR_FLOOR I, S_k the windows' covariance
(1024 windows for 128 dims: the sample covariance alone is noisy in its smallest directions)"""


@dataclass(frozen=True)
class LLITAgnosticConfig(LLITConfig):
    prototype_windows: Annotated[int, Range(2)] = 1024
    """windows of a task's dataset its query prototype is fitted on (2d floats kept per task, d² more for `full`)"""
    own_keys: bool = True
    """at evaluation, select only among the keys the inferred task trained on (≥ 1 % of its batches)"""
    variance: Literal["task", "shared", "full"] = "full"
    """each prototype's full covariance (shrunk, `SHRINK`), one per-dimension variance shared by every
    seen task (their mean), or each prototype's own. Full, the default since 2026-12-18: on held-out
    dataset episodes of cw10 with the shipped backbone, 0.969 of steps inferred right against 0.881
    shared (push-wall taken for push 0.17 of its steps against 0.41;
    analysis/results/task_inference_features.json), and on llit's cw10 lite v4 seed-1 final model
    and episodes P 0.796 ± 0.014 against 0.550 (analysis/results/llit_inference_seed1.json).
    Shared over task (the earlier default): on llit-descriptor's seed-0 model, episode accuracy 0.80
    against 0.55 (analysis/results/llit_agnostic_final.json). Results made before the change record
    `variance: shared` in their config, and `verify` reruns them with it"""

    # a record without `variance` predates the full-covariance default: it ran shared
    RECORD_DEFAULTS: ClassVar[dict[str, Any]] = LLITConfig.RECORD_DEFAULTS | {"variance": "shared"}


class LLIT(LLITDescriptor):
    """LLIT: language while training; at evaluation the task is inferred from the observed states."""

    name = "llit"
    setting = "task-agnostic"
    uses_language = False  # at evaluation: observations only (the protocol passes no task index)
    Config = LLITAgnosticConfig
    trains_as = "llit-descriptor"  # prototypes are fitted on their own RNG stream, without gradients

    def build(self):
        super().build()
        d = self.model_cfg.n_embd
        self.proto_mean = torch.zeros(self.n_tasks, d)  # (T, d) per unique task (content index)
        self.proto_var = torch.ones(self.n_tasks, d)
        self.proto_fitted = torch.zeros(self.n_tasks, dtype=torch.bool)
        # variance=full: the Cholesky factor L_k of each Σ_k (T, d, d); None otherwise
        self.proto_tril = torch.eye(d).repeat(self.n_tasks, 1, 1) if self.cfg.variance == "full" else None
        self.evidence: torch.Tensor | None = None  # (N, T) log-likelihood summed over the episode so far
        self.inferred: torch.Tensor | None = None  # (N,) k̂ of each row at the last evaluation step

    def evaluation_setting(self) -> str:
        return self.setting

    @classmethod
    def setting_of_record(cls, config):
        return cls.setting  # observations only at evaluation, whatever its training's text

    # -- prototypes ------------------------------------------------------------------------------
    @torch.no_grad()
    def unit_queries(self, b) -> torch.Tensor:
        """q̂ (B, d) of a batch's windows under the current backbone, in eval mode."""
        was = self.model.training
        self.model.eval()
        with self.autocast():
            tokens = self.model.embed(b.states, b.actions, b.rtg, b.timesteps)
        self.model.train(was)
        return F.normalize(state_query(tokens, b.mask), dim=-1)

    def fit_prototype(self, k: int, data) -> None:
        rng = np.random.default_rng([self.seed, 9, k])
        b = sample_windows(data, self.cfg.prototype_windows, self.model_cfg.context, self.dims, self.norm, rng).to(self.device)
        q = self.unit_queries(b)
        self.proto_mean[k] = q.mean(0)
        self.proto_var[k] = q.var(0, unbiased=False).clamp(min=VAR_FLOOR)
        if self.proto_tril is not None:
            S = torch.cov(q.T.double())  # (d, d)
            eye = torch.eye(S.shape[0], dtype=S.dtype)
            sigma = (1 - SHRINK) * S + SHRINK * torch.diag(torch.diagonal(S)) + VAR_FLOOR * eye
            self.proto_tril[k] = torch.linalg.cholesky(sigma).float()
        self.proto_fitted[k] = True

    def log_likelihood(self, q: torch.Tensor) -> torch.Tensor:
        """(B, T) Gaussian log-likelihood of unit queries q (B, d) under each task's prototype, with
        the covariance `variance` names (up to a constant); -inf for tasks without one."""
        mu, var = self.proto_mean.to(q.device), self.proto_var.to(q.device)
        if self.cfg.variance == "full":  # -½ |L_k⁻¹ (q - μ_k)|² - Σ log diag L_k
            L = self.proto_tril.to(q.device)  # (T, d, d)
            diff = (q[None, :, :] - mu[:, None, :]).transpose(1, 2)  # (T, d, B)
            z = torch.linalg.solve_triangular(L, diff, upper=False)  # (T, d, B)
            ll = (-0.5 * (z**2).sum(1) - torch.diagonal(L, dim1=1, dim2=2).log().sum(-1)[:, None]).T  # (B, T)
            return ll.masked_fill(~self.proto_fitted.to(q.device)[None], float("-inf"))
        if self.cfg.variance == "shared" and bool(self.proto_fitted.any()):
            var = var[self.proto_fitted.to(var.device)].mean(0, keepdim=True).expand_as(var)
        ll = -0.5 * (((q[:, None, :] - mu[None]) ** 2) / var[None] + var.log()[None]).sum(-1)
        return ll.masked_fill(~self.proto_fitted.to(q.device)[None], float("-inf"))

    def begin_task(self, task, data, steps):
        super().begin_task(task, data, steps)  # sets self.current (the content index)
        self.fit_prototype(self.current, data)

    def end_task(self, task, data):
        super().end_task(task, data)
        self.fit_prototype(self.current, data)  # the backbone may have trained in this task (backbone=first-task)

    # -- evaluation ------------------------------------------------------------------------------
    def forward_eval(self, states, actions, rtg, timesteps, task_index):
        self.pool.eval()
        tokens = self.model.embed(states, actions, rtg, timesteps)  # (N, 3K', d)
        q = F.normalize(state_query(tokens, None).detach(), dim=-1)  # (N, d)
        if states.shape[1] == 1 or self.evidence is None or self.evidence.shape[0] != q.shape[0]:  # an episode's first step
            self.evidence = torch.zeros(q.shape[0], self.n_tasks, device=q.device)
            self.own = self.own_key_mask() if self.cfg.own_keys else None  # fixed while it runs: no training between steps
        self.evidence = self.evidence + self.log_likelihood(q.float()).clamp(min=-1e30)
        k_hat = self.evidence.masked_fill(~self.proto_fitted.to(q.device)[None], float("-inf")).argmax(1)  # (N,)
        self.inferred = k_hat
        query = torch.cat([q, self.cfg.alpha * self.content_emb[k_hat]], dim=-1) if self.cfg.query_language else q
        cos = F.normalize(query.float(), dim=-1) @ F.normalize(self.pool.keys, dim=-1).T  # (N, M)
        if self.own is not None:
            cos = cos.masked_fill(~self.own[k_hat], float("-inf"))
        idx = cos.argmax(1)
        self.last_selection = idx
        pred, _ = self.model(states, actions, rtg, timesteps, modulation=self.pool.modulation(idx), tokens=tokens)
        return pred

    def eval_shaping(self):
        if self.arm is None or self.cfg.lam == 0:
            return None
        once = PotentialShaping(self._phi, self.cfg.lam)

        def shaping(s_t, s_t1, _task_index, rows):  # the true index is ignored: the inferred task's tips
            return once(s_t, s_t1, self.inferred[torch.as_tensor(rows)].cpu(), rows)

        return shaping

    # -- what the result records -----------------------------------------------------------------
    @torch.no_grad()
    def inference_confusion(self, windows: int = 256) -> dict:
        """How often single windows of each task's data are inferred as each seen task."""
        rng = np.random.default_rng([self.seed, 10])
        rows = []
        for d in self.sequence_datas:
            b = sample_windows(d, windows, self.model_cfg.context, self.dims, self.norm, rng).to(self.device)
            k_hat = self.log_likelihood(self.unit_queries(b).float()).argmax(1)
            rows.append((torch.bincount(k_hat, minlength=self.n_tasks)[: len(self.task_ids)].float() / windows).cpu())
        M = torch.stack(rows)  # (T, T)
        return {
            "tasks": list(self.task_ids),
            "confusion": M.double().numpy().round(4).tolist(),
            "window_accuracy": round(float(M.diagonal().mean()), 4),
            "prototype_floats_per_task": int(2 * self.model_cfg.n_embd + (self.model_cfg.n_embd**2 if self.proto_tril is not None else 0)),
        }

    def diagnostics(self):
        out = super().diagnostics()
        if self.sequence_datas and bool(self.proto_fitted.any()):
            out["task_inference"] = self.inference_confusion()
        return out

    def extra_state(self):
        tril = {} if self.proto_tril is None else {"proto_tril": self.proto_tril}
        return (
            super().extra_state() | {"proto_mean": self.proto_mean, "proto_var": self.proto_var, "proto_fitted": self.proto_fitted} | tril
        )

    def load_extra_state(self, state):
        super().load_extra_state(state)
        if "proto_mean" in state:  # a llit-descriptor checkpoint has none: `fit_prototype` makes them
            self.proto_mean, self.proto_var, self.proto_fitted = state["proto_mean"], state["proto_var"], state["proto_fitted"]
            if self.proto_tril is not None and "proto_tril" in state:
                self.proto_tril = state["proto_tril"]


@dataclass(frozen=True)
class L2MInferConfig(LLITAgnosticConfig):
    query_language: bool = False
    """L2M's state-only query, in training and at evaluation"""
    arm: bool = False
    """no auxiliary reward model: no language anywhere"""
    lam: Annotated[float, AT_LEAST_0] = 0.0
    """no shaping"""

    RECORD_DEFAULTS: ClassVar[dict[str, Any]] = {}  # made after every default it has: its records carry them all


class L2MInfer(LLIT):
    """L2M routing by an inferred task: l2m's training, llit's task inference at evaluation, no language.

    Training is l2m's (state query, no language, no ARM); evaluation is llit's (the task inferred
    from the states by its query prototype, then only that task's keys). llit against it is what
    the language adds to the same inference; it against l2m is what the inference and the key rule
    add to L2M's key matching."""

    name = "l2m-infer"
    Config = L2MInferConfig
    trains_as = "l2m"

    def begin_sequence(self, datas):
        L2M.begin_sequence(self, datas)  # no language is loaded: none is used
        self.cards = [d.card for d in self.sequence_datas]
        self.task_ids = [c.id for c in self.cards]

    def query(self, tokens, mask, task_index):
        return L2M.query(self, tokens, mask, task_index)  # l2m's own (unnormalised) query: its training, bit for bit

    def config(self):
        return L2M.config(self)

    def diagnostics(self):
        out = L2M.diagnostics(self)
        if self.sequence_datas and bool(self.proto_fitted.any()):
            out["task_inference"] = self.inference_confusion()
        return out
