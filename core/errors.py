"""The one exception type for problems a user can cause (bad file, bad object, bad parameter)."""


class MimeticError(Exception):
    """A user-caused problem. The message names the file, line or object and says what is wrong.

    Operators turn it into a report and cancel with the scene untouched; the CLI prints it as one line and exits 1.
    """
