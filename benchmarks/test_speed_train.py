"""DT training throughput against transformers' `DecisionTransformerModel`, and against the matmul peak.

Same size (embed 128, 3 layers, 1 head, K = 20, ReLU, dropout 0.1), same batch (64), same loss
(masked action MSE), same optimiser (AdamW, clip 0.25), 2 threads. The reference runs fp32, as
transformers ships it; llit-bench runs its fast path (bf16 autocast where the CPU has bf16 units).
"""

from __future__ import annotations

import time

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from llit_bench.data.windows import Batch
from llit_bench.methods.base import bf16_supported
from llit_bench.models.dt import DecisionTransformer, DTConfig, configure_optimizer, dt_loss

B, K, S, A = 64, 20, 39, 4
STEPS_PER_ROUND = 10


def _batch() -> Batch:
    g = torch.Generator().manual_seed(0)
    return Batch(
        states=torch.randn(B, K, S, generator=g),
        actions=torch.rand(B, K, A, generator=g) * 2 - 1,
        rtg=torch.rand(B, K, 1, generator=g),
        timesteps=torch.randint(0, 180, (B, K), generator=g),
        mask=torch.ones(B, K),
        act_mask=torch.ones(B, A),
        discrete=torch.zeros(B, dtype=torch.bool),
    )


def llit_step_fn(amp: bool):
    torch.manual_seed(0)
    model = DecisionTransformer(DTConfig(state_dim=S, act_dim=A, max_timestep=200)).train()
    opt = configure_optimizer(model.parameters(), 5e-4, 1e-4)
    b = _batch()

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            pred, _ = model(b.states, b.actions, b.rtg, b.timesteps)
        loss = dt_loss(pred, b)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 0.25)
        opt.step()

    return step


def hf_step_fn():
    transformers = pytest.importorskip("transformers")
    torch.manual_seed(0)
    cfg = transformers.DecisionTransformerConfig(state_dim=S, act_dim=A, hidden_size=128, n_layer=3, n_head=1, max_ep_len=200)
    model = transformers.DecisionTransformerModel(cfg).train()
    opt = torch.optim.AdamW(model.parameters(), lr=5e-4, weight_decay=1e-4)
    b = _batch()

    def step():
        out = model(states=b.states, actions=b.actions, rewards=None, returns_to_go=b.rtg, timesteps=b.timesteps, attention_mask=b.mask)
        loss = ((out.action_preds - b.actions) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 0.25)
        opt.step()

    return step


def _rounds(fn, n=STEPS_PER_ROUND):
    def run():
        for _ in range(n):
            fn()

    return run


def matmul_peak(dtype: torch.dtype, n: int = 2048, reps: int = 10) -> float:
    """GFLOP/s of a large square matmul: the machine's practical ceiling for this dtype."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    t0 = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t0) / 1e9


def flops_per_step(fn) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


@pytest.mark.parametrize("amp", [True, False], ids=["fast", "fp32"])
def test_train_samples_per_second(benchmark, record, amp):
    if amp and not bf16_supported():
        pytest.skip("no bf16 units on this CPU: the fast path is the fp32 path")
    torch.set_num_threads(2)
    ours, ref = llit_step_fn(amp), hf_step_fn()
    for f in (ours, ref):  # warm-up: allocator, first-call kernel selection
        _rounds(f, 3)()
    ref_seconds: list[float] = []

    def reference_round():
        t0 = time.perf_counter()
        _rounds(ref)()
        ref_seconds.append(time.perf_counter() - t0)

    benchmark.pedantic(_rounds(ours), setup=reference_round, rounds=6, warmup_rounds=0)
    ours_sps = B * STEPS_PER_ROUND / benchmark.stats.stats.median
    ref_sps = B * STEPS_PER_ROUND / sorted(ref_seconds)[len(ref_seconds) // 2]
    flops = flops_per_step(ours)
    achieved = flops * ours_sps / B / 1e9
    peak = matmul_peak(torch.bfloat16 if amp else torch.float32)
    record(
        f"train_{'fast' if amp else 'fp32'}",
        llit_samples_per_s=ours_sps,
        llit_steps_per_s=ours_sps / B,
        hf_fp32_samples_per_s=ref_sps,
        ratio_to_hf_fp32=ours_sps / ref_sps,
        gflop_per_step=flops / 1e9,
        achieved_gflop_per_s=achieved,
        matmul_peak_gflop_per_s=peak,
        fraction_of_peak=achieved / peak,
        dtype="bf16 autocast" if amp else "fp32",
    )
    assert ours_sps > 0 and ref_sps > 0
