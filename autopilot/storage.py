"""The autopilot's state folder: small JSON documents, written atomically.

Parameters and the accepted mission survive a restart of the autopilot, as
they do on a real vehicle. A power cut (a killed process) in the middle of
a write must never leave a half-written file behind, so every save goes to
a temporary file in the same folder, is flushed to disk, and then replaces
the old file in one ``os.replace`` step. A file that cannot be parsed
(edited by hand, a disk error) is moved aside as ``<name>.corrupt`` so the
user can inspect it, and the default is used: a bad file must not keep the
vehicle from starting.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)
"""Warnings go through logging; with no handler configured Python prints them on stderr."""


class StateDir:
    """A folder holding the autopilot's persistent state as named JSON documents."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        """Open (and create, with parents) the folder ``path``; OSError with the path if impossible."""
        self.path = Path(path)
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OSError(f"cannot create state folder {str(self.path)!r}: {exc}") from exc

    def file(self, name: str) -> Path:
        """Path of the document ``name`` (a plain file name such as ``"params.json"``)."""
        if not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name:
            raise ValueError(f"state file name must be a plain file name, got {name!r}")
        return self.path / name

    def load_json(self, name: str, default: Any) -> Any:
        """The parsed document ``name``, or ``default`` if it is missing or unreadable.

        A missing file is the normal first start and returns ``default`` quietly.
        A corrupt file is renamed to ``<name>.corrupt`` (replacing an older one)
        and a warning is logged; an unreadable one (permissions, a folder in the
        way) only logs a warning.
        """
        path = self.file(name)
        try:
            text = path.read_bytes().decode("utf-8")
        except FileNotFoundError:
            return default
        except (OSError, UnicodeDecodeError) as exc:
            if isinstance(exc, UnicodeDecodeError):
                self._set_aside(path, f"not UTF-8 text ({exc})")
            else:
                log.warning("cannot read state file %s (%s); using defaults", path, exc)
            return default
        try:
            return json.loads(text)
        except ValueError as exc:
            self._set_aside(path, f"not valid JSON ({exc})")
            return default

    def save_json(self, name: str, obj: Any) -> bool:
        """Write ``obj`` as the document ``name`` atomically; False (and a warning) on an OS error.

        Raises TypeError/ValueError if ``obj`` is not JSON-serialisable (a
        programming error, not a disk problem). NaN and infinities are written
        as Python's json module does (``NaN``), which ``load_json`` reads back.
        """
        path = self.file(name)
        data = json.dumps(obj, indent=1, sort_keys=False).encode("utf-8") + b"\n"
        tmp_name: str | None = None
        try:
            fd, tmp_name = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=self.path)
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp_name, path)
            tmp_name = None
            self._fsync_dir()
            return True
        except OSError as exc:
            log.warning("cannot save state file %s (%s); the change is kept in memory only", path, exc)
            return False
        finally:
            if tmp_name is not None:
                try:
                    os.unlink(tmp_name)
                except OSError:
                    pass

    def wipe(self, names: tuple[str, ...] | list[str]) -> list[str]:
        """Delete the documents ``names``, their ``.corrupt`` copies and unfinished writes; the names deleted.

        Only the named documents go: the folder may be one the user chose (``--state-dir .``), so
        nothing else in it is touched. OSError if one exists but cannot be deleted: a wipe that
        silently kept the old parameters would be worse than none.
        """
        gone = []
        for name in names:
            path = self.file(name)
            leftovers = [path, path.with_name(name + ".corrupt"), *self.path.glob(f".{name}.*.tmp")]
            for p in leftovers:
                try:
                    p.unlink()
                except FileNotFoundError:
                    continue
                gone.append(p.name)
        if gone:
            self._fsync_dir()
        return gone

    def _set_aside(self, path: Path, why: str) -> None:
        corrupt = path.with_name(path.name + ".corrupt")
        try:
            os.replace(path, corrupt)
            log.warning("state file %s is %s; moved to %s, using defaults", path, why, corrupt.name)
        except OSError as exc:
            log.warning("state file %s is %s and could not be moved aside (%s); using defaults", path, why, exc)

    def _fsync_dir(self) -> None:
        # Makes the rename itself durable; not possible on every platform, and not fatal.
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError:
            return
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)

    def __repr__(self) -> str:
        return f"StateDir({str(self.path)!r})"
