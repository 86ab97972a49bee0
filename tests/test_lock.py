"""requirements.lock pins what a fresh clone installs: every dependency of pyproject.toml (and its
dev extra) is pinned there at a version its specifier admits, torch at the CPU build, and this
environment has exactly the pinned versions."""

import tomllib
from importlib.metadata import version

from helpers import ROOT
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version


def _pins() -> dict[str, Version]:
    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, v = line.partition("==")
            pins[canonicalize_name(name)] = Version(v)
    return pins


def test_every_dependency_is_pinned_at_an_admitted_version_and_installed_so():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = _pins()
    for spec in (*project["dependencies"], *project["optional-dependencies"]["dev"]):
        req = Requirement(spec)
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is not pinned in requirements.lock (make lock)"
        assert req.specifier.contains(pins[name], prereleases=True), f"{req.name}=={pins[name]} not in {req.specifier}"
    assert str(pins["torch"]) == "2.13.0+cpu"  # not PyPI's CUDA build
    stale = {n: (str(v), version(n)) for n, v in pins.items() if Version(version(n)) != v}
    assert not stale, f"installed versions differ from requirements.lock: {stale}"
