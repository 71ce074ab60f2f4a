"""requirements.lock is the install: every package pinned with hashes, the CPU build of torch, the
pyproject ranges honest about it, and the repo's .venv holding exactly it (see README, "Installing
and upgrading dependencies")."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
PYPROJECT = ROOT / "pyproject.toml"
MAKEFILE = ROOT / "Makefile"
REPO_VENV = ROOT / ".venv"
TORCH_WHEEL = Path("/opt/wheels/torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl")

# Installer packages: pip is pinned by the Makefile, not the lock; setuptools is in the lock (the
# build backend) and checked like any other pin; wheel is neither and may come with a venv.
INSTALLERS = {"pip", "setuptools", "wheel"}
# The extras `make lock` compiles into requirements.lock (the Makefile's --extra flags).
LOCKED_EXTRAS = ("dev", "cluster")

PIN = re.compile(r"^(?P<name>[A-Za-z0-9][A-Za-z0-9._-]*)(?:\[[^\]]*\])?==(?P<version>\S+)$")
HASH = re.compile(r"^--hash=sha256:[0-9a-f]{64}$")


def lock_entries() -> dict[str, tuple[str, list[str]]]:
    """{canonical name: (version, [hash options])} of requirements.lock; anything but a pin fails."""
    logical, current = [], ""
    for raw in LOCK.read_text().splitlines():
        line = raw.split(" #", 1)[0].strip() if not raw.lstrip().startswith("#") else ""
        if not line:
            continue
        if line.endswith("\\"):
            current += line[:-1] + " "
            continue
        logical.append(current + line)
        current = ""
    assert not current.strip(), f"requirements.lock ends in a continuation: {current!r}"
    entries: dict[str, tuple[str, list[str]]] = {}
    for line in logical:
        requirement, *options = line.split()
        match = PIN.match(requirement)
        assert match, f"requirements.lock: not an exact pin: {line!r}"
        name = canonicalize_name(match["name"])
        assert name not in entries, f"requirements.lock pins {name} twice"
        bad = [option for option in options if not HASH.match(option)]
        assert not bad, f"requirements.lock: {name} has options other than sha256 hashes: {bad}"
        entries[name] = (match["version"], options)
    assert entries, "requirements.lock pins nothing"
    return entries


def locked_versions() -> dict[str, Version]:
    return {name: Version(version) for name, (version, _) in lock_entries().items()}


def direct_requirements() -> list[Requirement]:
    """The runtime dependencies and the extras the lock is compiled with (dev, cluster) of pyproject.toml."""
    project = tomllib.loads(PYPROJECT.read_text())["project"]
    extras = project["optional-dependencies"]
    return [Requirement(text) for text in project["dependencies"] + extras["dev"] + extras["cluster"]]


def build_requirements() -> list[Requirement]:
    return [Requirement(text) for text in tomllib.loads(PYPROJECT.read_text())["build-system"]["requires"]]


def in_repo_venv() -> bool:
    return Path(sys.prefix).resolve() == REPO_VENV.resolve()


needs_repo_venv = pytest.mark.skipif(
    not in_repo_venv(),
    reason=f"compares the installed packages with requirements.lock only inside the repo's .venv "
    f"(`make test`); this interpreter's prefix is {sys.prefix}",
)


def installed_versions() -> dict[str, Version]:
    """`pip freeze --all --exclude-editable` of the running interpreter: --all so that setuptools
    (pinned in the lock) is listed too."""
    out = subprocess.run(
        [sys.executable, "-m", "pip", "freeze", "--all", "--exclude-editable"],
        capture_output=True, text=True, check=True, timeout=120,
    ).stdout
    installed: dict[str, Version] = {}
    for line in out.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        match = PIN.match(line)
        assert match, f"pip freeze lists a package that is not installed from a pinned release: {line!r}"
        installed[canonicalize_name(match["name"])] = Version(match["version"])
    return installed


@needs_repo_venv
def test_the_venv_holds_exactly_the_lock():
    locked, installed = locked_versions(), installed_versions()
    not_locked = {name: str(version) for name, version in installed.items()
                  if name not in locked and name not in INSTALLERS}
    other_version = {name: f"installed {installed[name]}, locked {locked[name]}"
                     for name in installed.keys() & locked.keys() if installed[name] != locked[name]}
    missing = {name: str(locked[name]) for name in locked.keys() - installed.keys()}
    hint = "; `make clean setup` reinstalls .venv from requirements.lock"
    assert not not_locked, f"installed but not in requirements.lock: {not_locked}{hint}"
    assert not other_version, f"installed at another version than requirements.lock: {other_version}{hint}"
    assert not missing, f"in requirements.lock but not installed: {missing}{hint}"


@needs_repo_venv
def test_the_venv_has_the_makefiles_pip():
    match = re.search(r"^PIP_VERSION\s*:?=\s*(\S+)\s*$", MAKEFILE.read_text(), re.MULTILINE)
    assert match, "the Makefile sets no PIP_VERSION"
    assert installed_versions()["pip"] == Version(match[1])


def test_every_pin_carries_a_hash():
    entries = lock_entries()
    unhashed = sorted(name for name, (_, hashes) in entries.items() if not hashes)
    assert not unhashed, f"pins without --hash in requirements.lock: {unhashed}"


def test_torch_is_the_cpu_build_and_nothing_cuda_is_locked():
    entries = lock_entries()
    assert "torch" in entries, "requirements.lock does not pin torch"
    version = Version(entries["torch"][0])
    assert version.local == "cpu", f"torch is locked at {version}, not a +cpu build"
    cuda = sorted(name for name in entries if name.startswith("nvidia-") or name.startswith("triton"))
    assert not cuda, f"CUDA packages in requirements.lock: {cuda}"


@pytest.mark.skipif(not TORCH_WHEEL.exists(), reason=f"no {TORCH_WHEEL} on this machine")
def test_the_locked_torch_hash_is_the_wheel_on_disk():
    import hashlib

    digest = hashlib.sha256()
    with TORCH_WHEEL.open("rb") as wheel:
        for block in iter(lambda: wheel.read(1 << 20), b""):
            digest.update(block)
    version, hashes = lock_entries()["torch"]
    assert version == "2.13.0+cpu"
    assert f"--hash=sha256:{digest.hexdigest()}" in hashes


def test_the_lock_satisfies_pyproject():
    locked = locked_versions()
    unmet = {}
    for requirement in direct_requirements() + build_requirements():
        name = canonicalize_name(requirement.name)
        if requirement.marker is not None and not any(
            requirement.marker.evaluate({"extra": extra}) for extra in LOCKED_EXTRAS
        ):
            continue
        if name not in locked:
            unmet[name] = f"{requirement} is not in requirements.lock (run `make lock`)"
        elif not requirement.specifier.contains(locked[name], prereleases=True):
            unmet[name] = f"locked {locked[name]} does not satisfy {requirement}"
    assert not unmet, unmet


def test_pyproject_lower_bounds_are_the_locked_minor():
    """A range starts at the release that was tested: the major.minor of the locked version."""
    locked = locked_versions()
    wrong = {}
    for requirement in direct_requirements():
        name = canonicalize_name(requirement.name)
        if name not in locked:
            continue  # reported by test_the_lock_satisfies_pyproject
        release = locked[name].release
        tested = Version(f"{release[0]}.{release[1] if len(release) > 1 else 0}")
        lower = [Version(spec.version) for spec in requirement.specifier if spec.operator == ">="]
        if lower != [tested]:
            wrong[name] = f"{requirement}: lower bound should be >={tested} (locked {locked[name]})"
    assert not wrong, f"raise the pyproject ranges to what the lock tested: {wrong}"


def test_the_lock_is_compiled_with_the_extras_the_tests_check():
    lock_recipe = MAKEFILE.read_text().split("\nlock:", 1)[1].split("\n\n", 1)[0]
    compiled = re.findall(r"--extra (\S+)", lock_recipe)
    assert sorted(compiled) == sorted(LOCKED_EXTRAS), f"make lock compiles extras {compiled}, the tests check {LOCKED_EXTRAS}"
    assert "ray" in lock_entries(), "requirements.lock does not pin ray (the cluster extra)"
