"""One exception root for the dialogue layer; callers catch `DialogueError`."""


class DialogueError(Exception):
    """Root of every error the dialogue layer raises on purpose."""


class ModelError(DialogueError):
    """The language model cannot do what was asked: a bad argument, or a failure inside it."""


class WeightsNotFoundError(ModelError):
    """The model weights are not installed; the message says how to install them."""


class ModelUnavailableError(ModelError):
    """The model cannot answer now (its process is restarting or did not answer): try again."""
