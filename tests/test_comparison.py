"""compare and plot_comparison on arbitrary sets of runs, including a funnel exit."""

import warnings

import numpy as np
import pytest

from bmppc_control import FunnelExitWarning, compare, paper_example, plot_comparison, simulate
from bmppc_control.analysis.comparison import COLUMNS
from bmppc_control.paper.example import CONTROLLERS

T = np.linspace(0.0, 12.0, 1201)


@pytest.fixture(scope="module")
def runs():
    sc, res = {}, {}
    for name in CONTROLLERS:
        sc[name] = paper_example(name)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FunnelExitWarning)
            res[name] = sc[name].simulate(T)
    return sc, res


def _trapz(t, y):
    return float(sum((t[k + 1] - t[k]) * (y[k + 1] + y[k]) / 2 for k in range(len(t) - 1)))


def test_compare_figures(runs):
    sc, res = runs
    table = compare(res, sc)
    assert [r["controller"] for r in table.rows] == list(CONTROLLERS)
    for name, resp in res.items():
        row = table[name]
        e = np.array([resp.outputs[resp.output_labels.index(f"e[{j}]")] for j in range(2)])
        u = np.array([resp.outputs[resp.output_labels.index(f"u[{j}]")] for j in range(2)])
        us = np.array([resp.outputs[resp.output_labels.index(f"usat[{j}]")] for j in range(2)])
        assert row["cost per call [us]"] > 0
        assert row["peak|u| commanded"] == pytest.approx(np.max(np.abs(u)), rel=1e-12)
        if name == "standard_ppc":
            continue
        assert row["IAE"] == pytest.approx(_trapz(resp.t, np.abs(e).sum(axis=0)), rel=1e-9)
        assert row["ISE"] == pytest.approx(_trapz(resp.t, (e**2).sum(axis=0)), rel=1e-9)
        assert row["int|u| commanded"] == pytest.approx(_trapz(resp.t, np.abs(u).sum(axis=0)),
                                                        rel=1e-9)
        assert row["int|usat|"] == pytest.approx(_trapz(resp.t, np.abs(us).sum(axis=0)),
                                                 rel=1e-9)
        assert row["int usat^2"] == pytest.approx(_trapz(resp.t, (us**2).sum(axis=0)), rel=1e-9)
        tv = sum(abs(us[j, k + 1] - us[j, k]) for j in range(2) for k in range(len(T) - 1))
        assert row["TV(usat)"] == pytest.approx(tv, rel=1e-9)
        # transient window [1 s, t*) and the settling instant, by hand on the grid
        emax = np.abs(e).max(axis=0)
        t_star = np.log(2.0 / (0.02 * 0.01))
        mid = (T >= 1.0) & (T < t_star)
        assert row["max|e| [1 s..t*)"] == pytest.approx(emax[mid].max(), rel=1e-12)
        last_out = max(k for k in range(len(T)) if emax[k] >= 0.01)
        assert row["settling time"] == pytest.approx(T[last_out + 1], rel=1e-12)
        sat = [float(np.any(np.abs(u[:, k] - us[:, k]) > 1e-12)) for k in range(len(T))]
        assert row["saturated time [s]"] == pytest.approx(_trapz(resp.t, np.array(sat)),
                                                          rel=1e-9)
        # the commanded effort of a static-gain baseline exceeds what the plant receives
        assert row["int|u| commanded"] >= row["int|usat|"] - 1e-9
    states = {n: table[n]["controller states"] for n in CONTROLLERS}
    # the derivative filters count: 2 per order per channel
    # the MPC keeps its input plan, m (N + 1) = 22 values
    assert states == {"bmppc": 1, "standard_ppc": 0, "refmod_ppc": 4, "lqr": 4, "lqi": 6,
                      "pid": 4, "mpc": 22}
    # the MPC never commands beyond ubar = 5; the static-gain LQR commands far beyond it
    assert table["mpc"]["peak|u| commanded"] <= 5.0 + 1e-9
    assert table["mpc"]["saturated time [s]"] == 0.0
    assert table["lqr"]["peak|u| commanded"] > 5.0
    assert table["standard_ppc"]["exit time"] == pytest.approx(0.3277, abs=1e-3)
    assert table["standard_ppc"]["own funnel held"] is False
    # a run that ended early fills no column that needs the horizon, and says so
    for col in ("IAE", "max|e| steady", "int|usat|", "settling time", "nominal funnel held"):
        assert table["standard_ppc"][col] is None
    assert table.horizon == pytest.approx(T[-1])
    row_text = next(line for line in str(table).splitlines() if line.startswith("standard_ppc"))
    assert row_text.count("ended") >= 9
    assert table["bmppc"]["own funnel held"] and table["refmod_ppc"]["own funnel held"]
    assert table["bmppc"]["own steady width"] < 0.005 < 0.01 < table["refmod_ppc"][
        "own steady width"]
    assert table["bmppc"]["max|e| steady"] < 0.005
    assert table["lqr"]["own funnel held"] is None
    text = str(table)
    assert all(n in text for n in CONTROLLERS) and all(c in text for c in COLUMNS)
    assert "<table>" in table._repr_html_()
    csv = table.to_csv()
    assert csv.splitlines()[0].split(",")[0] == "controller"
    assert len(csv.splitlines()) == 1 + len(CONTROLLERS)


def test_compare_without_scenarios_and_from_a_list(runs):
    _, res = runs
    table = compare([res["lqr"], res["pid"]])
    assert len(table) == 2
    assert table.rows[0]["controller states"] is None
    assert table.rows[0]["nominal funnel held"] is None  # no nominal funnel known
    with pytest.raises(ValueError, match="no matching run"):
        compare({"lqr": res["lqr"]}, {"pid": paper_example("pid")})
    with pytest.raises(TypeError, match="TimeResponseData"):
        compare({"x": 1.0})
    with pytest.raises(ValueError, match="empty"):
        compare({})


def test_plot_comparison_any_set_including_an_exit(runs):
    import matplotlib

    matplotlib.use("Agg")
    sc, res = runs
    fig = plot_comparison(res, sc, title="all")
    assert len(fig.axes) == 6 * len(CONTROLLERS)  # 6 rows for n = 2
    assert "funnel exit at t = 0.328 s" in fig.axes[1].get_title()
    # each panel keeps its own range: in the steady-state row the two PPC bands sit
    # inside the nominal funnel (+-1.15 rho_1 for both); every panel shows its own data
    lims = {name: fig.axes[len(CONTROLLERS) + c].get_ylim() for c, name in
            enumerate(CONTROLLERS)}
    assert lims["bmppc"] == pytest.approx(lims["refmod_ppc"])
    assert lims["bmppc"][1] < 0.02
    for name in ("lqr", "lqi", "pid", "mpc"):
        resp = res[name]
        e = np.abs(resp.outputs[[resp.output_labels.index(f"e[{j}]") for j in range(2)]])
        steady = e[:, resp.t >= np.log(2 / (0.02 * 0.01))]
        assert lims[name][1] >= steady.max() > 0
    fig2 = plot_comparison([res["lqr"]])
    assert len(fig2.axes) == 5
    # the overlay: every run on one log axis (with the nominal funnel) and the zoom
    fig3 = plot_comparison(res, sc, overlay=True)
    assert len(fig3.axes) == 6 * len(CONTROLLERS) + 2
    log_ax, zoom_ax = fig3.subfigs[0].axes
    assert log_ax.get_yscale() == "log" and len(log_ax.lines) == len(CONTROLLERS) + 1
    e_pid = np.abs(res["pid"].outputs[[res["pid"].output_labels.index(f"e[{j}]")
                                       for j in range(2)]]).max(axis=0)
    line = next(ln for ln in log_ax.lines if ln.get_label() == "pid")
    np.testing.assert_allclose(line.get_ydata(), np.maximum(e_pid, 1e-12))
    assert max(zoom_ax.lines[0].get_xdata()) <= 3.0
    assert "exit at 0.328 s" in "".join(ln.get_label() for ln in log_ax.lines)
    matplotlib.pyplot.close("all")


def test_compare_without_e_is_a_clear_error(runs):
    import control as ct

    _, res = runs
    r = res["bmppc"]
    keep = [k for k, s in enumerate(r.output_labels) if not s.startswith("e[")]
    bare = ct.TimeResponseData(r.t, r.y[keep], output_labels=[r.output_labels[k] for k in keep],
                               issiso=False)
    with pytest.raises(ValueError, match=r"results\['bare'\] has no outputs e\[j\]"):
        compare({"bare": bare})


def test_compare_takes_a_law_or_a_law_sigma_pair(runs):
    sc, res = runs
    by_scenario = compare({"bmppc": res["bmppc"]}, {"bmppc": sc["bmppc"]}, measure_cost=False)
    for entry in ((sc["bmppc"].law, sc["bmppc"].sigma), sc["bmppc"].law):
        row = compare({"bmppc": res["bmppc"]}, {"bmppc": entry}, measure_cost=False)["bmppc"]
        for col in ("own funnel held", "own steady width", "max|e| steady"):
            assert row[col] == by_scenario["bmppc"][col]
    assert row["controller states"] == 0         # the law alone: the generator not counted
    with pytest.raises(TypeError, match=r"scenarios\['bmppc'\] must be a Scenario"):
        compare({"bmppc": res["bmppc"]}, {"bmppc": "ppc"})


def test_compare_counts_a_plain_run_past_its_exit_as_not_held(runs):
    import control as ct

    sc, _ = runs
    std = sc["standard_ppc"]
    plain = ct.input_output_response(std.closed_loop, np.linspace(0, 1, 101), 0, np.r_[std.X0])
    assert plain.success
    row = compare({"plain": plain}, {"plain": std}, measure_cost=False)["plain"]
    assert row["own funnel held"] is False and 0.32 < row["exit time"] <= 0.33
    assert row["end time"] == 1.0


def test_each_panel_is_scaled_to_its_own_data(runs):
    """BM-PPC's steady-state band (< 0.005) and eta1*sigma stay readable beside a
    one-degree-of-freedom LQR's 0.15 (u = -K x + N yd, Bryson x1_max = 0.05)."""
    import matplotlib

    from bmppc_control import closed_loop, lqr_controller, paper_plant, saturation
    from bmppc_control.paper.example import paper_reference

    matplotlib.use("Agg")
    sc, res = runs
    plant = paper_plant()
    dc = lqr_controller(plant, np.diag([400.0, 400.0, 1.0, 1.0]), np.eye(2) / 25,
                        feedforward="dc")
    loop = closed_loop(plant, dc, saturation(5.0, m=2), None, reference=paper_reference)
    wide = {"bmppc": res["bmppc"], "lqr": simulate(loop, T, sc["bmppc"].X0),
            "standard_ppc": res["standard_ppc"]}
    fig = plot_comparison(wide, {k: sc[k] for k in ("bmppc", "standard_ppc")})
    axes = np.array(fig.axes).reshape(6, 3)
    lo, hi = axes[1, 0].get_ylim()                       # BM-PPC, steady-state errors
    assert hi - lo < 0.05 and lo < 0 < hi       # +-1.15 rho_1: the band fills the panel
    lo, hi = axes[4, 0].get_ylim()                       # BM-PPC, eta1*sigma in steady state
    assert -0.02 < lo < -0.005 and hi < 0.005
    lo, hi = axes[1, 1].get_ylim()                       # LQR's own, wider steady errors
    assert hi - lo > 0.2
    import matplotlib.pyplot as plt

    plt.close(fig)
