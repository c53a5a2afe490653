"""Command line: ``bmppc paper --out DIR`` (also ``python -m bmppc_control``).

``bmppc compare`` runs the baselines side by side; ``bmppc study NAME`` reruns
one of the reliability studies published in ``docs/scenarios.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np


def _fmt(a) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in np.ravel(a)) + "]"


def run_paper(out: Path, final_time: float, points: int) -> int:
    """Simulate Section V, print the report and write ``out/paper.png``."""
    import matplotlib

    matplotlib.use("Agg")
    from ..analysis import constraint_report, theorem2_bounds
    from ..analysis.plotting import plot_response
    from ..analysis.reports import vector_signal
    from ..simulation import simulate
    from .example import paper_example

    sc = paper_example()
    print("Section V example: n = 2, m = 2, ubar = 5, yd = [sin t, cos t], "
          "rho_ij = 2 e^-t + 0.01")
    print("  parameters:", {k: (v.tolist() if hasattr(v, "tolist") else v)
                            for k, v in sc.closed_loop.params.items()})
    t = np.linspace(0.0, final_time, points)
    start = time.perf_counter()
    resp = simulate(sc.closed_loop, t, sc.X0)
    wall = time.perf_counter() - start
    print(f"simulated 0..{final_time:g} s in {wall:.2f} s wall; {resp.solver_stats}")
    print(f"success: {resp.success}" + (f" ({resp.message})" if resp.message else ""))
    rep = constraint_report(resp, sc.law, sc.sigma)
    print(rep)
    low = theorem2_bounds(sc.law, sc.sigma).lower
    print("paper's claims (Section V) vs this run:")
    print("  eta1*sigma in steady state: paper about [-0.007, -0.005]; here "
          + ", ".join(_fmt(r) for r in rep.steady_eta_sigma)
          + f" (Theorem 2 lower bound {_fmt(low)})")
    print(f"  modified steady-state bound rho1 + eta1*sigma: paper < 0.005; here max "
          f"{_fmt(rep.steady_bound)}")
    print(f"  steady-state |e_j|: paper < 0.005; here max {_fmt(rep.steady_max_abs_e)}")
    print(f"  signals bounded: max |x| = {np.max(np.abs(resp.x)):.4g}, "
          f"max |u| = {np.max(np.abs(vector_signal(resp, 'u', sc.law.m))):.4g}")
    out.mkdir(parents=True, exist_ok=True)
    fig = plot_response(resp, sc.law, sc.sigma,
                        title="BM-PPC on the Section V example (paper's Fig. (b))")
    path = out / "paper.png"
    fig.savefig(path, dpi=110)
    (out / "paper_report.txt").write_text(str(rep) + "\n")
    print(f"wrote {path} and {out / 'paper_report.txt'}")
    return 0 if (resp.success and rep.held) else 1


def run_compare(out: Path, final_time: float, points: int) -> int:
    """Run every controller of the comparison on Section V (each tuned by the protocol;
    BM-PPC also with the paper's design); write the table (text, CSV) and figures."""
    import matplotlib

    matplotlib.use("Agg")
    from ..analysis.comparison import compare
    from ..analysis.plotting import plot_comparison
    from .example import PAPER_SPEC, comparison_scenarios

    t = np.linspace(0.0, final_time, points)
    scenarios, results = comparison_scenarios(), {}
    for name, sc in scenarios.items():
        resp = sc.simulate(t, on_exit="quiet")
        results[name] = resp
        status = PAPER_SPEC.miss(resp) if final_time >= PAPER_SPEC.T else (
            "ok" if resp.success else resp.message)
        print(f"{name:>16}: {resp.solver_stats}; {status}")
    table = compare(results, scenarios)
    print()
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.txt").write_text(str(table) + "\n")
    table.to_csv(out / "compare.csv")
    pair = {"(a) reference modification (reconstructed)": results["refmod_ppc"],
            "(b) BM-PPC (this work)": results["bmppc"]}
    pair_sc = {"(a) reference modification (reconstructed)": scenarios["refmod_ppc"],
               "(b) BM-PPC (this work)": scenarios["bmppc"]}
    plot_comparison(pair, pair_sc, title="Section V comparison (the paper's Fig. of "
                    "comparative results)").savefig(out / "compare.png", dpi=100)
    plot_comparison(results, scenarios, title="Section V: all controllers",
                    overlay=True).savefig(out / "compare_all.png", dpi=80)
    print(f"\nwrote {out / 'compare.txt'}, {out / 'compare.csv'}, {out / 'compare.png'} "
          f"and {out / 'compare_all.png'}")
    return 0


#: Studies of ``bmppc study`` (docs/scenarios.md).
STUDIES = ("faults", "tune", "sampling", "montecarlo", "robustness")


def run_study(which: str, out: Path, runs: int, jobs: int | None) -> int:
    """Rerun one study of docs/scenarios.md; print its table and write it to `out`."""
    import matplotlib

    matplotlib.use("Agg")
    from . import studies

    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    if which == "faults":
        lines = []
        for design in studies.DESIGNS:
            for r in studies.fault_study(design):
                what = "holds" if r["held"] else \
                    f"exit at t = {r['exit_time']:.3f} s, step {r['exit_step']}"
                lines.append(f"{design:<6} {r['scenario']:<10} {what:<28} band on (4, 5) s: "
                             f"{r['band_4_5']:.4f}")
        text = "\n".join(lines)
    elif which == "tune":
        from ..blocks.saturation import saturation
        from ..design.tune import tune
        from .example import PAPER_X0, paper_fault_checks, paper_plant, paper_reference

        res = tune(paper_plant(), PAPER_X0, paper_reference, saturation(5.0, m=2), 0.01,
                   checks=paper_fault_checks())
        text = str(res) + "\nchosen: " + str({k: v for k, v in res.params.items()})
    elif which == "sampling":
        text = "\n".join(f"design {d!r}: {studies.sampling_study(d)}" for d in studies.DESIGNS)
    elif which == "robustness":
        import warnings

        with warnings.catch_warnings():
            warnings.filterwarnings(    # python-control's MPC solver notes, by message
                "ignore", "unable to solve optimal control problem", UserWarning)
            table = studies.robustness_study(progress=True)
        text = str(table)
        table.to_csv(out / "robustness.csv")
    else:
        from ..analysis.plotting import plot_monte_carlo

        res, table = studies.monte_carlo(runs, n_jobs=jobs)
        text = str(table)
        import csv

        with open(out / "montecarlo.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(res.rows[0]))
            writer.writeheader()
            writer.writerows(res.rows)
        plot_monte_carlo(table).savefig(out / "montecarlo.png", dpi=100)
    text += f"\n({which}: {time.perf_counter() - start:.0f} s wall)"
    print(text)
    (out / f"{which}.txt").write_text(text + "\n")
    print(f"wrote {out / (which + '.txt')}")
    return 0


def _output_dir(parser: argparse.ArgumentParser, out: Path) -> Path:
    """Create `out` (or check it) before any simulation runs, so a bad path costs nothing."""
    probe = out
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        parser.error(f"--out {out}: {probe} is a file, not a folder; give a folder path")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parser.error(f"--out {out}: cannot create the folder ({exc.strerror or exc})")
    if not os.access(out, os.W_OK):
        parser.error(f"--out {out}: the folder is not writable")
    return out


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``bmppc`` console script; Ctrl-C ends it with one line."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("bmppc: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(prog="bmppc", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("paper", help="simulate the paper's Section V example and plot it")
    c = sub.add_parser("compare", help="run BM-PPC and the baselines on Section V, side by side")
    for q in (p, c):
        q.add_argument("--out", type=Path, default=Path("out"),
                       help="output folder (default out/)")
        q.add_argument("--T", type=float, default=20.0, help="final time in s (default 20)")
        q.add_argument("--points", type=int, default=2001,
                       help="output time points (default 2001)")
    st = sub.add_parser("study", help="rerun a reliability study of docs/scenarios.md")
    st.add_argument("name", choices=STUDIES, help="which study")
    st.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out/)")
    st.add_argument("--runs", type=int, default=50,
                    help="Monte Carlo draws per group (default 50)")
    st.add_argument("--jobs", type=int, default=None, help="sweep workers (default: all CPUs)")
    args = parser.parse_args(argv)
    if args.command == "study":
        if args.runs < 1:
            parser.error("--runs must be >= 1")
        if args.jobs is not None and args.jobs == 0:
            parser.error("--jobs must be a nonzero number of workers (-1 for all CPUs)")
        return run_study(args.name, _output_dir(parser, args.out), args.runs, args.jobs)
    if not (np.isfinite(args.T) and 0 < args.T <= 10_000):
        parser.error(f"--T must be a final time in (0, 10000] s, got {args.T}")
    if args.points < 2 or args.points > 1_000_001:
        parser.error(f"--points must be between 2 and 1000001, got {args.points}")
    run = run_paper if args.command == "paper" else run_compare
    return run(_output_dir(parser, args.out), args.T, args.points)


if __name__ == "__main__":
    sys.exit(main())


__all__ = [
    "main", "run_compare", "run_paper", "run_study", "STUDIES",
]
