"""docs/bad_inputs.md is executable: every row's call raises the class and message it states."""

import re
from pathlib import Path

import control as ct
import numpy as np
import pytest

import bmppc_control as bm
from bmppc_control.blocks.faults import (
    actuator_effectiveness,
    disturbance,
    sensor_noise,
    step_change,
)
from bmppc_control.blocks.sampled import SampledLoop, sampled, sampled_controller
from bmppc_control.paper.example import PAPER_X0, paper_plant, paper_reference
from bmppc_control.simulation.sampled import simulate_sampled

PAGE = Path(__file__).resolve().parents[1] / "docs" / "bad_inputs.md"
ROW = re.compile(r"^\| `(?P<call>.+)` \| (?P<exc>ValueError|TypeError|KeyError) "
                 r"\| (?P<text>.+) \|$")


def catalog():
    rows = [ROW.match(line) for line in PAGE.read_text().splitlines()]
    return [(r["call"], r["exc"], r["text"]) for r in rows if r]


def namespace():
    return {"ct": ct, "np": np, "bm": bm, "PAPER_X0": PAPER_X0, "paper_plant": paper_plant,
            "paper_reference": paper_reference, "actuator_effectiveness": actuator_effectiveness,
            "disturbance": disturbance, "sensor_noise": sensor_noise, "step_change": step_change,
            "SampledLoop": SampledLoop, "sampled": sampled,
            "sampled_controller": sampled_controller, "simulate_sampled": simulate_sampled,
            "sc": bm.paper_example(), "RHO": bm.ExponentialPerformance(2.01, 0.01, 1.0)}


def test_the_catalog_is_complete_enough():
    rows = catalog()
    assert len(rows) >= 80
    assert len({call for call, _, _ in rows}) == len(rows)       # no row twice


@pytest.mark.parametrize(("call", "exc", "text"), catalog(), ids=lambda v: str(v)[:60])
def test_catalog_row(call, exc, text):
    with pytest.raises({"ValueError": ValueError, "TypeError": TypeError,
                        "KeyError": KeyError}[exc]) as info:
        eval(call, namespace())  # noqa: S307 - the calls are this repository's own docs
    assert text in str(info.value)
