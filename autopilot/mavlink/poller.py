"""The autopilot loop's one wait: which of its sockets (simulator, ground stations, wake-up) are readable.

``selectors`` would do, but its ``select`` builds a key tuple per ready file in Python (~2 us a
wake-up); in lockstep the loop wakes 4000+ times per wall second, so the wait asks epoll
directly and hands back the data registered with each ready file. ``register`` and
``unregister`` keep selectors' signatures (LinkSet adds and drops TCP clients through them).
Where there is no epoll (macOS, Windows), the standard selector does the same job.
"""

from __future__ import annotations

import select
import selectors
from typing import Any, Protocol


class Watcher(Protocol):
    """What LinkSet needs of the loop's wait: selectors' register/unregister (a Poller or a selector)."""

    def register(self, fileobj: Any, events: int, data: Any = None) -> Any: ...

    def unregister(self, fileobj: Any) -> Any: ...


class Poller:
    """Readable-file wait over registered (file, data) pairs."""

    def __init__(self) -> None:
        self._epoll = select.epoll() if hasattr(select, "epoll") else None
        self._selector = None if self._epoll is not None else selectors.DefaultSelector()
        self._by_fd: dict[int, tuple[Any, Any]] = {}

    @staticmethod
    def _fd(fileobj: Any) -> int:
        return fileobj if isinstance(fileobj, int) else fileobj.fileno()

    def register(self, fileobj: Any, events: int = selectors.EVENT_READ, data: Any = None) -> None:
        """Watch ``fileobj`` (a socket or a descriptor) for reading; ``data`` comes back when it is readable."""
        if events != selectors.EVENT_READ:
            raise ValueError("the poller watches for reading only")
        fd = self._fd(fileobj)
        if fd in self._by_fd:
            raise KeyError(f"{fileobj!r} is already registered")
        if self._epoll is not None:
            self._epoll.register(fd, select.EPOLLIN)
        else:
            self._selector.register(fd, selectors.EVENT_READ, data)
        self._by_fd[fd] = (fileobj, data)

    def unregister(self, fileobj: Any) -> None:
        """Stop watching ``fileobj``; KeyError if it is not watched."""
        fd = self._fd(fileobj)
        if fd < 0:  # a closed socket: find it by object
            fd = next((k for k, (obj, _) in self._by_fd.items() if obj is fileobj), -1)
        del self._by_fd[fd]
        try:
            if self._epoll is not None:
                self._epoll.unregister(fd)
            else:
                self._selector.unregister(fd)
        except (OSError, KeyError, ValueError):  # closed before it was dropped: the kernel forgot it already
            pass

    def wait(self, timeout: float) -> list[tuple[Any, Any]]:
        """(file, data) of every readable watched file, waiting up to ``timeout`` seconds for one."""
        by_fd = self._by_fd
        if self._epoll is not None:
            return [by_fd[fd] for fd, _ in self._epoll.poll(timeout) if fd in by_fd]
        return [by_fd[key.fd] for key, _ in self._selector.select(timeout) if key.fd in by_fd]

    def close(self) -> None:
        self._by_fd.clear()
        if self._epoll is not None:
            self._epoll.close()
        else:
            self._selector.close()
