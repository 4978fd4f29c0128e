"""The error family of ffls.

Every error a user can cause (bad file, bad manifest key, unusable photo) is an `FflsError`
whose message is one line naming the file and the problem.  Only `ffls.cli` turns it into text
and an exit code; library code raises and never prints.
"""

from __future__ import annotations

from os import PathLike


class FflsError(Exception):
    """A problem with the user's input, with a message fit to show as is.

    Parameters
    ----------
    message : str
        What is wrong, in words a photographer understands.
    path : path-like, optional
        The file (or folder) the problem is in; prefixed to the message.
    """

    exit_code = 1

    def __init__(self, message: str, path: str | PathLike[str] | None = None) -> None:
        self.path = None if path is None else str(path)
        self.problem = message
        text = message if self.path is None else f"{self.path}: {message}"
        super().__init__(" ".join(text.split()))  # always one line


class ManifestError(FflsError):
    """``ffls.toml`` is missing, unreadable, or has a missing, unknown or invalid key."""


class ImageReadError(FflsError):
    """A photo or environment map cannot be decoded or holds unusable values."""


class CaptureError(FflsError):
    """The capture as a whole cannot be processed (no photos, no spheres found, ...)."""


class LightsFileError(FflsError):
    """``lights.json`` or an ``.lp`` file is malformed."""


class UsageError(FflsError):
    """The command line asks for something impossible (exit code 2)."""

    exit_code = 2
