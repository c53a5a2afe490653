"""What simulate returns works with python-control's own result tools."""


import matplotlib
import numpy as np
import pytest

from bmppc_control import FunnelExitWarning, closed_loop, paper_example, simulate
from bmppc_control.blocks.sampled import sampled_loop
from bmppc_control.simulation import SUCCESS_MESSAGE
from bmppc_control.simulation.sampled import simulate_sampled

matplotlib.use("Agg")


def test_resp_plot_draws_a_loop_without_inputs():
    import matplotlib.pyplot as plt

    sc = paper_example()
    resp = simulate(sc.closed_loop, np.linspace(0, 1, 101), sc.X0)
    cplt = resp.plot()
    lines = [ln for ax in np.ravel(cplt.axes) for ln in ax.get_lines()]
    assert len(lines) == len(resp.output_labels)
    assert np.ravel(cplt.axes).size == len(resp.output_labels)   # no empty input axes
    plt.close("all")


def test_resp_plot_draws_a_loop_with_inputs():
    import matplotlib.pyplot as plt

    sc = paper_example()
    loop = closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma)
    resp = simulate(loop, [0.0, 0.5, 1.0], np.append(sc.X0, 0.0), inputs=[0.0, 1.0])
    cplt = resp.plot()
    assert np.ravel(cplt.axes).size == len(resp.output_labels) + 2
    plt.close("all")


def test_to_pandas_has_every_signal():
    sc = paper_example()
    resp = simulate(sc.closed_loop, np.linspace(0, 1, 11), sc.X0)
    df = resp.to_pandas()
    assert list(df["time"]) == list(resp.t)
    np.testing.assert_array_equal(df["e[1]"], resp.outputs[resp.output_labels.index("e[1]")])


@pytest.mark.parametrize("compiled", [False, None])
def test_message_is_always_a_string(compiled):
    sc = paper_example()
    ok = simulate(sc.closed_loop, [0.0, 0.5], sc.X0, compiled=compiled)
    assert ok.message == SUCCESS_MESSAGE
    std = paper_example("standard_ppc")
    with pytest.warns(FunnelExitWarning, match="funnel exit of law 'ppc'"):
        bad = simulate(std.closed_loop, [0.0, 1.0], std.X0, compiled=compiled)
    assert isinstance(bad.message, str) and "funnel exit" in bad.message


def test_sampled_response_plots_and_says_how_it_ended():
    import matplotlib.pyplot as plt

    sc = paper_example()
    sl = sampled_loop(sc.plant, sc.law, sc.saturation, sc.sigma, sc.reference, dt=2e-4)
    resp = simulate_sampled(sl, np.linspace(0, 0.05, 11), sc.X0)
    assert isinstance(resp.message, str) and resp.success
    resp.plot()
    plt.close("all")
