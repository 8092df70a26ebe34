"""Runtime errors of the HIL daemon (device errors live in ``drivers.errors``)."""
from __future__ import annotations


class HilError(Exception):
    """Base of the runtime's own errors."""


class ConfigError(HilError):
    """A rig config is invalid. The message names the file, the key, the value and what was expected."""

    def __init__(self, path: str, key: str, value: object, expected: str) -> None:
        self.path = path
        self.key = key
        self.value = value
        self.expected = expected
        super().__init__(f"{path}: {key} = {value!r}: expected {expected}")

    def __reduce__(self) -> tuple[type, tuple[str, str, object, str]]:
        # picklable: a worker process's config error reaches its parent as itself
        return (type(self), (self.path, self.key, self.value, self.expected))


class LoopError(HilError):
    """The control loop cannot run or was stopped by a fault."""
