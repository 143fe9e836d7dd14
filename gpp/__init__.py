"""gpp: the Generalized Planning Problem core (problems, simulators, baselines, learning).

This package holds no transport or UI code; actors/, learner_service/ and
operator_console/ build the distributed system on top of it.
"""

__version__ = "0.1.0"
