"""The reliability studies behind docs/scenarios.md: their draws, table, plot and CLI."""

import csv

import numpy as np
import pytest

from bmppc_control import plot_monte_carlo
from bmppc_control.paper.cli import main
from bmppc_control.paper.example import paper_reference
from bmppc_control.paper.studies import (
    DESIGNS,
    GROUPS,
    NOISE,
    NOMINAL,
    MonteCarloTable,
    build_case,
    design_blocks,
    monte_carlo_cases,
)


def test_every_design_meets_the_same_draws():
    cases = monte_carlo_cases(3, seed=7)
    assert len(cases) == 3 * len(GROUPS) * len(DESIGNS)
    assert cases == monte_carlo_cases(3, seed=7) and cases != monte_carlo_cases(3, seed=8)
    by = {(c["design"], c["group"], c["draw"]): c for c in cases}
    for d in range(3):
        ref = by[("paper", "initial state", d)]
        x0 = np.array(ref["x0"])
        assert np.all(np.abs(x0[:2] - paper_reference(0.0)) <= 1.0)
        assert np.all(np.abs(x0[2:]) <= 0.5)
        assert all(ref[k] == v for k, v in NOMINAL.items())            # no uncertainty yet
        for design in DESIGNS:
            for group in GROUPS:
                c = by[(design, group, d)]
                assert c["x0"] == ref["x0"] and c["noise"] == NOISE[group]
                if group != "initial state":
                    ratios = [c[k] / v for k, v in NOMINAL.items()]
                    assert all(0.8 <= r <= 1.2 for r in ratios) and len(set(ratios)) > 1
    with pytest.raises(ValueError, match="runs_per_group"):
        monte_carlo_cases(0)


def test_cases_build_loops_with_noise_where_drawn():
    cases = monte_carlo_cases(1)
    quiet = next(c for c in cases if c["noise"] == 0)
    noisy = next(c for c in cases if c["noise"] > 0)
    loop, x0, params = build_case(quiet)
    assert "noise" not in [s.name for s in loop.syslist] and x0.shape == (4,)
    # the drawn coefficients are the run's overrides of the plant's parameters
    assert params == {f"plant.{c}": quiet[c] for c in NOMINAL}
    assert set(params) <= set(loop.params)
    loop, _, params = build_case(noisy)
    assert "noise" in [s.name for s in loop.syslist]
    assert params == {f"plant.{c}": noisy[c] for c in NOMINAL}
    with pytest.raises(ValueError, match="design must be one of"):
        design_blocks("fast")


def test_plot_monte_carlo():
    rows = [{"design": d, "group": g, "runs": 4, "held": k % 5, "fraction": (k % 5) / 4,
             "first_exit": None, "median_band": None}
            for k, (d, g) in enumerate((d, g) for d in DESIGNS for g in GROUPS)]
    fig = plot_monte_carlo(MonteCarloTable(rows))
    ax = fig.axes[0]
    assert len(ax.patches) == len(rows)
    assert sorted(p.get_height() for p in ax.patches) == sorted(r["fraction"] for r in rows)
    with pytest.raises(TypeError, match="MonteCarloTable"):
        plot_monte_carlo([1, 2])


@pytest.mark.slow
def test_study_command_writes_consistent_outputs(tmp_path, capsys):
    assert main(["study", "montecarlo", "--runs", "1", "--jobs", "1", "--out",
                 str(tmp_path)]) == 0
    text = (tmp_path / "montecarlo.txt").read_text()
    with open(tmp_path / "montecarlo.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(GROUPS) * len(DESIGNS)
    for design in DESIGNS:
        for group in GROUPS:
            held = sum(r["held"] == "True" for r in rows
                       if r["case.design"] == design and r["case.group"] == group)
            line = next(ln for ln in text.splitlines()
                        if ln.startswith(design) and f" {group} " in ln)
            assert f"{held}/1" in line
    assert (tmp_path / "montecarlo.png").read_bytes()[:4] == b"\x89PNG"
    assert "wrote" in capsys.readouterr().out
