"""quadsim: the user tools of the simulated quadcopter (launcher, ground station, fly, campaigns, pytest plugin).

Importing the package imports nothing heavy (no pymavlink, no numpy): the pytest plugin lives in
it and is loaded by every pytest run in the environment.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["missions_dir", "shipped_mission"]

_DATA_MISSIONS = ("share", "quadsim", "missions")
"""Where the wheel installs the shipped mission files, under the installation's data prefix
(pyproject.toml ``[tool.setuptools.data-files]``)."""


def missions_dir() -> Path:
    """The folder of the mission files shipped with quadsim (square.txt, square.plan, survey.txt, ...).

    From a source checkout (also an editable install) it is the repository's ``missions/``;
    from an installed wheel, ``<prefix>/share/quadsim/missions`` as recorded in the package's
    RECORD. FileNotFoundError if neither exists.
    """
    checkout = Path(__file__).resolve().parents[1] / "missions"
    if (checkout / "square.txt").is_file():
        return checkout
    from importlib import metadata

    try:
        files = metadata.files("quadsim") or []
    except metadata.PackageNotFoundError:
        files = []
    for f in files:
        if f.parts[-len(_DATA_MISSIONS) - 1:-1] == _DATA_MISSIONS:
            return Path(f.locate()).resolve().parent
    raise FileNotFoundError("the shipped mission files of quadsim are not installed (no missions/ next to the "
                            "package, none under share/quadsim/missions)")


def shipped_mission(name: str) -> Path:
    """The path of a shipped mission file, e.g. ``shipped_mission("square.txt")``; FileNotFoundError naming
    the files there if there is no such file."""
    folder = missions_dir()
    path = folder / name
    if not path.is_file():
        known = ", ".join(sorted(p.name for p in folder.iterdir() if p.is_file()))
        raise FileNotFoundError(f"no shipped mission {name!r} in {folder} (there are: {known})")
    return path
