"""Small fakes for tests: a stateful expert, a stand-in recurrent learner.

``torchrl_il.testing.bad_inputs`` holds the bad-input cases of ``docs/reliability.md``
and the harness that runs them against the entry points.
"""

from torchrl_il.testing.fakes import LEARNER_COUNT, CountingExpert, CountingLearner

__all__ = ["LEARNER_COUNT", "CountingExpert", "CountingLearner"]
