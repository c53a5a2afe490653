"""The reliability studies published in ``docs/scenarios.md``, as functions.

Each study is a reproducible function of its seed and sizes, so the numbers in
the docs are rerun by ``bmppc study ...`` (see :mod:`bmppc_control.paper.cli`) and a
smaller run of the same code appears in notebook 05.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._signals import param_key
from ..analysis.reports import output_band
from ..blocks.faults import sensor_noise
from ..blocks.saturation import saturation
from ..blocks.wiring import closed_loop
from ..design.sweep import SweepResult, sweep
from ..design.tune import Design
from .example import paper_example, paper_plant, paper_reference

#: What ``tune(paper_plant(), PAPER_X0, paper_reference, saturation(5.0, m=2), 0.01,
#: checks=paper_fault_checks())`` returns (tests/test_tune.py checks the two agree).
TUNED_PAPER = Design(k=(1.0, 1.0), c=(0.8, 20.0), rho_inf=(0.01, 0.2),
                     rho0=(2.0, 2.197224577336219), rate=1.8989724794296345, beta=10.0,
                     mu=4.1, gamma=0.0, uhat=20.0, m=2)

#: Parameter sets of the Monte Carlo study.
DESIGNS = ("paper", "tuned")
#: Groups of the Monte Carlo study: what is random in each.
GROUPS = {
    "initial state": "x1(0) = yd(0) + U(-1, 1), x2(0) = U(-0.5, 0.5) per channel",
    "+ plant uncertainty": "and each plant coefficient of paper_plant scaled by U(0.8, 1.2)",
    "+ noise 1e-6": "and N(0, 1e-6^2) noise on every measured state, held over 0.01 s",
    "+ noise 1e-5": "and N(0, 1e-5^2) noise on every measured state, held over 0.01 s",
}
#: Sensor-noise standard deviation per group.
NOISE = {"initial state": 0.0, "+ plant uncertainty": 0.0, "+ noise 1e-6": 1e-6,
         "+ noise 1e-5": 1e-5}
COEFFICIENTS = ("stiffness", "coupling", "cubic", "damping", "gain")
NOMINAL = {"stiffness": 2.0, "coupling": 1.0, "cubic": 1.0, "damping": 1.0, "gain": 1.0}


def design_blocks(design: str):
    """The law and sigma-generator of a named design ("paper" or "tuned")."""
    if design == "paper":
        sc = paper_example()
        return sc.law, sc.sigma
    if design == "tuned":
        return TUNED_PAPER.law(), TUNED_PAPER.sigma_generator()
    raise ValueError(f"design must be one of {list(DESIGNS)}, got {design!r}")


def monte_carlo_cases(runs_per_group: int, seed: int = 0) -> list[dict]:
    """The cases of :func:`monte_carlo`: every design meets the same random draws.

    Parameters
    ----------
    runs_per_group : int
        Draws per group (each design x group sees the same draws).
    seed : int, optional
        Seed of the draws.

    Returns
    -------
    list of dict
        Keys ``design``, ``group``, ``draw``, ``x0`` (4 values), the five
        plant coefficients, ``noise`` (std) and ``noise_seed``.
    """
    if isinstance(runs_per_group, bool) or not isinstance(runs_per_group, int) \
            or runs_per_group < 1:
        raise ValueError(f"runs_per_group must be a positive int, got {runs_per_group!r}")
    rng = np.random.default_rng(seed)
    yd0 = paper_reference(0.0)
    draws = []
    for _ in range(runs_per_group):
        x0 = np.concatenate([yd0 + rng.uniform(-1.0, 1.0, 2), rng.uniform(-0.5, 0.5, 2)])
        scale = rng.uniform(0.8, 1.2, len(COEFFICIENTS))
        draws.append((x0, scale, int(rng.integers(2**31))))
    cases = []
    for design in DESIGNS:
        for g, group in enumerate(GROUPS):
            for d, (x0, scale, noise_seed) in enumerate(draws):
                coeff = {c: NOMINAL[c] * (s if g >= 1 else 1.0)
                         for c, s in zip(COEFFICIENTS, scale, strict=True)}
                cases.append({"design": design, "group": group, "draw": d,
                              "x0": x0.tolist(), **coeff,
                              "noise": NOISE[group], "noise_seed": noise_seed})
    return cases


def build_case(case: dict):
    """``(closed loop, X0, params)`` of one Monte Carlo case (module level: picklable for
    sweep): the nominal :func:`~bmppc_control.paper.example.paper_plant`, whose drawn
    coefficients are the run's parameter overrides, so every case of a structure shares
    one compiled loop."""
    law, gen = design_blocks(case["design"])
    blocks = []
    if case["noise"] > 0:
        plant = paper_plant(output="xp")
        blocks = [sensor_noise(case["noise"], 2, 2, dt=0.01, seed=case["noise_seed"])]
    else:
        plant = paper_plant()
    loop = closed_loop(plant, law, saturation(5.0, m=2), gen, reference=paper_reference,
                       blocks=blocks)
    params = {param_key(plant.name, c): case[c] for c in COEFFICIENTS}
    return loop, np.array(case["x0"]), params


@dataclass
class MonteCarloTable:
    """Fraction of runs holding every funnel, per design and group.

    Attributes
    ----------
    rows : list of dict
        ``design``, ``group``, ``runs``, ``held``, ``fraction``,
        ``first_exit`` (earliest exit time or None) and ``median_band``:
        the median over holding runs of the steady-state max ``|e_j|`` (from
        t* with rho_1 <= 1.02 rho_{1,inf}; measured e when there is noise).
    """

    rows: list

    def __str__(self) -> str:
        lines = [f"{'design':<7} {'group':<20} {'held':>9} {'fraction':>8} {'first exit':>10}"
                 f" {'median steady |e|':>17}"]
        for r in self.rows:
            ex = "-" if r["first_exit"] is None else f"{r['first_exit']:.2f} s"
            band = "-" if r["median_band"] is None else f"{r['median_band']:.4f}"
            lines.append(f"{r['design']:<7} {r['group']:<20} {r['held']:>4}/{r['runs']:<4} "
                         f"{r['fraction']:>8.2f} {ex:>10} {band:>17}")
        return "\n".join(lines)


def monte_carlo(runs_per_group: int = 50, *, seed: int = 0, T: float = 20.0,
                n_jobs: int | None = None, progress: bool = False
                ) -> tuple[SweepResult, MonteCarloTable]:
    """The Monte Carlo robustness study of ``docs/scenarios.md``, through :func:`sweep`.

    Both designs ("paper": Section V's parameters; "tuned": :data:`TUNED_PAPER`)
    meet the same random draws in three groups (:data:`GROUPS`). Runs take
    the compiled path: a drawn plant differs from the nominal one only in its
    coefficients, which are the plant's parameters (:func:`build_case` passes
    them as the run's ``params``) and which the compiled loop reads at run
    time, so the study compiles two loops (without and with sensor noise),
    both built before the runs.

    Parameters
    ----------
    runs_per_group : int, optional
        Draws per group.
    seed : int, optional
        Seed of the draws (the noise seeds are drawn from it too).
    T : float, optional
        Horizon (s).
    n_jobs : int, optional
        Workers of :func:`sweep`.
    progress : bool, optional
        Show a progress bar.

    Returns
    -------
    (SweepResult, MonteCarloTable)
        The runs (case order as :func:`monte_carlo_cases`) and the table.
    """
    cases = monte_carlo_cases(runs_per_group, seed)
    # one case of each structure (with and without the noise block) is built first
    noisy = [c for c in cases if c["noise"] > 0][:1]
    res = sweep(build_case, cases, np.linspace(0.0, T, int(50 * T) + 1), n_jobs=n_jobs,
                progress=progress, max_wall_time=120.0, prebuild=cases[:1] + noisy)
    rows = []
    for design in DESIGNS:
        for group in GROUPS:
            sel = [r for r in res.rows
                   if r["case.design"] == design and r["case.group"] == group]
            held = [r for r in sel if r["held"]]
            exits = [r["exit_time"] for r in sel if r["exit_time"] is not None]
            bands = [r["steady_max_abs_e"] for r in held if r["steady_max_abs_e"] is not None]
            rows.append({"design": design, "group": group, "runs": len(sel),
                         "held": len(held), "fraction": len(held) / max(len(sel), 1),
                         "first_exit": min(exits) if exits else None,
                         "median_band": float(np.median(bands)) if bands else None})
    return res, MonteCarloTable(rows)


def fault_study(design: str = "paper", T: float = 20.0) -> list[dict]:
    """Each fault of :func:`~bmppc_control.paper.example.paper_fault_checks` under one design.

    Parameters
    ----------
    design : {"paper", "tuned"}, optional
    T : float, optional
        Horizon (s).

    Returns
    -------
    list of dict
        ``scenario``, ``held``, ``exit_time``, ``exit_step``, ``message``, and the
        output band max ``|e_j|`` on (4, 5) s before the fault.
    """
    from ..simulation import simulate
    from .example import paper_fault_checks

    law, gen = design_blocks(design)
    sat = saturation(5.0, m=2)
    t = np.linspace(0.0, T, int(100 * T) + 1)
    loops = {"nominal": closed_loop(paper_plant(), law, sat, gen, reference=paper_reference)}
    loops.update({name: chk(law, sat, gen) for name, chk in paper_fault_checks().items()})
    rows = []
    for name, loop in loops.items():
        resp = simulate(loop, t, paper_example().X0, on_exit="quiet")
        ex = resp.funnel_exit
        rows.append({"design": design, "scenario": name, "held": bool(resp.success),
                     "exit_time": None if ex is None else ex.time,
                     "exit_step": None if ex is None else ex.step, "message": resp.message,
                     "band_4_5": output_band(resp, 2, (4.0, 5.0))})
    return rows


def sampling_study(design: str = "paper", *, T: float = 20.0, dt_min: float = 1e-4,
                   dt_max: float = 1e-3, rel_tol: float = 0.02):
    """The largest safe sample period of a design on Section V (:func:`largest_safe_period`).

    Parameters
    ----------
    design : {"paper", "tuned"}, optional
    T : float, optional
        Horizon (s).
    dt_min, dt_max, rel_tol : float, optional
        Bracket and relative precision of the search.

    Returns
    -------
    PeriodSearch
    """
    from ..design.sampling import largest_safe_period

    return largest_safe_period(lambda dt: _sampled_design(design, dt),
                               np.linspace(0.0, T, int(100 * T) + 1), paper_example().X0,
                               dt_min=dt_min, dt_max=dt_max, rel_tol=rel_tol)


def _sampled_design(design: str, dt: float):
    from ..blocks.sampled import sampled_loop

    law, gen = design_blocks(design)
    return sampled_loop(paper_plant(), law, saturation(5.0, m=2), gen, paper_reference, dt=dt)


def robustness_study(controllers=None, **options):
    """:func:`~bmppc_control.analysis.robustness.robustness` of Section V's comparison.

    Every axis, the plant spread over :data:`NOMINAL`'s coefficients of
    :func:`~bmppc_control.paper.example.paper_plant` included, against
    :data:`~bmppc_control.paper.example.PAPER_SPEC`.

    Parameters
    ----------
    controllers : sequence of str or mapping of str to Scenario, optional
        Names of :func:`~bmppc_control.paper.example.comparison_scenarios`
        (default all of them), or scenarios.
    **options
        Passed to :func:`~bmppc_control.analysis.robustness.robustness`.

    Returns
    -------
    RobustnessTable
    """
    from ..analysis.robustness import AXES, robustness
    from .example import PAPER_SPEC, comparison_scenarios

    scenarios = dict(controllers) if isinstance(controllers, dict) else \
        comparison_scenarios(controllers)
    options = {"spec": PAPER_SPEC, "axes": tuple(AXES), "plant": paper_plant,
               "coefficients": NOMINAL, **options}
    return robustness(scenarios, **options)


__all__ = [
    "build_case", "COEFFICIENTS", "design_blocks", "DESIGNS", "fault_study", "GROUPS",
    "monte_carlo", "monte_carlo_cases", "MonteCarloTable", "NOISE", "NOMINAL",
    "robustness_study", "sampling_study", "TUNED_PAPER",
]
