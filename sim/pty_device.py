"""The far end of a simulated serial device: a pseudo-terminal reachable at a stable path (a symlink),
which can be closed and reopened so that the app's driver sees the port vanish and come back.

The app opens ``path`` exactly as it would open ``/dev/ttyUSB0``. ``open()`` creates a fresh pty,
puts its slave side in raw mode at once (bytes written before the app opens the port would otherwise
go through the cooked line discipline: echo, CR/LF translation) and points the symlink at the slave;
``close()`` removes the symlink and closes both sides, so the app's reads fail (EIO) as when a USB
adapter is unplugged; ``reopen()`` does both, and the same path then leads to a new pty, as a
re-plugged adapter that udev names the same.

Writes never block: a UART sends whether or not anyone listens, so bytes the pty cannot buffer are
dropped and counted (``dropped_bytes``), never queued in the simulator. Shared by the GPS emulator and
any other serial device twin (``fileno()`` is the master side, for ``loop.add_reader``).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import select
import struct
import termios
import tty
from pathlib import Path


def pty_unread_bytes(slave_fd: int) -> int:
    """Bytes in a pty's slave-side input not yet read, counting those still on their way there. A write to the
    master reaches the slave's line discipline through a kernel work item, later: on a loaded machine tens of
    ms later (an immediate FIONREAD saw 3 of 2000 writes of 200 B with three busy loops on two cores, 1968 of
    2000 idle). A poll of the slave runs that work item first when the queue looks empty (n_tty_poll's
    tty_buffer_flush_work), so after a zero-timeout select FIONREAD counts every byte written and not read
    (2000 of 2000, loaded or not): 0 then means the reader has them. 0 when the fd is closed."""
    try:
        select.select([slave_fd], [], [], 0)
        return int(struct.unpack("i", fcntl.ioctl(slave_fd, termios.FIONREAD, b"\0\0\0\0"))[0])
    except (OSError, ValueError):
        return 0


class PtyDevice:
    """One simulated serial device on a pty, at ``path`` (a symlink to the current slave)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._master = -1
        self._slave = -1
        self.slave_name = ""
        self.opens = 0
        self.bytes_written = 0
        self.dropped_bytes = 0

    @property
    def is_open(self) -> bool:
        return self._master >= 0

    def fileno(self) -> int:
        if self._master < 0:
            raise OSError(errno.EBADF, f"pty device {self.path} is closed")
        return self._master

    def open(self) -> None:
        if self.is_open:
            return
        master, slave = os.openpty()
        tty.setraw(slave)  # at once: nothing may pass through the cooked line discipline
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.slave_name = os.ttyname(slave)
        # atomic replace, so the app never sees a half-made link
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(self.slave_name)
        os.replace(tmp, self.path)
        self.opens += 1

    def close(self) -> None:
        """Unplug: the path disappears and the app's open port reports an error on its next read."""
        if self.path.is_symlink():
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1
        self.slave_name = ""

    def reopen(self) -> None:
        self.close()
        self.open()

    def write(self, data: bytes) -> int:
        """Send bytes towards the app; returns how many the pty took (the rest is dropped and counted)."""
        if not self.is_open:
            self.dropped_bytes += len(data)
            return 0
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0
        except OSError:  # the slave side is gone: same as nobody listening
            n = 0
        self.bytes_written += n
        self.dropped_bytes += len(data) - n
        return n

    def unread_bytes(self) -> int:
        """Bytes written and not yet read by the app: exact, 0 when closed (``pty_unread_bytes``)."""
        if self._slave < 0:
            return 0
        return pty_unread_bytes(self._slave)

    def read(self, max_bytes: int = 4096) -> bytes:
        """What the app sent to the device, without blocking (b"" when nothing is waiting)."""
        if not self.is_open:
            return b""
        try:
            return os.read(self._master, max_bytes)
        except (BlockingIOError, OSError):
            return b""

    def __enter__(self) -> PtyDevice:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
