"""Small fakes for tests: a stateful expert, a stand-in recurrent learner."""

from torchrl_il.testing.fakes import LEARNER_COUNT, CountingExpert, CountingLearner

__all__ = ["LEARNER_COUNT", "CountingExpert", "CountingLearner"]
