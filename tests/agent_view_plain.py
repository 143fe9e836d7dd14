"""The agent-centric view as numpy first computed it (gpp/problems/agent_view.py before
its compiled kernels): the reference tests/test_agent_view_kernel.py compares them to."""

import numpy as np

from gpp.problems.agent_view import IDLE, MISSING, RANK_LEVELS, AgentView
from gpp.problems.base import Batch


class PlainAgentView(AgentView):
    """AgentView with decider, candidates, agent_view and schedule_makespan in numpy."""

    def candidates(
        self, state: Batch, agent: np.ndarray, cost: np.ndarray | None = None
    ) -> np.ndarray:
        """Real task of each action slot for ``agent`` (B, K): j, IDLE or MISSING.

        ``cost`` is the cost matrix of ``state`` when the caller has it already.
        """
        B = len(state)
        b = np.arange(B)
        ag = np.maximum(agent, 0)
        g = self.base.greedy_allocation(state)[b, ag] - 1  # -1: greedy leaves it idle
        if cost is None:
            cost = self.base.cost_matrix(state)
        cost = cost[b, ag]  # (B, m)
        unclaimed = self.unclaimed(state)
        other = unclaimed.copy()
        other[b[g >= 0], g[g >= 0]] = False
        key = np.where(other, cost, np.inf)
        order = np.argsort(key, axis=1, kind="stable")[:, : self.K - 1]
        ok = np.take_along_axis(np.isfinite(key), order, 1)
        rest = np.where(ok, order, MISSING)
        if rest.shape[1] < self.K - 1:
            pad = np.full((B, self.K - 1 - rest.shape[1]), MISSING)
            rest = np.concatenate([rest, pad], axis=1)
        cand = np.concatenate([np.where(g >= 0, g, IDLE)[:, None], rest], axis=1)
        return np.where((agent >= 0)[:, None], cand, MISSING)

    def agent_view(self, state: Batch, agent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(canonical state id (B,), candidates (B, K)) of ``agent`` deciding now."""
        B = len(state)
        b = np.arange(B)
        ag = np.maximum(agent, 0)
        cost = self.base.cost_matrix(state)  # (B, n, m)
        cand = self.candidates(state, agent, cost)
        done = state["done"]
        t = np.maximum(cand, 0)
        # Arrival estimate of every agent at every candidate: a free agent flies straight,
        # a busy one finishes its own task first.
        alloc = state["alloc"]
        own_task = np.maximum(alloc - 1, 0)
        own = np.take_along_axis(cost, own_task[:, :, None], 2)[..., 0]  # (B, n)
        onward = self.times_from(state, state["task"][b[:, None], own_task])  # (B, n, m)
        via = own[:, :, None] + onward
        arrive = np.where((alloc > 0)[:, :, None], via, cost)
        arrive[b, ag] = cost[b, ag]
        # Isolation: travel time from each candidate to its nearest other open task.
        nxt = self.times_from(state, state["task"][b[:, None], t])  # (B, K, m)
        nxt = np.where(done[:, None, :] | (np.arange(self.n_tasks) == t[..., None]), np.inf, nxt)
        iso_k = nxt.min(axis=2)  # (B, K)

        f = self.f
        mine = cost[b[:, None], ag[:, None], t]  # (B, K)
        c0 = mine[:, :1]
        first = np.digitize(mine / self.span, f.first_edges)
        ratio = np.digitize(mine / np.maximum(c0, 1e-9), f.ratio_edges)
        has0 = cand[:, :1] >= 0
        lvl = np.where(has0 & (np.arange(self.K) > 0)[None, :], ratio, first)
        arr = arrive[b[:, None], :, t]  # (B, K, n)
        if f.margin_edges is None:
            ahead = (arr < mine[..., None]).sum(axis=2)
            second = np.minimum(ahead, RANK_LEVELS - 1)
        else:
            arr[b, :, ag] = np.inf  # the others only
            with np.errstate(invalid="ignore", divide="ignore"):
                margin = arr.min(axis=2) / np.maximum(mine, 1e-9)
            second = np.digitize(np.where(np.isfinite(margin), margin, 1e9), f.margin_edges)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = iso_k / np.maximum(mine, 1e-9)
        isl = np.digitize(np.where(np.isfinite(rel), rel, 1e9), f.iso_edges)
        code = 2 + (lvl * f.second_levels + second) * f.iso_levels + isl
        if f.bottleneck_edges is not None:
            span = (
                self._schedule(state, ag, cand, mine)
                if f.order
                else self._bottleneck(state, ag, arrive, cand, mine)
            )
            code = (code - 2) * f.bottleneck_levels + 2 + span
        code = np.where(cand == IDLE, 1, np.where(cand == MISSING, 0, code))
        n_open = np.minimum(self.unclaimed(state).sum(axis=1), f.open_cap) - 1
        free = (alloc == 0) & ~state["decided"]
        others = np.minimum(free.sum(axis=1) - 1, f.others_cap - 1)
        s = (code @ self.slot_place) * (f.open_cap * f.others_cap)
        s = s + np.maximum(n_open, 0) * f.others_cap + np.maximum(others, 0)
        return s.astype(np.int64), cand

    def _bottleneck(self, state, ag, arrive, cand, mine) -> np.ndarray:
        """Bottleneck level of every slot (B, K): see ``Features.bottleneck_edges``. An
        idle (or empty) slot takes nothing first: the others take every open task, and its
        own leg is 0 (until 2026-12-22 it read task 0 there, so where slot 0 idled the
        other slots' levels depended on how the tasks were numbered)."""
        B = len(state)
        b = np.arange(B)
        others = arrive.copy()
        others[b, ag] = np.inf
        best = others.min(axis=1)  # (B, m): the earliest other agent at each task
        best = np.where(np.isfinite(best), best, 1e9 * self.span)
        take = cand >= 0
        mine = np.where(take, mine, 0.0)
        taken = (np.arange(self.n_tasks) == cand[..., None]) & take[..., None]
        rest = self.unclaimed(state)[:, None, :] & ~taken
        bott = np.where(rest, best[:, None, :], 0.0).max(axis=2)  # (B, K)
        return self._binned(bott[:, :1], np.maximum(mine, bott), mine)

    def _schedule(self, state, ag, cand, mine) -> np.ndarray:
        """Order-aware makespan level of every slot (B, K): ``schedule_makespan`` binned
        as the bottleneck is, slot 0 over its own travel time, the others over slot 0's
        (over idling's where slot 0 idles)."""
        est = self.schedule_makespan(state, ag, cand, mine)
        return self._binned(est[:, :1], est, mine)

    def _binned(self, first, est, mine) -> np.ndarray:
        """Slot 0: ``first`` over its own travel time; the other slots: ``est`` over slot
        0's (the two edge arrays of ``Features.bottleneck_edges``)."""
        first_edges, ratio_edges = self.f.bottleneck_edges
        with np.errstate(invalid="ignore", divide="ignore"):
            lvl0 = np.digitize(first / np.maximum(mine[:, :1], 1e-9), first_edges)
            ratio = np.digitize(est / np.maximum(est[:, :1], 1e-9), ratio_edges)
        return np.where(np.arange(self.K) == 0, lvl0, ratio)

    def schedule_makespan(self, state, ag, cand, mine) -> np.ndarray:
        """AgentView.schedule_makespan in numpy (its docstring says what it computes)."""
        B, n, m, K = len(state), self.n_agents, self.n_tasks, self.K
        b = np.arange(B)
        t = np.maximum(cand, 0)
        cost = self.base.cost_matrix(state)  # (B, n, m)
        hop = self.times_from(state, state["task"])  # (B, m, m): task -> task
        alloc = state["alloc"]
        busy = alloc > 0
        own_task = np.maximum(alloc - 1, 0)
        # A busy agent is ready at its own task when it gets there; a free one now.
        own = np.take_along_axis(cost, own_task[:, :, None], 2)[..., 0]
        ready = np.where(busy, own, 0.0)
        reach = np.where(busy[..., None], hop[b[:, None], own_task], cost)  # (B, n, m)
        ready = np.repeat(ready[:, None, :], K, axis=1)  # (B, K, n)
        reach = np.repeat(reach[:, None], K, axis=1)  # (B, K, n, m)
        # An idle (or empty) slot schedules the agent from where it stands, free now and
        # taking nothing first; reading ``t`` there would make it depend on task order.
        take = cand >= 0
        ready[b, :, ag] = np.where(take, mine, 0.0)
        reach[b, :, ag] = np.where(take[..., None], hop[b[:, None], t], cost[b, ag][:, None])
        left = self.unclaimed(state)[:, None, :] & ~(
            (np.arange(m) == t[..., None]) & take[..., None]
        )  # (B, K, m)
        while left.any():
            finish = np.where(left[:, :, None, :], ready[..., None] + reach, np.inf)
            flat = finish.reshape(B, K, n * m).argmin(axis=2)
            who, task = flat // m, flat % m
            go = left.any(axis=2)
            bb, kk = np.nonzero(go)
            w, j = who[bb, kk], task[bb, kk]
            ready[bb, kk, w] = finish[bb, kk, w, j]
            reach[bb, kk, w] = hop[bb, j]
            left[bb, kk, j] = False
        return ready.max(axis=2)

    def decider(self, state: Batch) -> np.ndarray:
        free = (state["alloc"] == 0) & ~state["decided"]
        can = free.any(axis=1) & self.unclaimed(state).any(axis=1) & ~self.done(state)
        return np.where(can, free.argmax(axis=1), -1)
