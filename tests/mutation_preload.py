"""A pytest plugin for mutation testing only (``[tool.mutmut] pytest_add_cli_args`` loads it with ``-p``).

mutmut runs each mutant's tests in a process forked from one that has collected the tests once. qnav
imports its heavy libraries lazily (PennyLane, Qiskit, SciPy on the first circuit run: about 6 s), so
without this every forked run would import them again. Importing them here, in the process that forks,
makes each mutant's run start warm. Only imports: nothing of qnav runs here, so no qnav cache holds a
value computed before a mutant was switched on.
"""

import importlib

PRELOAD = (
    "scipy.stats",
    "scipy.optimize",
    "pennylane",
    "pennylane_lightning",
    "qiskit",
    "qiskit.transpiler",
    "qiskit_aer",
    "qiskit_aer.noise",
    "qiskit_ibm_runtime",
    "qiskit_ibm_runtime.fake_provider",
    "gymnasium",
    "highway_env",
    "sklearn.metrics",
)

for _name in PRELOAD:
    try:
        importlib.import_module(_name)
    except ImportError:  # an optional library that is not installed: its tests skip or fail on their own
        pass
