"""User-facing errors: the CLI prints ``str(error)`` as one line and exits with code 2."""


class UserError(Exception):
    """A mistake in the user's input (a file, a key, a value, a flag); never a bug of ours."""


class ScenarioError(UserError):
    """A scenario file or folder is invalid; the message names the file and the key."""
