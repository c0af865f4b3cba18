"""The project's one exception type.

Messages name the file or value at fault and say what to do; the CLI turns them into a
single line on stderr and exit code 2.
"""


class HawkStereoError(Exception):
    """Bad input or configuration, with a message a user can act on."""
