"""Small fakes for tests: a stateful expert and tiny configs."""

from torchrl_il.testing.fakes import CountingExpert

__all__ = ["CountingExpert"]
