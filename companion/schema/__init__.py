"""Config schema sections, one frozen dataclass tree per subsystem (see :mod:`companion.config`).

Each section may define ``validate(self) -> list[tuple[str, str]]`` returning ``(key, message)`` problems
for cross-field rules (ranges, orderings); the loader reports them with file and line.
"""
