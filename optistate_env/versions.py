"""The versions a run used, against the tested set in ``constraints.txt``.

A floating dependency can move a study's figures (MuJoCo 4.0.1 → 4.1.0 moved the held-out table
in its last digit). The README's commands and ``.ci/run`` install under the constraints file
shipped in this package; every study records the versions it ran with (``metrics.json``,
``report.md``), and :func:`warn_if_untested` says which ones differ from the tested set.
"""

from __future__ import annotations

import logging
import platform
import re
from importlib import metadata
from pathlib import Path
from typing import NamedTuple

__all__ = [
    "CONSTRAINTS",
    "VersionMismatch",
    "mismatches",
    "running_versions",
    "runtime_closure",
    "tested_versions",
    "warn_if_untested",
]

log = logging.getLogger(__name__)

CONSTRAINTS = Path(__file__).with_name("constraints.txt")
_PIN = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*==\s*([^\s;#]+)")


def _norm(name: str) -> str:
    """PEP 503 normalised distribution name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _public(version: str) -> str:
    """The public part of a version (``2.13.0+cpu`` → ``2.13.0``): a local label names the
    build, not the release."""
    return version.split("+", 1)[0]


def tested_versions(path: str | Path = CONSTRAINTS) -> dict[str, str]:
    """``{normalised name: version}`` of every ``name==version`` line of a constraints file.

    Raises:
        ValueError: the file is missing, or a non-comment line is not ``name==version``.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"constraints file {path} not found")
    pins: dict[str, str] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        m = _PIN.match(text)
        if m is None:
            raise ValueError(f"{path}:{n}: expected 'name==version', got {line!r}")
        pins[_norm(m.group(1))] = m.group(2)
    return pins


def running_versions(names: list[str] | None = None) -> dict[str, str | None]:
    """``{name: installed version or None}`` for ``names`` (default: the tested set's), plus
    ``python`` and ``platform``."""
    names = sorted(tested_versions()) if names is None else names
    out: dict[str, str | None] = {
        "python": platform.python_version(),
        "platform": f"{platform.system()}-{platform.machine()}",
    }
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


class VersionMismatch(NamedTuple):
    """A package of the tested set whose running version differs."""

    name: str
    tested: str
    running: str | None  # None: not installed

    def __str__(self) -> str:
        return f"{self.name} {self.running or 'not installed'} (tested {self.tested})"


def mismatches(
    tested: dict[str, str] | None = None, running: dict[str, str | None] | None = None
) -> list[VersionMismatch]:
    """The packages of the tested set whose running version differs (local labels ignored).

    Test-only tools (pytest, hypothesis, ruff, import-linter and what they pull in) are part of
    the tested set but may be absent from a run that does not test: only an installed package
    that differs, or a missing package of the runtime closure (:func:`runtime_closure`), counts.
    """
    tested = tested_versions() if tested is None else tested
    running = running_versions(list(tested)) if running is None else running
    needed = runtime_closure()
    out = []
    for name, want in sorted(tested.items()):
        have = running.get(name)
        if have is None and name not in needed:
            continue  # a test tool (or what one pulls in), absent from a run that does not test
        if have is None or _public(have) != _public(want):
            out.append(VersionMismatch(name, want, have))
    return out


def runtime_closure(root: str = "optistate-env") -> set[str]:
    """Normalised names of what ``root`` needs at run time: its requirements without extras,
    and theirs, as far as they are installed (markers evaluated for this interpreter)."""
    from packaging.requirements import InvalidRequirement, Requirement  # matplotlib's dependency

    seen: set[str] = set()
    todo = [root]
    while todo:
        name = todo.pop()
        try:
            reqs = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue
        for text in reqs:
            try:
                req = Requirement(text)
            except InvalidRequirement:
                continue
            if req.marker is not None and not req.marker.evaluate({"extra": ""}):
                continue
            dep = _norm(req.name)
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


def warn_if_untested(what: str = "this run") -> list[VersionMismatch]:
    """Log a warning naming every package that differs from the tested set; returns them."""
    try:
        bad = mismatches()
    except ValueError as e:  # a package installed without its constraints file
        log.warning("%s: cannot compare with the tested versions (%s)", what, e)
        return []
    if bad:
        log.warning(
            "%s runs with versions other than the tested set (%s): %s; figures may differ in "
            "their last digits. Install with `pip install -c %s ...` to match.",
            what,
            CONSTRAINTS.name,
            ", ".join(str(m) for m in bad),
            "optistate_env/constraints.txt",
        )
    return bad
