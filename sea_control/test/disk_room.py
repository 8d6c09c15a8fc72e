"""A full disk for tests: ``with room(n):`` no file of this process may grow past n
bytes (RLIMIT_FSIZE). A write past the limit takes the bytes that fit, then the
kernel refuses it (EFBIG), as a disk with that much room left takes what fits and
fails with ENOSPC. Python ignores SIGXFSZ, so it is an error, not a kill
(``require_sigxfsz_ignored`` skips a test where it would be one).

Test code shared by sea_control's and sea_sim's tests (on sys.path: pytest.ini).
"""
import contextlib
import resource
import signal

import pytest

__all__ = ["room", "require_sigxfsz_ignored"]


def require_sigxfsz_ignored() -> None:
    if signal.getsignal(signal.SIGXFSZ) is not signal.SIG_IGN:
        pytest.skip("SIGXFSZ is not ignored here: a file size limit would kill the process")


@contextlib.contextmanager
def room(nbytes: int):
    """The disk has ``nbytes`` in all: no file of this process grows past it. Lifted
    on leaving; keep what runs inside small (only the recording should grow)."""
    require_sigxfsz_ignored()
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
