"""The file an MCAP recording is written to: unbuffered, and knowing its own size.

:class:`FileSink` is the stream :class:`sea_control.recording.writer.McapWriter`
hands to the mcap library's writer. Each ``write`` goes to the OS at once
(``os.write`` until every byte is taken), so :attr:`FileSink.size` is always what
the file holds, also after a write failed part-way (a full disk takes the bytes
that fit, then raises ENOSPC; a file size limit, EFBIG). A buffered file would
hide that: its buffer keeps the bytes a failed write did not take and would try
them again at close, behind whatever was written after a truncation.

The mcap writer writes whole records per call (a chunk; its message indexes; a
metadata record), so after a successful call the file ends at a record boundary.
"""
from __future__ import annotations

import errno
import os
from pathlib import Path

__all__ = ["FileSink"]


class FileSink:
    """A new file (created or emptied) written with unbuffered, whole writes.

    Not a :class:`io.RawIOBase`: the mcap writer would wrap one in a buffer.
    """

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC,
                          0o666)
        self.size = 0   # bytes in the file [bytes]

    def write(self, data) -> int:
        """Write every byte of ``data``; on an OSError, :attr:`size` counts the bytes
        the OS took before it."""
        view = memoryview(data).cast("B")
        while view:
            n = os.write(self.fd, view)
            if n <= 0:   # never for a regular file; no endless loop if it ever is
                raise OSError(errno.EIO, "write took no bytes", str(self.path))
            self.size += n
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self.size

    def flush(self) -> None:
        """Nothing to do: every write is already with the OS."""

    def fsync(self) -> None:
        os.fsync(self.fd)

    def truncate(self, size: int) -> None:
        """Cut the file back to ``size`` bytes and write on from there."""
        os.ftruncate(self.fd, size)
        os.lseek(self.fd, size, os.SEEK_SET)
        self.size = size

    @property
    def closed(self) -> bool:
        return self.fd < 0

    def close(self) -> None:
        if self.fd >= 0:
            fd, self.fd = self.fd, -1
            os.close(fd)
