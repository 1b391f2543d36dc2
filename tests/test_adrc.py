"""Linear ADRC (controllers/adrc.py): its extended state observer against the closed form of its
error on the exact chain of integrators, b0 against the plant's jerk per volt, the loop against
its linearisation, the kernels against each other, and its search space."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

import tunebench as tb
from tunebench.controllers import GainError
from tunebench.controllers.adrc import ADRC, control_lane, input_gains, observer_gain
from tunebench.controllers.gains import read_gains_file, write_gains_file
from tunebench.controllers.pff import linearised_plant, resonance
from tunebench.model.scenario import MIN_STEPS, parse_scenario
from tunebench.tuning.spaces import search_space


def _chain(dt: float) -> np.ndarray:
    """Phi = expm(A dt) of the chain of integrators (x, x', x'', f)."""
    a = np.diag([1.0, 1.0, 1.0], k=1)
    return expm(a * dt)


@pytest.mark.parametrize(("omega_o", "dt"), [(131.0, 2e-4), (100.0, 1e-5), (2000.0, 1e-3)])
def test_the_observer_gain_puts_all_four_poles_at_exp_minus_omega_o_dt(omega_o, dt):
    """The characteristic polynomial of (I - L C) Phi is (z - z_o)^4, coefficient by
    coefficient (numpy's, from the matrix), and det((I - L C) Phi) = 1 - L1 gives the closed
    form L1 = 1 - z_o^4. A pole 1e-6 off moves a coefficient by ~4e-6 (held to 1e-12)."""
    z_o = math.exp(-omega_o * dt)
    gain = observer_gain(omega_o, dt)
    scale = dt ** np.arange(4.0)  # the chain scaled to a unit step, where Phi is O(1)
    phi = _chain(dt)
    error = (np.eye(4) - np.outer(gain, [1.0, 0.0, 0.0, 0.0])) @ phi
    scaled = np.diag(scale) @ error @ np.diag(1.0 / scale)
    np.testing.assert_allclose(np.poly(scaled), np.poly([z_o] * 4), rtol=0, atol=1e-12)
    assert gain[0] == pytest.approx(1.0 - z_o**4, rel=1e-13)


def _eso_after_a_step(omega_o: float, dt: float, n: int, j: int, d: float = 1.0) -> np.ndarray:
    """The estimation error X - z (n, 4) of the compiled law on the exact discrete chain
    x''' = b0 u + f, f stepping from 0 to d at sample j, the loop closed by the law's own u
    (fed to the plant and, as u_prev, to the observer: its error does not depend on u)."""
    b0 = 18.9
    values = ADRC.resolve({"omega_c": 20.0, "omega_o": omega_o, "b0": b0}, tb.PlantParams())
    g, s = ADRC.pack(values, dt), ADRC.initial_state(values)
    mp = tb.PlantParams().to_record()
    phi, gamma = _chain(dt), b0 * np.array([dt**3 / 6, dt**2 / 2, dt, 0.0])
    x, error = np.zeros(4), np.empty((n, 4))
    for k in range(n):
        x[3] = d if k >= j else 0.0
        u = control_lane(k * dt, x[0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g, s, 0, 0, 1, mp, dt,
                         math.inf, 0.0)  # fmt: skip
        error[k] = x - s[:4]
        x = phi @ x + gamma * u
    return error


def test_the_observers_error_after_a_step_in_f_obeys_its_four_fold_pole():
    """Each error component's sequence after the step satisfies the recurrence of
    (z - z_o)^4, e_k - 4 z_o e_(k-1) + 6 z_o^2 e_(k-2) - 4 z_o^3 e_(k-3) + z_o^4 e_(k-4) = 0,
    to round-off (measured <= 4e-13 of its peak; held to 1e-10), and not for z_o 1e-3 off
    (omega_o 1 % off: residuals 3e-6 to 1.2e-5 of the peak). omega_o dt = 0.1."""
    omega_o, dt, j = 100.0, 1e-3, 10
    error = _eso_after_a_step(omega_o, dt, 300, j)
    assert np.abs(error[:j]).max() == 0.0  # started at the plant's state: no error before

    def residual(z):
        c = np.array([1.0, -4.0 * z, 6.0 * z**2, -4.0 * z**3, z**4])
        rows = np.array([error[k - np.arange(5)] for k in range(j + 4, error.shape[0])])
        return np.abs(rows.transpose(0, 2, 1) @ c).max(axis=0) / np.abs(error).max(axis=0)

    z_o = math.exp(-omega_o * dt)
    assert (residual(z_o) < 1e-10).all(), residual(z_o)
    assert (residual(math.exp(-1.01 * omega_o * dt)) > 1e-6).all()


def test_the_position_estimate_error_tends_to_the_continuous_closed_form():
    """After a step d in f the continuous ESO's position error is d t^3 exp(-omega_o t) / 6
    (the inverse Laplace transform of d / (s + omega_o)^4). The discrete one is a cubic in k
    times z_o^k too, with coefficients off by O(omega_o dt): measured, its largest gap is
    2.0 omega_o dt of the peak d (3/omega_o)^3 exp(-3) / 6 (to leading order the continuous
    response times exp(-2 omega_o dt)); held to 2.5 omega_o dt, at omega_o dt = 1e-3, and first
    order: ten times smaller at a tenth of dt (a structural error would not shrink)."""
    omega_o, d = 100.0, 1.0
    peak = d * (3.0 / omega_o) ** 3 * math.exp(-3.0) / 6.0
    gaps = []
    for dt in (1e-4, 1e-5):
        n, j = round(0.3 / dt), 10
        error = _eso_after_a_step(omega_o, dt, n, j, d)[:, 0]
        t = np.maximum((np.arange(n) - j) * dt, 0.0)
        gaps.append(np.abs(error - d * t**3 * np.exp(-omega_o * t) / 6.0).max() / peak)
    assert gaps[1] < 2.5 * omega_o * 1e-5, gaps
    assert 9.0 < gaps[0] / gaps[1] < 11.0, gaps


def _plant_scenario(duration: float, dt: float, **plant) -> tb.Scenario:
    data = {"duration": duration, "dt": dt, "plant": {"coulomb_friction": 0.0, **plant}}
    return parse_scenario(data, "adrc.toml", "adrc")


@pytest.mark.parametrize("alpha", [1.0, 0.5])
def test_b0_is_the_plants_jerk_per_volt_at_rest(alpha):
    """x_p''' at t = 0+ per volt, from the true nonlinear plant (the simulator, an instant
    valve, open loop at +-u and at 0; the difference removes what the plant does by itself at
    u = 0: the single-rod rest pressures differ, and the leakage between them moves the
    piston), the forward third difference of x_p over the first three steps. Its leading
    error is 3/2 h x''''/x''' with x''''/x''' = -(B/m + beta C_t (1/V1 + 1/V2)) at rest: 3.5e-6
    at h = 1 us for the paper's plant; held to twice that. b_ext, b_ret each for their
    direction (1.41 apart for the 2:1 cylinder), the default b0 their mean; for the
    symmetrical cylinder the issue's 4 beta A k_q sqrt(p_s) / (V_t m), k_q = g / sqrt(2)."""
    h, u = 1e-6, 0.01
    sc = _plant_scenario(MIN_STEPS * h, h, area_ratio=alpha)  # the shortest one measured
    run = tb.simulate(sc, "openloop", [{"offset": u}, {"offset": -u}, {"offset": 0.0}],
                      trace=True, trace_every=1)  # fmt: skip
    x = np.array([run.trace_frame(i)["x_p"].to_numpy()[:4] for i in range(3)])
    jerk = (x[:, 3] - 3.0 * x[:, 2] + 3.0 * x[:, 1] - x[:, 0]) / h**3
    p = sc.model
    kappa = p.viscous_damping / p.mass + p.bulk_modulus * p.leakage * (
        1.0 / p.volume_1 + 1.0 / p.volume_2
    )
    b_ext, b_ret = input_gains(p)
    assert (jerk[0] - jerk[2]) / u == pytest.approx(b_ext, rel=3.0 * h * kappa)
    assert (jerk[2] - jerk[1]) / u == pytest.approx(b_ret, rel=3.0 * h * kappa)
    assert ADRC.defaults(p)["b0"] == 0.5 * (b_ext + b_ret)
    if alpha == 1.0:
        k_q, v_t = p.flow_gain / math.sqrt(2.0), p.volume_1 + p.volume_2
        merritt = 4.0 * p.bulk_modulus * p.piston_area * k_q * math.sqrt(p.supply_pressure)
        assert b_ext == b_ret == pytest.approx(merritt / (v_t * p.mass), rel=1e-14)
    else:
        assert b_ext / b_ret == pytest.approx(math.sqrt(2.0), rel=1e-14)  # the roots 2:1.41


def _linearised_error(p: tb.PlantParams, values: dict, dt: float, omega: float) -> complex:
    """The steady-state error phasor E (e = x_p - x_d = Re(E exp(j omega t))) of the loop on
    Eq. (1) linearised at rest (pff.linearised_plant, p1 = p2 = p_s/2, the input held over
    the period) for x_d = sin(omega t): the ESO and the law written as matrices (not the
    compiled law), the loop's frequency response at omega."""
    p1, p2 = p.rest_pressures()
    q = p.flow_gain * p.bulk_modulus
    b_u = [0.0, 0.0, q * math.sqrt(p.supply_pressure - p1) / p.volume_1,
           -q * math.sqrt(p2 - p.return_pressure) / p.volume_2]  # fmt: skip
    held = expm(np.block([[linearised_plant(p), np.array(b_u)[:, None]], [np.zeros((1, 5))]]) * dt)
    ad, bd = held[:4, :4], held[:4, 4]
    wc, b0 = values["omega_c"], values["b0"]
    gain, phi = observer_gain(values["omega_o"], dt), _chain(dt)
    gamma = b0 * np.array([dt**3 / 6, dt**2 / 2, dt, 0.0])
    k = np.array([wc**3, 3 * wc**2, 3 * wc, 1.0]) / b0
    correct = np.eye(4) - np.outer(gain, [1.0, 0.0, 0.0, 0.0])
    f = np.zeros((9, 9))  # (x_p, x_p', p1, p2, z1 .. z4, u_prev) from one sample to the next
    f[:4, :4], f[:4, 8] = ad, bd
    f[4:8, :4] = np.outer(gain, ad[0])  # the correction by the new sample of x_p
    f[4:8, 4:8] = correct @ phi
    f[4:8, 8] = correct @ gamma + gain * bd[0]
    f[8] = -k @ f[4:8]
    zz = np.exp(1j * omega * dt)
    drive = np.zeros(9, dtype=complex)
    drive[8] = k @ (1j * omega) ** np.arange(4.0)  # the law's terms in the reference
    x = np.linalg.solve(zz * np.eye(9) - f, drive * zz)  # x_d = exp(j omega t)
    return -1j * (x[0] - 1.0)  # x_d = sin(omega t) = Re(-j exp(j omega t))


def test_the_loop_is_its_linearisation_to_first_order_in_the_amplitude():
    """The defaults (omega_c = 3 omega_h = 26.2 rad/s, omega_o = 131 rad/s) on the paper's plant
    without Coulomb friction or disturbance, x_d = a sin(2 t) (the paper's ramp-in): the
    steady-state error phasor (fitted over the last two periods) against the linearised
    loop's. What separates them is the valve's and the volumes' nonlinearity, first order in a:
    measured 1.65e-2 of |E| at the paper's a = 0.2 m, 1.6e-3 at 0.02 m; held to 3e-2, 3e-3 and
    a ratio of 7 to 13. A b0 10 % off moves the prediction by more than 5 %."""
    base = tb.load_scenario("paper-table2")
    plant = base.plant.replace(coulomb_friction=0.0)
    scenarios = [
        dataclasses.replace(base, duration=20.0, plant=plant, model=plant, disturbances=(),
                            reference=dataclasses.replace(base.reference, amplitude=a))
        for a in (0.2, 0.02)
    ]  # fmt: skip
    values = ADRC.defaults(plant)
    assert values["omega_c"] == 3.0 * resonance(plant)[0]
    assert values["omega_o"] == 5.0 * values["omega_c"]
    run = tb.simulate(scenarios, "adrc", trace=True, trace_every=10)
    predicted = _linearised_error(plant, values, base.dt, 2.0)
    assert abs(predicted) * 0.2 / math.sqrt(2.0) == pytest.approx(1.46e-4, rel=0.01)  # rms
    gaps = []
    for i, a in enumerate((0.2, 0.02)):
        frame = run.trace_frame(i)
        t, e = frame["t"].to_numpy(), frame["e"].to_numpy()
        last = t >= 20.0 - 2.0 * math.pi  # two periods, the ramp-in long done
        t, e = t[last], e[last]
        basis = np.stack([np.cos(2.0 * t), -np.sin(2.0 * t), np.ones_like(t)], axis=1)
        c = np.linalg.lstsq(basis, e, rcond=None)[0]
        gaps.append(abs(complex(c[0], c[1]) / a - predicted) / abs(predicted))
    assert gaps[0] < 3e-2 and gaps[1] < 3e-3, gaps
    assert 7.0 < gaps[0] / gaps[1] < 13.0, gaps
    off = _linearised_error(plant, {**values, "b0": 1.1 * values["b0"]}, base.dt, 2.0)
    assert abs(off - predicted) > 0.05 * abs(predicted)


def test_the_defaults_track_the_paper_scenario():
    """paper-table2 with the defaults: stable and tracking, rms 1.54e-4 m (held below 2e-4 m;
    the linearised loop's 1.46e-4 m, plus friction and the 20 N disturbance; PFF's defaults
    give 4.1e-3 m, ABCA's paper gains 2.9e-4 m). The P loop's rule, omega_c = omega_h / 3,
    leaves the ESO (omega_o = 5 omega_c) slower than the resonance it lumps into f: the
    linearised loop lags the sine by 0.12 m rms."""
    sc = tb.load_scenario("paper-table2")
    res = tb.simulate(sc, "adrc").metrics
    assert not res.diverged[0] and res.rms[0] < 2e-4
    values = ADRC.defaults(sc.model)
    sluggish = {"omega_c": values["omega_c"] / 9.0, "omega_o": values["omega_o"] / 9.0}
    assert abs(_linearised_error(sc.model, {**values, **sluggish}, sc.dt, 2.0)) * 0.2 > 0.1


def test_the_defaults_are_stable_on_the_rig_and_its_monte_carlo_draws():
    """rig-table2 (100 Hz valve, a sample of delay, 2 um noise, +-10 V) with the nominal plant
    and its 16 Monte Carlo plants: none diverges; rms 1.54e-4 m nominal (held below 2e-4),
    at most 2.1e-4 m over the draws (held below 3e-4)."""
    sc = tb.load_scenario("rig-table2")
    nominal = tb.simulate(sc, "adrc", samples=0).metrics
    draws = tb.simulate(sc, "adrc").metrics
    assert len(draws) == 16
    assert not nominal.diverged.any() and not draws.diverged.any()
    assert nominal.rms[0] < 2e-4
    assert draws.rms.max() < 3e-4


def test_exact_lanes_are_the_scalar_kernel_bit_for_bit():
    """8 gain sets around the defaults on 1 s of rig-table2 (spool, delay, noise): a block of
    lanes and the member-per-thread kernel give the same numbers, member i its single run."""
    sc = dataclasses.replace(tb.load_scenario("rig-table2"), duration=1.0)
    d = ADRC.defaults(sc.model)
    gains = [{"omega_c": d["omega_c"] * (0.7 + 0.1 * i), "b0": d["b0"] * (1.2 - 0.05 * i)}
             for i in range(8)]  # fmt: skip
    lanes = tb.simulate(sc, "adrc", gains, samples=0, trace=True, trace_every=25)
    scalar = tb.simulate(sc, "adrc", gains, samples=0, trace=True, trace_every=25, mode="scalar")
    cols = list(tb.METRICS)
    assert lanes.metrics[cols].to_numpy().tobytes() == scalar.metrics[cols].to_numpy().tobytes()
    assert lanes.final_state.tobytes() == scalar.final_state.tobytes()
    assert lanes.trace.tobytes() == scalar.trace.tobytes()
    single = tb.simulate_batch([lanes.members[5]])
    assert single.final_state[0].tobytes() == lanes.final_state[5].tobytes()


@pytest.mark.slow  # compiles adrc's fast lane kernel and both with the machine's code: minutes
def test_the_lane_kernels_give_the_scalar_kernels_numbers():
    """A block of 16 perturbed gain sets on rig-table2's single draw and a single-rod press
    cycle: exact lanes bit for bit the scalar kernel, fast mode within 1e-9."""
    rig = dataclasses.replace(tb.load_scenario("rig-table2"), duration=2.0)
    press = dataclasses.replace(tb.load_scenario("press-fit"), duration=2.0)
    for sc in (rig, press):
        d = ADRC.defaults(sc.model)
        gains = [{"omega_c": d["omega_c"] * (0.8 + 0.03 * i), "b0": d["b0"] * (1 + 0.1 * (i % 3))}
                 for i in range(16)]  # fmt: skip
        runs = {m: tb.simulate(sc, "adrc", gains, samples=0, mode=m) for m in ("scalar", "exact")}
        cols = ["rms", "max_abs", "u_rms", "u_demand_max_abs"]
        np.testing.assert_array_equal(runs["exact"].metrics[cols], runs["scalar"].metrics[cols])
        assert runs["exact"].final_state.tobytes() == runs["scalar"].final_state.tobytes()
        fast = tb.simulate(sc, "adrc", gains, samples=0, mode="fast")
        np.testing.assert_allclose(fast.metrics[cols], runs["scalar"].metrics[cols], rtol=1e-9)
        for i in (0, 7, 15):
            single = tb.simulate_batch([fast.members[i]], mode="fast")
            assert fast.final_state[i].tobytes() == single.final_state[0].tobytes()


# --- gains: checks, files, the search space ----------------------------------------------------


@pytest.mark.parametrize("bad", [0.0, -1.0])
@pytest.mark.parametrize("name", ["omega_c", "omega_o", "b0"])
def test_gains_must_be_positive(name, bad):
    with pytest.raises(GainError, match=f"gain '{name}' of adrc must be > 0"):
        ADRC.resolve({name: bad}, tb.PlantParams())
    with pytest.raises(GainError, match="must be finite"):
        ADRC.resolve({name: math.inf}, tb.PlantParams())


def test_the_packed_vector_is_the_gains_then_the_observer_gain():
    values = ADRC.resolve({}, tb.PlantParams())
    packed = ADRC.pack(values, 2e-4)
    assert ADRC.width() == packed.size == 7
    assert list(packed[:3]) == [values["omega_c"], values["omega_o"], values["b0"]]
    assert list(packed[3:]) == list(observer_gain(values["omega_o"], 2e-4))


def test_a_gains_file_holds_the_gains_alone_and_round_trips(tmp_path):
    """The observer gain L is derived from omega_o and dt when packed: never in a file."""
    gains = {"omega_c": 30.0, "omega_o": 200.0, "b0": 15.0}
    path = tmp_path / "adrc.toml"
    write_gains_file(path, "adrc", gains, {"note": "test"})
    assert "L1" not in path.read_text() and "derived" not in path.read_text()
    read = read_gains_file(path, "adrc")
    assert read.gains == gains
    ADRC.check_alone(read.gains)
    assert ADRC.resolve(read.gains, tb.PlantParams()) == gains


@pytest.mark.parametrize("alpha", [1.0, 0.5])
def test_the_defaults_are_a_point_of_the_search_space_and_it_round_trips(alpha):
    model = tb.PlantParams(area_ratio=alpha)
    space = search_space("adrc", model)
    defaults = ADRC.defaults(model)
    params = space.encode(defaults)
    assert space.contains(params)
    assert params["omega_c"] == defaults["omega_c"] and params["b0_factor"] == 1.0
    assert params["omega_o_ratio"] == pytest.approx(5.0, rel=1e-15)
    assert space.decode(params) == defaults  # bit for bit: tune enqueues them
    rng = np.random.default_rng(4)
    for _ in range(20):
        point = {n: float(rng.uniform(d.low, d.high)) for n, d in space.distributions.items()}
        gains = space.decode(point)
        ADRC.resolve(gains, model)
        back = space.encode(gains)
        assert back == pytest.approx(point, rel=1e-15)
        assert space.decode(back) == pytest.approx(gains, rel=1e-15)
