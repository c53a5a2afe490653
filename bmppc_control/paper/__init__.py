"""The paper's Section V example, the studies built on it, and the command line.

- :mod:`.example`: :func:`paper_example` (the plant, reference and designs);
- :mod:`.studies`: the Monte Carlo, fault and sampling studies;
- :mod:`.cli`: ``bmppc paper | compare | study``.
"""

from .example import PAPER_X0, Scenario, paper_example, paper_plant, paper_reference
from .studies import MonteCarloTable, fault_study, monte_carlo, sampling_study

__all__ = [
    "MonteCarloTable", "PAPER_X0", "Scenario", "fault_study", "monte_carlo", "paper_example",
    "paper_plant", "paper_reference", "sampling_study",
]
