"""The one error type for bad input (``docs/cli.md``, "Errors and exit codes").

Library code raises :class:`FewshotError` with the offending path and a short reason; the CLI
turns it into exit code 2 and a single ``error: <path>: <what is wrong>`` line.
"""

from __future__ import annotations

import os


class FewshotError(Exception):
    """Bad input: a missing or corrupt file, a wrong shape, an unknown label value, bad YAML.

    Args:
        path: the file or folder at fault (or a command / option name when no file is).
        message: what is wrong with it, one line, no trailing period needed.
    """

    def __init__(self, path: str | os.PathLike[str], message: str) -> None:
        # Passing both to Exception keeps the error picklable, so it survives a trip back
        # from a worker process of a process pool.
        super().__init__(str(path), message)
        self.path = str(path)
        self.message = " ".join(str(message).split())

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


class Terminated(BaseException):
    """SIGINT, SIGTERM or SIGHUP arrived: unwind and exit with 128 + the signal's number.

    Unwinding removes temporaries and stops workers.

    A :class:`BaseException` like :class:`KeyboardInterrupt`, so ``except Exception`` never
    swallows it, but not a subclass of it: Typer would turn that into a silent exit 130.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        """The process exit status: 128 + the signal's number, as a shell reports it."""
        return 128 + self.signum

    def __str__(self) -> str:
        import signal

        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"


class FewshotWarning(UserWarning):
    """Input that works but is probably not what the user meant (many scans skipped, ...).

    The CLI prints it as one line ``warning: <path>: <what>`` on stderr.
    """


def warn(path: str | os.PathLike[str], message: str) -> None:
    """Issue a :class:`FewshotWarning` about ``path``, in the format of :class:`FewshotError`."""
    import warnings

    warnings.warn(FewshotWarning(f"{path}: {' '.join(str(message).split())}"), stacklevel=2)
