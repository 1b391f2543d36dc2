"""The replay controller: a recorded valve input, tabulated on the control grid as a
``Samples`` reference, applied as the demand. Against ``openloop``, which computes the same
sine in the law: the same trajectories in the scalar kernel and in a block of lanes."""

import dataclasses

import numpy as np
import pytest

import tunebench as tb
from tunebench.model.references import Samples

AMPLITUDES = (0.5, 1.0, 1.5, 2.0, -1.0, 0.25, 0.75, 3.0)  # V: 8 members, one block of lanes
FREQUENCY = 2.0  # Hz


def _runs(mode: str, members: int):
    base = dataclasses.replace(tb.load_scenario("paper-table2"), duration=0.5, disturbances=())
    t = np.arange(base.n_steps + 1) * base.dt  # the control instants, as the kernels form them
    replay_sc = dataclasses.replace(
        base, reference=Samples(tuple(t), tuple(np.sin(2.0 * np.pi * FREQUENCY * t)))
    )
    amps = AMPLITUDES[:members]
    sine = [tb.Member(base, "openloop", {"amplitude": a, "frequency": FREQUENCY}) for a in amps]
    replay = [tb.Member(replay_sc, "replay", {"gain": a}) for a in amps]
    a = tb.simulate_batch(sine, trace=True, trace_every=1, mode=mode)
    b = tb.simulate_batch(replay, trace=True, trace_every=1, mode=mode)
    return a, b


@pytest.mark.parametrize(("mode", "members"), [("scalar", 2), ("exact", 8)])
def test_replaying_a_sine_is_openloop_with_that_sine(mode, members):
    a, b = _runs(mode, members)
    cols = [tb.TRACE_COLUMNS.index(c) for c in ("u_applied", "x_p", "p1", "p2")]
    # the two sines differ by numpy's sin against libm's (<= 1 ulp, 1.1e-16 of 1 V): the states
    # by the same relative order, amplified by at most the 2500 steps' rounding
    ua, ub = a.trace[:, :, cols[0]], b.trace[:, :, cols[0]]
    assert np.max(np.abs(ua - ub)) <= 4.5e-16
    for c, scale in zip(cols[1:], (1e-3, 1e6, 1e6), strict=True):
        diff = np.max(np.abs(a.trace[:, :, c] - b.trace[:, :, c]))
        assert diff <= 1e-12 * scale, (tb.TRACE_COLUMNS[c], diff)
    # and the input moved the piston: the comparison is not of two resting states
    assert np.max(np.abs(a.trace[:, :, cols[1]])) > 1e-3


def test_samples_interpolate_between_records_and_hold_at_the_ends():
    ref = Samples((0.0, 1.0, 3.0), (0.0, 2.0, -2.0))
    out = ref.evaluate(np.array([-1.0, 0.5, 2.0, 5.0]))
    assert np.allclose(out[:, 0], [0.0, 1.0, 0.0, -2.0], rtol=0, atol=1e-15)
    assert not out[:, 1:].any()
    with pytest.raises(ValueError, match="strictly increasing"):
        Samples((0.0, 0.0), (1.0, 2.0))
