"""One exception root for the engine; callers catch `InferenceError`."""


class InferenceError(Exception):
    """Root of every error the engine raises on purpose."""


class DomainError(InferenceError):
    """A malformed domain file or object: names the source, the path inside it and the problem."""

    def __init__(self, source: str, path: str, problem: str) -> None:
        self.source = source
        self.path = path
        self.problem = problem
        super().__init__(f"{source}: at {path or '<root>'}: {problem}")


class EvidenceError(InferenceError):
    """An observation or answer does not fit the domain (unknown object, location, feature...)."""


class QuestionError(InferenceError, ValueError):
    """A question does not fit the domain or the current scene (also a ValueError, which
    callers of `candidate_questions` caught before it existed)."""
