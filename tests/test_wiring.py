"""closed_loop takes any python-control system and refuses default names that capture a signal."""

import control as ct
import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control import closed_loop, paper_example, paper_plant, paper_reference, simulate

T = np.linspace(0.0, 2.0, 201)


def test_default_named_lti_block_is_refused_naming_the_collision():
    sc = paper_example()
    lag = ct.tf2ss(ct.tf(1, [0.02, 1]))              # u[0] -> y[0], python-control's names
    with pytest.raises(ValueError) as info:
        closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma, paper_reference, blocks=[lag])
    msg = str(info.value)
    assert "default signal names" in msg and "'u[0]'" in msg
    assert "the output of the law 'ppc'" in msg and "update_names" in msg


def test_plain_interconnect_wires_that_block_silently():
    """The pitfall the refusal guards against: interconnect connects u[0] without a word."""
    sc = paper_example()
    lag = ct.tf2ss(ct.tf(1, [0.02, 1]))
    loop = ct.interconnect([sc.closed_loop, lag], inplist=[], outlist=["y[0]", "u[0]"])
    resp = ct.input_output_response(loop, np.linspace(0, 0.2, 21), 0,
                                    np.r_[sc.X0, 0.0, 0.0])
    y, u = resp.outputs
    assert np.max(np.abs(y)) > 0.1     # the lag did read the law's command


def _lags(kind):
    make = {"tf": lambda j: ct.tf(1, [0.02, 1], inputs=f"usat[{j}]", outputs=f"ua[{j}]",
                                  name=f"lag{j}"),
            "ss": lambda j: ct.ss(-50.0, 50.0, 1.0, 0.0, inputs=f"usat[{j}]",
                                  outputs=f"ua[{j}]", name=f"lag{j}")}[kind]
    return [make(0), make(1)]


def test_transfer_function_blocks_are_accepted_and_match_state_space():
    sc = paper_example()
    plant = paper_plant(input="ua")
    runs = {}
    for kind in ("tf", "ss"):
        loop = closed_loop(plant, sc.law, sc.saturation, sc.sigma, paper_reference,
                           blocks=_lags(kind))
        runs[kind] = simulate(loop, T, sc.X0, rtol=1e-10, atol=1e-12)
        assert runs[kind].success
    # 1/(0.02 s + 1) realized two ways: the same loop, to the solver's accuracy
    np.testing.assert_allclose(runs["tf"].y, runs["ss"].y, atol=1e-6)
    # the lag is in the loop: the plant input lags usat
    r = runs["ss"]
    usat, ua = (r.outputs[r.output_labels.index(s)] for s in ("usat[0]", "ua[0]"))
    assert 1e-3 < np.max(np.abs(usat - ua)) and np.all(np.isfinite(ua))


def test_blocks_must_be_a_list_of_systems():
    sc = paper_example()
    with pytest.raises(TypeError, match="blocks must be a list"):
        closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma, paper_reference,
                    blocks=_lags("ss")[0])
    with pytest.raises(TypeError, match=r"blocks\[0\] must be a python-control system"):
        closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma, paper_reference,
                    blocks=["lag"])


def test_scenario_prints_its_blocks():
    sc = paper_example()
    text = str(sc)
    assert text.startswith("Scenario 'bmppc': plant 'plant'") and "X0 = [-1.0, 1.6" in text
    assert "<b>Scenario &#x27;bmppc&#x27;: plant" in sc._repr_html_()
    law = str(sc.law)
    for part in ("k = [1. 1.]", "c = [[0.8 0.8] [1.  1. ]]", "mu = 4.1",
                 "rho_1: ExponentialPerformance(rho0=2.01, rho_inf=0.01, rate=1.0)"):
        assert part in law
    assert "k = [1. 1.]" in str(bm.paper_example("standard_ppc").law)


# --- an extra block's output that is already a loop signal (issue 25, item 10) ---------------

def _static(inputs, outputs, gain=2.0, name="ff"):
    """y = gain * u, or a constant `gain` source without inputs."""
    inputs, outputs = ([v] if isinstance(v, str) else list(v) for v in (inputs, outputs))
    if not inputs:
        return ct.nlsys(None, lambda t, x, u, p: np.full(len(outputs), gain), inputs=0,
                        outputs=outputs, name=name)
    return ct.ss([], [], [], gain * np.eye(len(outputs), len(inputs)), inputs=inputs,
                 outputs=outputs, name=name)


def test_feed_forward_onto_usat_is_refused_not_summed():
    """The issue's block: usat[0] would be sat(u[0]) + 2 yd[0] (up to 0.6 with ubar 0.5)."""
    sc = paper_example()
    ff = _static("yd[0]", "usat[0]")
    with pytest.raises(ValueError) as info:
        closed_loop(sc.plant, sc.law, bm.saturation(0.5, m=2), sc.sigma, paper_reference,
                    blocks=[ff])
    msg = str(info.value)
    assert "blocks[0] ('ff') outputs 'usat[0]'" in msg
    assert "the output of the saturation 'sat'" in msg and "add the two" in msg
    assert "update_names" in msg


def test_plain_interconnect_sums_a_colliding_output():
    """What the refusal guards against: interconnect adds the two outputs without a word."""
    sc = paper_example()
    sat = bm.saturation(0.5, m=2)
    ff = _static("yd[0]", "usat[0]")
    ref = bm.reference_signal(paper_reference, 2)
    err = ct.summing_junction(inputs=["x1", "-yd"], output="e", dimension=2, name="error")
    loop = ct.interconnect([sc.plant, sat, ff, sc.sigma, sc.law, err, ref], inplist=[],
                           outlist=["usat[0]"])
    resp = ct.input_output_response(loop, np.linspace(0, 0.2, 21), 0, np.r_[sc.X0, 0.0])
    assert np.max(np.abs(resp.outputs)) > 0.5 + 0.05     # beyond the saturation level


@pytest.mark.parametrize(("block", "reference", "owner"), [
    (_static([], ["yd[0]"], 0.1, "pre"), None,
     "the reference (an input of the loop, since no reference= was given)"),
    (_static([], ["yd[0]"], 0.1, "pre"), paper_reference, "the reference"),
    (_static("usat[1]", "u[0]"), paper_reference, "the output of the law 'ppc'"),
    (_static("usat[0]", "x1[0]"), paper_reference, "a state output of the plant 'plant'"),
    (_static("usat[0]", "sigma"), paper_reference, "the output of the modification block"),
    (_static("usat[0]", "e[1]"), paper_reference, "the tracking error e = x1 - yd"),
])
def test_any_extra_output_on_a_loop_signal_is_refused(block, reference, owner):
    sc = paper_example()
    with pytest.raises(ValueError) as info:
        closed_loop(sc.plant, sc.law, sc.saturation, sc.sigma, reference, blocks=[block])
    msg = str(info.value)   # u[0] is refused as a default name (its own message) first
    assert f"blocks[0] ({block.name!r})" in msg and repr(block.output_labels[0]) in msg
    assert owner in msg and "update_names" in msg


def test_two_extra_blocks_may_not_write_the_same_signal():
    sc = paper_example()
    plant = paper_plant(input="ua")
    act = [_static(f"usat[{j}]", f"ua[{j}]", 1.0, f"act{j}") for j in range(2)]
    dup = _static("usat[0]", "ua[0]", 0.5, "dup")
    loop = closed_loop(plant, sc.law, sc.saturation, sc.sigma, paper_reference, blocks=act)
    assert "ua[0]" in loop.output_labels                   # one writer: accepted
    with pytest.raises(ValueError, match=r"blocks\[2\] \('dup'\) outputs 'ua\[0\]', which "
                                         r"is already the output of blocks\[0\] \('act0'\)"):
        closed_loop(plant, sc.law, sc.saturation, sc.sigma, paper_reference,
                    blocks=[*act, dup])
