"""Pareto fronts: filtering, knee, --pick, hypervolume, front files, the dominance statement."""

from __future__ import annotations

import itertools
import math

import numpy as np
import optuna
import pandas as pd
import pytest
from optuna.trial import TrialState
from typer.testing import CliRunner

import tunebench as tb
from tunebench.cli import app
from tunebench.controllers.gains import read_gains_file
from tunebench.display import fixed3
from tunebench.tuning import fronts as F
from tunebench.tuning import pareto as P
from tunebench.tuning.loop import TuneError, search_space, tune_controller
from tunebench.tuning.objective import Objective

# --- non-dominated filtering against a brute-force check ---------------------------------------


def _brute_front(points: np.ndarray) -> np.ndarray:
    n = len(points)
    keep = np.zeros(n, dtype=bool)
    for i in range(n):
        dominated = any(
            all(points[j] <= points[i]) and any(points[j] < points[i]) for j in range(n) if j != i
        )
        duplicate = any((points[j] == points[i]).all() for j in range(i))
        keep[i] = not dominated and not duplicate
    return keep


@pytest.mark.parametrize("k", [2, 3])
@pytest.mark.parametrize("seed", range(4))
def test_non_dominated_equals_brute_force(k, seed):
    rng = np.random.default_rng(seed)
    # integers on a small grid: many ties and duplicate points, the hard cases
    points = rng.integers(0, 6, size=(60, k)).astype(float)
    assert (P.non_dominated(points) == _brute_front(points)).all()
    # and continuous log-normal points as objectives come out of a study
    points = np.exp(rng.normal(size=(150, k)))
    assert (P.non_dominated(points) == _brute_front(points)).all()


def test_non_dominated_small_cases():
    assert P.non_dominated(np.empty((0, 2))).tolist() == []
    assert P.non_dominated([[1.0, 2.0]]).tolist() == [True]
    assert P.non_dominated([[1, 2], [1, 2], [2, 1], [2, 2]]).tolist() == [True, False, True, False]
    assert P.non_dominated([[np.nan, 0.0], [1.0, 1.0]]).tolist() == [False, True]


# --- the knee on known points ------------------------------------------------------------------


def test_knee_two_objectives_known_points():
    # in log10 the extremes are (0, 3) and (3, 0) decades; (10, 10) sits 1 decade from each
    # axis, the farthest below the line; (100, 2) is below it too, but less far
    front = np.array([[1.0, 1000.0], [10.0, 10.0], [100.0, 2.0], [1000.0, 1.0]])
    assert P.knee(front) == 1
    # units do not matter (log scale, normalised): the same front in um and mV/s
    assert P.knee(front * [1e6, 1e3]) == 1
    # the row order does not matter
    assert P.knee(front[::-1]) == 2


def test_knee_straight_front_is_the_first_objective_extreme():
    front = np.array([[1.0, 1000.0], [10.0, 100.0], [100.0, 10.0], [1000.0, 1.0]])
    assert P.knee(front) == 0  # all on the line in log scale: the lowest error
    assert P.knee(front[::-1]) == 3
    assert P.knee([[5.0, 5.0]]) == 0
    # concave in log scale: every inner point lies above the line
    concave = np.array([[1.0, 1000.0], [500.0, 500.0], [1000.0, 1.0]])
    assert P.knee(concave) == 0


def test_knee_against_a_brute_force_distance_to_the_line():
    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    for seed in range(5):
        rng = np.random.default_rng(seed)
        u = rng.normal(size=300)  # a trade-off: error falls as effort rises, with scatter
        pts = np.exp(np.column_stack([3 * u, -3 * u]) + rng.normal(size=(300, 2)))
        front = pts[P.non_dominated(pts)]
        assert len(front) >= 5
        z = np.log10(front)
        z = (z - z.min(axis=0)) / (z.max(axis=0) - z.min(axis=0))
        a, b = z[np.argmin(z[:, 0])], z[np.argmin(z[:, 1])]
        # signed distance to the line through a and b, positive on the origin's side
        d = cross(b - a, z - a) / np.linalg.norm(b - a) * np.sign(cross(b - a, -a))
        assert d.max() > 0.01
        assert P.knee(front) == int(np.argmax(d))


def test_knee_three_objectives():
    # the three extremes span the plane z1 + z2 + z3 = 1 in normalised log scale; the knee
    # is the one point far below it
    front = np.array(
        [[1.0, 100.0, 100.0], [100.0, 1.0, 100.0], [100.0, 100.0, 1.0], [3.0, 3.0, 3.0],
         [10.0, 10.0, 5.0]]
    )  # fmt: skip
    assert P.knee(front) == 3
    # with a plane through the extremes that is not z1+z2+z3=1: extremes (0,1,1),(1,0,1),(1,1,0)
    # in normalised scale, i.e. the plane z1 + z2 + z3 = 2; a point at (0.5, 0.5, 0.6) lies
    # below it (sum 1.6) and a point at (0.1, 0.9, 0.8) lies below by less (sum 1.8)
    lo, hi = 1.0, 10.0
    d = lambda z: lo * (hi / lo) ** np.asarray(z)  # noqa: E731 (normalised -> raw)
    front = np.vstack([d([0, 1, 1]), d([1, 0, 1]), d([1, 1, 0]), d([0.1, 0.9, 0.8]),
                       d([0.5, 0.5, 0.6])])  # fmt: skip
    assert P.knee(front) == 4


# --- --pick ------------------------------------------------------------------------------------


def test_parse_pick_forms_and_errors():
    objs = ("rms", "u_tv", "sat_fraction")
    b = P.parse_pick(["u_tv<=2000", " sat_fraction < 1e-3 , rms<=1"], objs)
    assert [(x.metric, x.op, x.value) for x in b] == [
        ("u_tv", "<=", 2000.0),
        ("sat_fraction", "<", 1e-3),
        ("rms", "<=", 1.0),
    ]
    for text, words in [
        ("u_tv=<2000", "'u_tv=<2000': not a bound"),
        ("u_tv>=5", "'u_tv>=5': only upper bounds"),
        ("u_rms<=5", "'u_rms' is not an objective of this study (objectives: rms, u_tv"),
        ("u_tv<=abc", "'abc' is not a number"),
        ("u_tv<=nan", "the bound is NaN"),
        ("rms<=1,", "'': not a bound"),
    ]:
        with pytest.raises(P.PickError, match=r"^--pick ") as exc:
            P.parse_pick(text, objs)
        assert words in str(exc.value) and "\n" not in str(exc.value)


def test_pick_is_the_lowest_first_objective_within_the_bounds():
    rng = np.random.default_rng(5)
    pts = np.exp(rng.normal(size=(400, 3)))
    objs = ("rms", "u_tv", "sat_fraction")
    for limits in [(1.0, 2.0), (0.3, 5.0), (2.0, 0.5)]:
        bounds = P.parse_pick(f"u_tv<={limits[0]},sat_fraction<{limits[1]}", objs)
        ok = [i for i in range(len(pts)) if pts[i, 1] <= limits[0] and pts[i, 2] < limits[1]]
        assert P.pick(pts, objs, bounds) == min(ok, key=lambda i: pts[i, 0])
        # the point lies on the front: picking from the front alone gives the same point
        front = np.flatnonzero(P.non_dominated(pts))
        assert front[P.pick(pts[front], objs, bounds)] == P.pick(pts, objs, bounds)
    assert [str(b) for b in P.parse_pick("u_tv<=2000,rms<1e-05,u_tv<=3.4567891", objs)] == [
        "u_tv<=2000", "rms<1e-05", "u_tv<=3.4567891"]  # fmt: skip
    with pytest.raises(P.PickError, match=r"no point of the front is within it .*u_tv from"):
        P.pick(pts, objs, P.parse_pick("u_tv<=0", objs))


# --- hypervolume against counting unit cells ---------------------------------------------------


def _cells(points: np.ndarray, ref: np.ndarray) -> int:
    """The dominated volume of integer points below an integer reference, cell by cell."""
    count = 0
    for cell in itertools.product(*(range(int(r)) for r in ref)):
        corner = np.asarray(cell, dtype=float)  # the cell [c, c+1) is dominated when some
        if ((points <= corner).all(axis=1)).any():  # point is <= its lower corner
            count += 1
    return count


@pytest.mark.parametrize("k", [2, 3])
@pytest.mark.parametrize("seed", range(3))
def test_hypervolume_equals_cell_count(k, seed):
    rng = np.random.default_rng(seed)
    ref = np.full(k, 9.0)
    pts = rng.integers(0, 10, size=(25, k)).astype(float)  # some on or beyond the reference
    assert P.hypervolume(pts, ref) == _cells(pts, ref)
    front = pts[P.non_dominated(pts)]
    assert P.hypervolume(front, ref) == P.hypervolume(pts, ref)  # dominated points add nothing


def test_hypervolume_simple():
    assert P.hypervolume([[1.0, 1.0]], [2.0, 3.0]) == 2.0
    assert P.hypervolume([[3.0, 1.0]], [2.0, 3.0]) == 0.0
    assert P.hypervolume(np.empty((0, 2)), [1.0, 1.0]) == 0.0
    assert P.hypervolume([[0.0, 0.0, 0.0]], [1.0, 2.0, 3.0]) == 6.0


# --- front files -------------------------------------------------------------------------------


def _table() -> pd.DataFrame:
    values = np.array([[1e-5, 3000.0], [2e-5 + 1e-21, 800.0], [math.pi * 1e-4, 12.5]])
    gains = [{"k1": 1.0 / 3.0, "gamma": [0.1, 1e-25, 3.0, 4.0]}] * 3
    return F.front_table("abca", ("rms", "u_tv"), [7, 3, 12], values, gains)


def test_front_file_round_trips(tmp_path):
    table = _table()
    path = tmp_path / "abca-pareto.csv"
    F.write_front(path, table)
    front = F.read_front(path)
    assert front.controller == "abca" and front.objectives == ("rms", "u_tv")
    assert front.gain_columns == ["k1", "gamma[0]", "gamma[1]", "gamma[2]", "gamma[3]"]
    pd.testing.assert_frame_equal(front.table, table, check_exact=True)
    assert front.table["trial"].tolist() == [7, 3, 12]  # sorted by the first objective
    assert not list(tmp_path.glob(".*tmp"))  # atomic: no temporary left


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "not a CSV front file"),
        ("trial,controller,rms,u_tv\n1,pid,1,2\n", "column 1 must be 'controller'"),
        ("controller,trial,rms,kp\npid,1,1,2\n", "needs 2 or 3 objective columns"),
        ("controller,trial,rms,u_tv\n", "the front has no rows"),
        ("controller,trial,rms,u_tv\npid,1,1,x\n", "column 'u_tv' row 1: 'x' is not a finite"),
        ("controller,trial,rms,u_tv\npid,1,1,2\npid,2,-1,3\n", "column 'rms' row 2"),
        ("controller,trial,rms,u_tv\npid,1.5,1,2\n", "column 'trial' row 1"),
        ("controller,trial,rms,u_tv,kp\npid,1,1,2,inf\n", "column 'kp' row 1"),
        ("controller,trial,rms,u_tv\npid,1,1,2\nabca,2,2,1\n", "column 'controller' must name"),
        ("controller,trial,rms,u_tv\npid,1,1,2\npid,2,2,3\n", "row 2 (trial 2) is dominated"),
        ('controller,trial,rms,u_tv\npid,1,"1,2\n', "not a CSV front file"),
    ],
)
def test_bad_front_files_are_one_line_naming_file_and_column(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(F.FrontFileError) as exc:
        F.read_front(path)
    assert str(exc.value).startswith(f"{path}: ") and message in str(exc.value)
    assert "\n" not in str(exc.value)
    with pytest.raises(F.FrontFileError, match="no such front file"):
        F.read_front(tmp_path / "missing.csv")


# --- the dominance statement on synthetic fronts -----------------------------------------------


def _line(err0: float, slope: float, efforts: np.ndarray) -> np.ndarray:
    """A straight front in log-log: error = err0 * effort^-slope."""
    return np.column_stack([err0 * efforts**-slope, efforts])


def test_a_front_three_times_lower_dominates_everywhere():
    efforts = np.logspace(1, 4, 7)
    a = _line(1.0, 1.0, efforts)
    b = a * [3.0, 1.0]
    c = a * [10.0, 2.0]
    d = P.dominance([b, a, c], ["bsmca", "abca", "pid"], ["rms", "u_tv"])
    # abca is lowest at every effort from its cheapest point on
    assert [s.leader for s in d.stretches] == ["abca"]
    (s,) = d.stretches
    assert (s.low, s.high) == (10.0, c[:, 1].max())
    assert s.runner_up == "bsmca" and s.ratio == pytest.approx(3.0) and s.ratio_min == 3.0
    assert d.dominated_by == {"bsmca": ("abca",), "abca": (), "pid": ("bsmca", "abca")}
    assert d.dominated_everywhere == ("bsmca", "pid")
    assert "at u_tv 10–2e+04 V/s: abca reaches 3× lower rms than bsmca" in d.lines
    assert "pid's front is dominated everywhere by bsmca, abca's" in d.lines
    hv = d.hypervolume
    assert hv["abca"] > hv["bsmca"] > hv["pid"] > 0


def test_crossing_fronts_split_the_effort_axis():
    # A: error 1e-3 at effort 10 falling slowly; B: needs effort 100 but falls fast, and
    # crosses A at effort 1000 (both 1e-4 there: 1e-3 * (1000/10)^-0.5 = 1e-1 * 1000^-1)
    efforts = np.logspace(1, 5, 41)
    a = _line(1e-3 * 10**0.5, 0.5, efforts)
    b = _line(1e-1, 1.0, efforts[efforts >= 100])
    d = P.dominance([a, b], ["A", "B"], ["rms", "u_tv"])
    leaders = [(s.leader, s.runner_up) for s in d.stretches]
    assert leaders[0] == ("A", None)  # below effort 100 only A has a point
    assert d.stretches[0].high < 100 <= d.stretches[1].low
    # the fronts tie at effort 1000; B's next point, at 10^3.1, is the first below A's steps
    assert leaders[1] == ("A", "B") and 1000 <= d.stretches[1].high < 10**3.1
    step = 10 ** (4 / (P.GRID_POINTS - 1))  # the grid's resolution
    assert leaders[2:] == [("B", "A")] and 10**3.1 <= d.stretches[2].low < 10**3.1 * step
    assert d.stretches[-1].high == 1e5
    # at the largest effort A's error is 1e-3*10^0.5*1e5^-0.5 = 1e-5, B's 1e-6: 10x
    assert d.stretches[-1].ratio_max == pytest.approx(10.0)
    assert d.dominated_everywhere == ()
    assert d.lines[0].startswith("at u_tv 10–") and "only A has a point" in d.lines[0]


def test_shared_reference_point_and_hypervolume_in_decades():
    a = np.array([[1e-4, 10.0], [1e-6, 1000.0]])
    b = np.array([[1e-3, 100.0]])
    d = P.dominance([a, b], ["a", "b"], ["rms", "u_tv"])
    # worst: rms 1e-3 (-3 decades), u_tv 1000 (3 decades); ranges 3 and 2 decades
    assert d.reference == pytest.approx((-3 + 0.3, 3 + 0.2))
    assert d.hypervolume["b"] == pytest.approx(0.3 * 1.2)
    assert d.hypervolume["a"] == pytest.approx(P.hypervolume(np.log10(a), d.reference))


def test_plot_fronts_writes_a_png(tmp_path):
    a = _line(1.0, 1.0, np.logspace(1, 3, 5))
    path = tmp_path / "fronts.png"
    F.plot_fronts(path, [a, a * 2], ["x", "y"], ["rms", "u_tv"], [("paper", 50.0, 0.1)], [2, 0])
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- multi-objective tune ----------------------------------------------------------------------


runner = CliRunner()
# the provenance keys that name the run (its time, its process), not what it computed
RUN_KEYS = {"date", "run", "worker", "storage", "storage_note", "study"}


def _journal(path) -> optuna.storages.JournalStorage:
    return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))


def _tune(short_files, tmp_path, name, **kw):
    kw.setdefault("trials", 24)
    kw.setdefault("batch", 8)
    kw.setdefault("seed", 3)
    kw.setdefault("storage", f"journal:{tmp_path / name}.log")
    return tune_controller(
        kw.pop("controller", "pid"),
        scenarios=short_files,
        out=tmp_path / f"{name}.toml",
        **kw,
    )


def test_a_multi_objective_study_on_sqlite_is_the_one_on_a_journal(short_files, tmp_path):
    """An RDB storage keeps every objective value of a trial: the same run on SQLite and on a
    journal file stores the same trials and writes the same front."""
    kw = {"objectives": ["rms", "u_tv"], "trials": 16, "batch": 8}
    _tune(short_files, tmp_path, "j", **kw)
    _tune(short_files, tmp_path, "q", storage=f"sqlite:///{tmp_path / 'q.db'}", **kw)
    name = "pid-rms+u_tv-mean-short-sine+short-step"
    tj = optuna.load_study(study_name=name, storage=_journal(tmp_path / "j.log")).trials
    tq = optuna.load_study(study_name=name, storage=f"sqlite:///{tmp_path / 'q.db'}").trials
    assert len(tq) == 16 and all(len(t.values) == 2 for t in tq if t.values is not None)
    assert [_comparable(t) for t in tj] == [_comparable(t) for t in tq]
    front_j = (tmp_path / "j-pareto.csv").read_text().splitlines()[1:]
    front_q = (tmp_path / "q-pareto.csv").read_text().splitlines()[1:]
    assert front_j == front_q and front_j


def _comparable(trial: optuna.trial.FrozenTrial):
    attrs = {k: v for k, v in trial.user_attrs.items() if k not in ("run", "worker")}
    return trial.number, trial.state, trial.params, trial.values, attrs, trial.constraints


def test_one_objective_is_the_single_objective_tune_bit_for_bit(short_files, tmp_path):
    """--objective rms alone is --metric rms: same study, same trials, same gains file."""
    a = _tune(short_files, tmp_path, "a", controller="abca", trials=12, batch=4)
    b = _tune(short_files, tmp_path, "b", controller="abca", trials=12, batch=4, objectives=["rms"])
    assert a.study == b.study == "abca-rms-mean-short-sine+short-step"
    assert a.objective.describe() == b.objective.describe()
    ta = optuna.load_study(study_name=a.study, storage=_journal(tmp_path / "a.log")).trials
    tb_ = optuna.load_study(study_name=b.study, storage=_journal(tmp_path / "b.log")).trials
    assert len(ta) == 12 and [_comparable(t) for t in ta] == [_comparable(t) for t in tb_]
    assert (a.best_number, a.best_value, a.best_gains) == (
        b.best_number,
        b.best_value,
        b.best_gains,
    )
    fa, fb = read_gains_file(tmp_path / "a.toml"), read_gains_file(tmp_path / "b.toml")
    assert fa.gains == fb.gains
    strip = lambda p: {k: v for k, v in p.items() if k not in RUN_KEYS}  # noqa: E731
    assert strip(fa.provenance) == strip(fb.provenance)
    assert "objectives" not in fa.provenance and "picked" not in fa.provenance
    assert not list(tmp_path.glob("*.csv"))  # no front for one objective


def _feasible_values(log, study):
    trials = optuna.load_study(study_name=study, storage=_journal(log)).trials
    done = [t for t in trials if t.state == TrialState.COMPLETE]
    return [t for t in done if not any(v > 0 for v in t.constraints.values())], trials


@pytest.mark.parametrize("sampler", ["tpe", "nsga2"])
def test_two_objectives_write_the_front_and_the_knee(short_files, tmp_path, sampler):
    # a tight input limit makes some trials infeasible: they must stay off the front
    r = _tune(short_files, tmp_path, sampler, sampler=sampler, objectives=["rms", "u_tv"],
              u_limit=3.0)  # fmt: skip
    assert r.study == "pid-rms+u_tv-mean-short-sine+short-step-u3V"
    feasible, trials = _feasible_values(tmp_path / f"{sampler}.log", r.study)
    assert len(trials) == 24 and len(feasible) < 24  # some over the limit
    values = np.array([t.values for t in feasible])
    mask = _brute_front(values)
    on = sorted(t.number for t, m in zip(feasible, mask, strict=True) if m)
    front = F.read_front(tmp_path / f"{sampler}-pareto.csv")
    assert sorted(front.table["trial"]) == on and front.objectives == ("rms", "u_tv")
    by_number = {t.number: t for t in feasible}
    for _, row in front.table.iterrows():
        t = by_number[int(row["trial"])]
        assert (row["rms"], row["u_tv"]) == tuple(t.values)
        assert row["kp"] == search_space("pid").decode(t.params)["kp"]
    # the gains file holds the knee of that front, and its provenance says so
    k = int(front.table["trial"].iloc[P.knee(front.points)])
    gs = read_gains_file(tmp_path / f"{sampler}.toml", "pid")
    assert r.best_number == k == gs.provenance["trial"]
    assert gs.gains == search_space("pid").decode(by_number[k].params)
    prov = gs.provenance
    assert prov["objectives"] == ["rms", "u_tv"] and prov["picked"].startswith("knee of the")
    assert prov["objective_values"] == dict(zip(("rms", "u_tv"), by_number[k].values, strict=True))
    assert prov["pareto"] == str(tmp_path / f"{sampler}-pareto.csv") and prov["sampler"] in (
        sampler, "none (the paper's gains)")  # fmt: skip
    # the file's gains simulate to the recorded objectives
    obj = Objective("pid", tuple(tb.load_scenario(s) for s in short_files),
                    objectives=("rms", "u_tv"), u_limit=3.0)  # fmt: skip
    assert obj.evaluate([gs.gains])[0].values == tuple(by_number[k].values)
    assert front.meta["study"] == r.study and front.meta["scenario_files"] == short_files


def test_a_front_names_scenario_files_under_the_working_directory_relatively(
    short_files, tmp_path, monkeypatch
):
    """A front committed from a repository names scenarios/..., not the machine's absolute
    path (results/pareto/*.csv named another worktree's files); files elsewhere stay as given."""
    monkeypatch.chdir(tmp_path)
    _tune(short_files, tmp_path, "rel", objectives=["rms", "u_tv"], trials=8)
    front = F.read_front(tmp_path / "rel-pareto.csv")
    assert front.meta["scenario_files"] == ["short-sine.toml", "short-step.toml"]
    other = tmp_path / "elsewhere"
    other.mkdir()
    monkeypatch.chdir(other)
    _tune(short_files, tmp_path, "abs", objectives=["rms", "u_tv"], trials=8)
    assert F.read_front(tmp_path / "abs-pareto.csv").meta["scenario_files"] == short_files


def test_pick_is_the_lowest_error_within_the_bound(short_files, tmp_path):
    r = _tune(short_files, tmp_path, "k", objectives=["rms", "u_tv"])
    front = F.read_front(tmp_path / "k-pareto.csv")
    limit = float(np.median(front.table["u_tv"]))
    p = _tune(short_files, tmp_path, "k", objectives=["rms", "u_tv"], pick=[f"u_tv<={limit}"])
    assert p.new_trials == 0 and p.study == r.study  # the same study, nothing new to run
    feasible, _ = _feasible_values(tmp_path / "k.log", r.study)
    ok = [t for t in feasible if t.values[1] <= limit]
    want = min(ok, key=lambda t: t.values[0])
    assert p.best_number == want.number
    prov = read_gains_file(tmp_path / "k.toml").provenance  # replaced: same study, new pick
    assert prov["trial"] == want.number
    assert prov["picked"].startswith(f"lowest rms with u_tv<={limit!r} of the")


def test_studies_lists_a_multi_objective_study(short_files, tmp_path):
    r = _tune(short_files, tmp_path, "ls", objectives=["rms", "u_tv"], trials=8)
    url = f"journal:{tmp_path / 'ls.log'}"
    listed = runner.invoke(app, ["studies", "--storage", url])
    assert listed.exit_code == 0, listed.output
    assert r.study in listed.stdout and "rms + u_tv (mean)" in listed.stdout
    shown = runner.invoke(app, ["studies", "show", r.study, "--storage", url, "--csv",
                                str(tmp_path / "t.csv")])  # fmt: skip
    assert shown.exit_code == 0, shown.output
    table = pd.read_csv(tmp_path / "t.csv")
    assert {"values_0", "values_1"} <= set(table.columns) and len(table) == 8


def test_three_objectives(short_files, tmp_path):
    r = _tune(short_files, tmp_path, "three", objectives=["max_abs", "u_tv", "u_rms"], trials=16)
    front = F.read_front(tmp_path / "three-pareto.csv")
    assert front.objectives == ("max_abs", "u_tv", "u_rms") and len(r.best_values) == 3
    assert r.best_number == int(front.table["trial"].iloc[P.knee(front.points)])


def test_the_objectives_are_part_of_the_study_identity(short_files, tmp_path):
    _tune(short_files, tmp_path, "id", objectives=["rms", "u_tv"], trials=8, study="s")
    with pytest.raises(TuneError, match="optimises"):
        _tune(short_files, tmp_path, "id", objectives=["rms", "u_rms"], trials=8, study="s")
    with pytest.raises(TuneError, match="not a single-objective"):
        _tune(short_files, tmp_path, "id", trials=8, study="s")
    with pytest.raises(TuneError, match="not a 3-objective"):
        _tune(short_files, tmp_path, "id", objectives=["rms", "u_tv", "u_rms"], trials=8, study="s")


MULTI_BAD = [
    (["--objective", "u_tv", "--objective", "rms"], "the first objective is the error"),
    (["--objective", "rms", "--objective", "rms"], "a metric repeats"),
    (["--objective", "rms", "--objective", "u_tv", "--objective", "u_rms", "--objective", "iae"],
     "2 or 3 objectives, got 4"),
    (["--objective", "rms", "--objective", "volts"], "unknown metric 'volts'"),
    (["--pick", "u_tv<=3"], "--pick and --pareto need two or three --objective"),
    (["--objective", "rms", "--objective", "u_tv", "--pick", "u_tv>>3"], "'u_tv>>3': not a bound"),
    (["--objective", "rms", "--objective", "u_tv", "--pick", "kp<=3"], "'kp' is not an objective"),
    (["--objective", "rms", "--objective", "u_tv", "--pareto", "."], "--pareto . is a folder"),
    (["--objective", "rms", "--objective", "u_tv", "--sampler", "cmaes"], "cmaes minimises one"),
]  # fmt: skip


@pytest.mark.parametrize(("args", "message"), MULTI_BAD)
def test_bad_multi_objective_input_is_one_line(args, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["tune", "pid", "--storage", "journal:j.log", *args])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert not (tmp_path / "results").exists() and not (tmp_path / "j.log").exists()
    assert not (tmp_path / "x.db").exists()


# --- tunebench front ---------------------------------------------------------------------------


def _front_file(path, controller, values, meta=None):
    gains = [{"kp": 1.0, "ki": 2.0, "kd": 3.0}] * len(values)
    table = F.front_table(controller, ("rms", "u_tv"), range(len(values)), values, gains)
    F.write_front(path, table, meta)
    return path


def test_front_command_states_dominance_and_draws(tmp_path):
    efforts = np.logspace(1, 3, 5)
    a = _front_file(tmp_path / "abca-pareto.csv", "abca", _line(1e-3, 1.0, efforts))
    b = _front_file(tmp_path / "pid-pareto.csv", "pid", _line(4e-3, 1.0, efforts))
    png = tmp_path / "fig" / "fronts.png"
    result = runner.invoke(app, ["front", str(a), str(b), "--png", str(png)])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "at u_tv 10–1000 V/s: abca reaches 4× lower rms than pid" in out
    assert "pid's front is dominated everywhere by abca's" in out
    assert "hypervolume (log10 rms, log10 u_tv; reference" in out
    assert "abca (5 points)" in out and "knee" in out
    assert png.read_bytes()[:4] == b"\x89PNG"
    # one front alone: its table, no comparison
    one = runner.invoke(app, ["front", str(a)])
    assert one.exit_code == 0 and "dominated" not in one.stdout and "abca (5 points)" in one.stdout


def test_front_command_marks_paper_and_gains_points(short_files, tmp_path):
    r = _tune(short_files, tmp_path, "m", objectives=["rms", "u_tv"], trials=16)
    result = runner.invoke(app, ["front", r.pareto, "--paper", "--gains", str(tmp_path / "m.toml")])
    assert result.exit_code == 0, result.output
    assert "pid paper gains, on pid's scenarios" in result.stdout
    assert "m, on pid's scenarios" in result.stdout
    # the paper's point is the paper's gains simulated on the front's scenarios
    obj = Objective("pid", tuple(tb.load_scenario(s) for s in short_files),
                    objectives=("rms", "u_tv"))  # fmt: skip
    paper = obj.evaluate([tb.get_controller("pid").defaults(tb.PlantParams())])[0].values
    row = next(line for line in result.stdout.splitlines() if "pid paper gains" in line)
    assert row.split()[-2:] == [fixed3(1e6 * paper[0]), fixed3(paper[1])]  # µm, V/s


def test_each_mark_is_simulated_under_its_own_controllers_front(short_files, tmp_path):
    """Two fronts recording different limits: the paper's PID is judged by the PID front's
    (a generous |u| limit, every loop may lose tracking), not the first front's (0.001 V),
    and each label names the limit its point breaks."""
    where = {"scenarios": ["short-sine"], "scenario_files": [short_files[0]]}
    tight = {**where, "objective_args": {"u_limit": 1e-3, "aggregate": "mean"}}
    loose = {**where, "objective_args": {"u_limit": 1e6, "max_fail_rate": 1.0}}
    a = _front_file(tmp_path / "abca-pareto.csv", "abca", [[1.0, 2.0]], tight)
    b = _front_file(tmp_path / "pid-pareto.csv", "pid", [[2.0, 1.0]], loose)
    marks = {m.label.split(" (")[0]: m for m in F.mark_points(F.load_fronts([a, b]), paper=True)}
    sc = (tb.load_scenario(short_files[0]),)
    for name, args in (("abca", tight), ("pid", loose)):
        obj = Objective(name, sc, objectives=("rms", "u_tv"), **args["objective_args"])
        ev = obj.evaluate([tb.get_controller(name).defaults(sc[0].model)])[0]
        assert marks[f"{name} paper gains"].values == ev.values
    assert marks["abca paper gains"].label == "abca paper gains (over the limits: |u_demand|)"
    assert marks["pid paper gains"].label == "pid paper gains"  # under the first's: over
    strict = Objective("pid", sc, objectives=("rms", "u_tv"), **tight["objective_args"])
    assert not strict.evaluate([tb.get_controller("pid").defaults(sc[0].model)])[0].feasible


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: [str(d / "none.csv")], "none.csv: no such front file"),
        (lambda d: [str(_front_file(d / "x.csv", "pid", [[1.0, 2.0]])),
                    str(d / "bad.csv")], "bad.csv: column 1 must be 'controller'"),
        (lambda d: [str(_front_file(d / "x.csv", "pid", [[1.0, 2.0]])), "--paper"],
         "x.csv: line 1 records no scenarios"),
    ],
)  # fmt: skip
def test_front_command_bad_input_is_one_line(tmp_path, make, message):
    (tmp_path / "bad.csv").write_text("trial,rms\n1,2\n", encoding="utf-8")
    result = runner.invoke(app, ["front", *make(tmp_path)])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


def test_fronts_of_other_objectives_are_refused(tmp_path):
    a = _front_file(tmp_path / "a.csv", "pid", [[1.0, 2.0]])
    table = F.front_table("abca", ("rms", "u_rms"), [0], [[1.0, 2.0]], [{"k1": 1.0}])
    F.write_front(tmp_path / "b.csv", table)
    with pytest.raises(F.FrontFileError, match="objectives rms, u_rms differ from"):
        F.load_fronts([a, tmp_path / "b.csv"])
    # the same controller twice: labelled by file name
    c = _front_file(tmp_path / "c.csv", "pid", [[2.0, 1.0]])
    assert [f.label for f in F.load_fronts([a, c])] == ["a", "c"]


def test_dominance_of_three_objective_fronts():
    rng = np.random.default_rng(11)
    a = np.exp(rng.normal(size=(80, 3)))
    a = a[P.non_dominated(a)]
    b = a * [2.0, 1.0, 1.0]  # twice the error at the same efforts
    d = P.dominance([a, b], ["a", "b"], ["rms", "u_tv", "u_rms"])
    assert d.dominated_by == {"a": (), "b": ("a",)}
    assert all(s.leader == "a" and s.ratio == pytest.approx(2.0) for s in d.stretches)
    ref = np.asarray(d.reference)
    assert d.hypervolume["a"] == pytest.approx(P.hypervolume(np.log10(a), ref))
    # b is a shifted by log10(2) in the first objective: its volume is smaller by that slab
    assert d.hypervolume["b"] < d.hypervolume["a"]


def test_monte_carlo_objectives_and_marks_on_the_same_loops(spread, tmp_path):
    """With samples, every objective is aggregated over the same scenario x sample loops, and
    front --paper simulates the paper's point on those loops too."""
    r = tune_controller(
        "pid", scenarios=[spread.source], objectives=["rms", "u_tv"], samples=2, aggregate="p90",
        trials=8, batch=8, seed=1, storage=f"journal:{tmp_path / 'mc.log'}",
        out=tmp_path / "mc.toml",
    )  # fmt: skip
    assert r.objective.n_loops == 2 and "mc2" in r.study
    front = F.read_front(r.pareto)
    obj = Objective("pid", (spread,), aggregate="p90", objectives=("rms", "u_tv"), samples=2)
    gains = read_gains_file(tmp_path / "mc.toml").gains
    assert obj.evaluate([gains])[0].values == tuple(
        front.table.loc[front.table["trial"] == r.best_number, ["rms", "u_tv"]].iloc[0]
    )
    (mark,) = F.mark_points([front], paper=True)
    paper = obj.evaluate([tb.get_controller("pid").defaults(spread.model)])[0]
    assert mark.values == paper.values and mark.label.startswith("pid paper gains")
