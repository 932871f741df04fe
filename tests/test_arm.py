"""The auxiliary reward model's evaluation shaping: Φ once per state, the same shaping as computing it twice."""

import torch

from llit_bench.models.arm import AuxiliaryRewardModel, PotentialShaping


def _arm_phi(S: int = 6, T: int = 2):
    """A real ARM with random weights, over T tasks' dimension texts, counting the states it scores."""
    torch.manual_seed(0)
    arm = AuxiliaryRewardModel().eval()
    text, mask = torch.randn(T, S, 384), torch.ones(T, S)
    scored = []

    @torch.no_grad()
    def phi(states, k):
        return arm(states, text[k], mask[k])

    def counted(states, k):
        scored.append(len(states))
        return phi(states, k)

    return phi, counted, scored


def test_shaping_scores_each_state_once_and_equals_the_two_call_form():
    phi, counted, scored = _arm_phi()
    once = PotentialShaping(counted, lam=0.1)
    g = torch.Generator().manual_seed(1)
    N, H, S = 5, 6, 6
    states = torch.randn(N, H, S, generator=g)
    k = torch.tensor([0, 1, 0, 1, 1])
    live = list(range(N))
    for t in range(H - 1):
        if t == 3:
            live = [0, 2, 3]  # two episodes ended: their rows stop asking
        got = once(states[live, t], states[live, t + 1], k[live], live)
        want = 0.1 * (phi(states[live, t + 1], k[live]) - phi(states[live, t], k[live]))
        assert torch.equal(got, want)  # bit for bit: a reused Φ was computed in the batch a fresh one would be
    # t = 0 scores s_0 and s_1, t = 1, 2 only s_t+1; t = 3 (two rows fewer) both again, t = 4 one
    assert scored == [N, N, N, N, 3, 3, 3]


def test_shaping_recomputes_where_the_state_or_task_is_not_the_kept_one():
    phi, _, _ = _arm_phi()
    once = PotentialShaping(phi, lam=1.0)
    g = torch.Generator().manual_seed(2)
    s0, s1, s2 = (torch.randn(2, 6, generator=g) for _ in range(3))
    k = torch.tensor([0, 1])
    once(s0, s1, k, [0, 1])
    # a new round at t = 0 whose rows reuse the numbers 0 and 1 but not the states: nothing is reused
    fresh = torch.randn(2, 6, generator=g)
    got = once(fresh, s2, k, [0, 1])
    assert torch.equal(got, phi(s2, k) - phi(fresh, k))
    # the inferred task changed for row 1: Φ(s_t) is taken under the new task
    got = once(s2, s1, torch.tensor([0, 0]), [0, 1])
    assert torch.equal(got, phi(s1, torch.tensor([0, 0])) - phi(s2, torch.tensor([0, 0])))
    # one index for the whole batch (llit-descriptor hands the evaluated task's) works as one per row
    assert torch.equal(once(s1, s0, torch.tensor(1), [0, 1]), phi(s0, torch.tensor([1, 1])) - phi(s1, torch.tensor([1, 1])))
