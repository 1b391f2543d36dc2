"""The ``margins`` command: gain sets and a scenario in, the search run, its files written and
its table printed (:mod:`tunebench.margins.search`, :mod:`tunebench.margins.output`). Its page
(``--html``) is :mod:`tunebench.pages.margins`' (the command line writes it)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rich.console import Console

from tunebench.controllers import REGISTRY
from tunebench.controllers.gains import GainSet, read_gains_file
from tunebench.display import output_console, text
from tunebench.margins.axes import MarginError, scenario_axes
from tunebench.margins.output import notes, rich_table, write_outputs
from tunebench.margins.search import DEFAULT_LEVELS, MarginSearch, search_margins
from tunebench.model.scenario import load_scenario
from tunebench.outdir import check_replaceable

__all__ = ["DEFAULT_OUT", "gain_sets", "margins"]

DEFAULT_OUT = Path("out/margins")


def gain_sets(specs: Sequence[str | Path]) -> list[GainSet]:
    """Each spec a gains file, or a controller's name for its default (the paper's) gains."""
    sets = []
    for spec in specs:
        name = str(spec)
        if name in REGISTRY and not Path(name).exists():
            sets.append(GainSet(name, {}, "paper"))
        else:
            sets.append(read_gains_file(name))
    labels = [f"{gs.controller} ({gs.label})" for gs in sets]
    for i, gs in enumerate(sets):
        if labels.count(labels[i]) > 1 and gs.path:  # the same stem twice: name it by its path
            sets[i] = GainSet(gs.controller, gs.gains, text(gs.path), gs.provenance, gs.path)
    return sets


def margins(
    gains: Sequence[str | Path],
    scenario: str | Path,
    axes: Sequence[str] = (),
    *,
    share: float = 1.0,
    samples: int | None = None,
    sample_seed: int | None = None,
    levels: int = DEFAULT_LEVELS,
    out: Path = DEFAULT_OUT,
    plots: bool = True,
    console: Console | None = None,
) -> MarginSearch:
    """Read everything (bad input fails here, before simulating), search, write, print."""
    if not gains:
        raise MarginError("no gains file given")
    sets = gain_sets(gains)
    sc = load_scenario(scenario)
    chosen = scenario_axes(sc, axes)
    check_replaceable(out)
    if out.exists() and not out.is_dir():
        raise MarginError(f"--out {text(out)}: it is a file")
    search = search_margins(
        sets, sc, chosen, samples=samples, sample_seed=sample_seed, share=share, levels=levels
    )
    written = write_outputs(search, out, plots=plots)
    console = console or output_console()
    console.print(rich_table(search))
    for line in notes(search):
        console.print(line, markup=False, highlight=False)
    console.print(f"wrote {len(written)} files to {text(out)}", markup=False, highlight=False)
    return search
