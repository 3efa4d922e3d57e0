"""Exceptions with one-line messages that name the file and the field."""


class MomoError(Exception):
    """Base class of every error the add-on reports to a user."""


class ModelFileError(MomoError):
    """A Morphable Model file is unreadable or inconsistent.

    ``str(err)`` is one line: ``<file>: <dataset>: <what is wrong>``.
    """

    def __init__(self, path, dataset, message):
        self.path = str(path)
        self.dataset = dataset
        self.message = message
        where = f"{self.path}: {dataset}" if dataset else self.path
        super().__init__(f"{where}: {message}")


class LandmarkFileError(MomoError):
    """A TLMS or landmark JSON text is malformed (file, line and problem)."""
