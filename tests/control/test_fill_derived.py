"""fill_derived row by row (how a trace worker follows a real-time run: the scalar functions) against
one pass over every row (how the summary fills a finished run: the array passes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmr_server.group import RunLog, fill_derived
from mmr_server.plan import build_plan
from mmr_server.scenario import load_scenario

SYNC = Path(__file__).resolve().parents[2] / "scenarios" / "sync_box.toml"


def _random_log(plan, n: int) -> RunLog:
    log = RunLog.for_plan(plan)
    rng = np.random.default_rng(44)
    for rl in log.robots:
        for a in (rl.q, rl.q_d, rl.eta_d, rl.e_r, rl.e_eta):
            a[:n] = rng.normal(size=a[:n].shape)
        rl.eta_d[: n // 4, 0] = 0.0  # v_d = 0: eq. 40's bound is 0
        rl.eta_d[n // 4 : n // 2, 0] = 50.0  # eq. 39 fails: the bound is inf
    log.ticks_done = n
    return log


def test_row_by_row_equals_one_pass_over_every_row():
    plan = build_plan(load_scenario(SYNC))
    n = 400
    whole, rows = _random_log(plan, n), _random_log(plan, n)
    fill_derived(plan, whole)
    for j in range(n - 3):  # one row per call, then the last three at once: both take the scalar path
        fill_derived(plan, rows, j + 1)
    fill_derived(plan, rows, n)
    assert rows.derived_done == whole.derived_done == n
    for a, b in zip(whole.robots, rows.robots, strict=True):
        np.testing.assert_allclose(b.ee[:n], a.ee[:n], rtol=0, atol=1e-14)
        np.testing.assert_allclose(b.ee_d[:n], a.ee_d[:n], rtol=0, atol=1e-14)
        np.testing.assert_allclose(b.stability[:n], a.stability[:n], rtol=1e-14, atol=1e-14)
        assert np.isinf(b.stability[n // 4 : n // 2, 2]).all() and (b.stability[: n // 4, 2] == 0).all()
        assert np.isnan(b.ee[n:]).all()  # rows past the run's ticks are left alone
