"""The error and effort statistics accumulated while simulating (tunebench/sim/metrics.py),
against numpy on the recorded trace."""

import dataclasses

import numpy as np
import pytest

import tunebench as tb
from tunebench.model.actuator import Actuator


def test_effort_metrics_against_numpy_on_the_trace(short):
    sc = dataclasses.replace(
        short("rig-table2", duration=1.0), actuator=Actuator(u_max=1.0, bandwidth=100.0, delay=2)
    )
    res = tb.simulate(sc, "abca", trace=True, trace_every=1)
    tr, m = res.trace_frame(0), res.metrics.iloc[0]
    demand, applied = tr.u_demand.to_numpy(), tr.u_applied.to_numpy()
    assert m.u_demand_max_abs == np.abs(demand).max() > 1.0
    assert m.u_max_abs == np.abs(tr.u).max() == 1.0  # the clipped command
    assert m.sat_fraction == np.mean(np.abs(demand) >= 1.0) > 0.0
    tv = np.abs(np.diff(applied, prepend=0.0)).sum() / sc.duration
    assert m.u_tv == pytest.approx(tv, rel=1e-12)
