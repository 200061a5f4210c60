"""Objects that kill the process that unpickles them (fault tests of study workers)."""

import os
import signal


def _die(signum: int) -> None:
    os.kill(os.getpid(), signum)


class DieOnUnpickle:
    """Pickles fine; unpickling it (in a worker) sends ``signum`` to that process."""

    def __init__(self, signum: int = signal.SIGSEGV):
        self.signum = int(signum)

    def __reduce__(self):
        return (_die, (self.signum,))
