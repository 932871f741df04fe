"""Batched evaluation: environments live in worker processes; the policy sees the whole batch at once.

Every episode of an evaluation starts at once and the envs step in lockstep, so all active
episodes share the same step t and their context windows are one slice of a preallocated history.
Finished episodes stop stepping; their rows keep being computed (cheaper than reshaping the batch).
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..tasks import get_task
from .episodes import EvalEpisode


def _worker(conn, episodes: list[EvalEpisode]) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the pool
    from ..envs import make_env

    envs = [make_env(get_task(e.task_id), e.horizon) for e in episodes]
    cards = [get_task(e.task_id) for e in episodes]
    while True:
        cmd, payload = conn.recv()
        if cmd == "reset":
            obs = [env.reset(seed=e.seed, options=e.options)[0] for env, e in zip(envs, episodes)]
            conn.send(obs)
        elif cmd == "step":
            actions, active = payload
            out = []
            for i, (env, card) in enumerate(zip(envs, cards)):
                if not active[i]:
                    out.append(None)
                    continue
                a = int(actions[i]) if card.discrete_actions else actions[i]
                obs, r, term, trunc, info = env.step(a)
                out.append((obs, float(r), bool(term or trunc), bool(info.get(card.success.key, False))))
            conn.send(out)
        elif cmd == "close":
            for env in envs:
                env.close()
            conn.send(None)
            return


class EnvPool:
    """The evaluation envs of a run, split over worker processes; built once, reset per evaluation."""

    def __init__(self, episodes: list[EvalEpisode], workers: int = 2):
        self.episodes = episodes
        ctx = mp.get_context("spawn")
        n = max(1, min(workers, len(episodes)))
        # spread each task's episodes over the workers, so every worker gets a similar mix of env speeds
        self.assign = [list(range(w, len(episodes), n)) for w in range(n)]
        self.conns, self.procs = [], []
        for idx in self.assign:
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(child, [episodes[i] for i in idx]), daemon=True)
            p.start()
            self.conns.append(parent)
            self.procs.append(p)

    def reset(self) -> list[np.ndarray]:
        for c in self.conns:
            c.send(("reset", None))
        obs: list = [None] * len(self.episodes)
        for c, idx in zip(self.conns, self.assign):
            for i, o in zip(idx, c.recv()):
                obs[i] = o
        return obs

    def step(self, actions: np.ndarray, active: np.ndarray) -> list:
        for c, idx in zip(self.conns, self.assign):
            c.send(("step", (actions[idx], active[idx])))
        out: list = [None] * len(self.episodes)
        for c, idx in zip(self.conns, self.assign):
            for i, o in zip(idx, c.recv()):
                out[i] = o
        return out

    def close(self) -> None:
        for c, p in zip(self.conns, self.procs):
            try:
                c.send(("close", None))
                c.recv()
            except (BrokenPipeError, EOFError, OSError):
                pass
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()


@dataclass
class EvalResult:
    success: np.ndarray  # (n_tasks,) success rate per task
    returns: np.ndarray  # (n_tasks,) mean raw return per task
    episode_success: np.ndarray  # (n_episodes,)
    env_steps: int
    seconds: float


# policy(states, actions, rtg, timesteps, pos, act_mask, discrete, task_index) -> (N, A) actions
Policy = Callable[..., torch.Tensor]


# shaping(states_t, states_t1, task_index) -> (N,) extra decrement of the scaled return-to-go
Shaping = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def evaluate(
    pool: EnvPool, policy: Policy, dims, norm, K: int, target_return: float, n_tasks: int, shaping: Shaping | None = None
) -> EvalResult:
    """Run every episode of the pool once with `policy`; success per task as the cards define it.

    With `shaping` (a method that trained on shaped returns-to-go, e.g. LLIT's ARM potential), the
    return-to-go is decremented by the shaped reward r/scale + shaping(s_t, s_t+1), as in training."""
    import time

    t0 = time.perf_counter()
    eps = pool.episodes
    N, H = len(eps), max(e.horizon for e in eps)
    cards = [get_task(e.task_id) for e in eps]
    S, A = dims.obs_dim, dims.act_dim
    states = torch.zeros(N, H, S)
    actions = torch.zeros(N, H, A)
    rtg = torch.zeros(N, H, 1)
    timesteps = torch.zeros(N, H, dtype=torch.long)
    act_mask = torch.zeros(N, A)
    is_discrete = [c.discrete_actions for c in cards]
    discrete = torch.tensor(is_discrete)
    act_dims = [len(c.action_descriptions["space"]) for c in cards]
    for i, d in enumerate(act_dims):
        act_mask[i, :d] = 1
    scale = np.array([c.reward_scale for c in cards], dtype=np.float32)
    task_index = torch.tensor([e.task_index for e in eps])
    horizon = np.array([e.horizon for e in eps])

    def put_obs(t, obs_list, rows):
        for i in rows:
            o = norm(np.asarray(obs_list[i], dtype=np.float32), cards[i].domain)
            states[i, t, : len(o)] = torch.from_numpy(o)

    obs = pool.reset()
    put_obs(0, obs, range(N))
    rtg[:, 0, 0] = target_return
    active = np.ones(N, dtype=bool)
    ret = np.zeros(N)
    success = np.zeros(N, dtype=bool)  # info[key] seen at some step; judged by each card's rule at the end
    steps = 0
    for t in range(H):
        lo = max(0, t - K + 1)
        with torch.no_grad():
            a = policy(
                states[:, lo : t + 1],
                actions[:, lo : t + 1],
                rtg[:, lo : t + 1],
                timesteps[:, lo : t + 1],
                t - lo,
                act_mask,
                discrete,
                task_index,
            )
        actions[:, t] = a
        a_np = a.float().numpy()
        act_list = np.empty(N, dtype=object)
        for i in range(N):  # discrete: the one-hot's index; continuous: the task's own dims
            act_list[i] = int(a_np[i].argmax()) if is_discrete[i] else a_np[i, : act_dims[i]]
        out = pool.step(act_list, active)
        rows = []
        for i, o in enumerate(out):
            if o is None:
                continue
            ob, r, done, succ = o
            steps += 1
            ret[i] += r
            success[i] |= succ
            if done or t + 1 >= horizon[i]:
                active[i] = False
            elif t + 1 < H:
                rows.append(i)
                obs[i] = ob
                rtg[i, t + 1, 0] = rtg[i, t, 0] - r / scale[i]
                timesteps[i, t + 1] = t + 1
        if t + 1 < H:
            put_obs(t + 1, obs, rows)
            if shaping is not None and rows:
                with torch.no_grad():
                    delta = shaping(states[rows, t], states[rows, t + 1], task_index[rows])
                rtg[rows, t + 1, 0] -= delta.float()
        if not active.any():
            break
    success = np.array([c.success.judge(seen, r) for c, seen, r in zip(cards, success, ret)])
    per_task_s = np.zeros(n_tasks)
    per_task_r = np.zeros(n_tasks)
    for k in range(n_tasks):
        sel = task_index.numpy() == k
        per_task_s[k] = success[sel].mean() if sel.any() else np.nan
        per_task_r[k] = ret[sel].mean() if sel.any() else np.nan
    return EvalResult(per_task_s, per_task_r, success, steps, time.perf_counter() - t0)
