"""Commands the tests stop with SIGHUP start as from a terminal, however the suite was started.

A command ignores SIGHUP when it starts with SIGHUP ignored (``nohup``: docs/cli.md), and a
process inherits that disposition: under ``nohup make test`` every command a test starts
would ignore the SIGHUP the test sends it, and the tests of a dropped session would fail for
the suite's own start. The tests of SIGHUP give their command the disposition of a command
typed at a terminal (the default); the nohup case is tested on its own
(``test_under_nohup_pool_workers_keep_ignoring_sighup``).
"""

from __future__ import annotations

import signal


def sighup_as_from_a_terminal() -> None:
    """SIGHUP back at its default disposition (for ``preexec_fn`` or a forked child)."""
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
