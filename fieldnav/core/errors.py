"""The one exception type a user ever sees: a single clear sentence, then a non-zero exit."""


class FieldnavError(Exception):
    """A user-facing error. Its message is one sentence naming the culprit (file, field, device)."""

    exit_code: int = 2

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code
