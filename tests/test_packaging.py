"""What `pip install .` installs: the `gpp` script's target and every top-level package.

Tests run the CLI as `python -m cli` from the checkout, which cannot see a wrong script
target or a package left out of the wheel (a fresh-venv `gpp up` once failed on both)."""

import importlib
import tomllib
from fnmatch import fnmatch
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_gpp_script_names_a_callable_main():
    target = PROJECT["project"]["scripts"]["gpp"]
    module, _, attr = target.partition(":")
    assert callable(getattr(importlib.import_module(module), attr)), target


def test_every_top_level_package_is_installed():
    include = PROJECT["tool"]["setuptools"]["packages"]["find"]["include"]
    packages = sorted(p.parent.name for p in ROOT.glob("*/__init__.py"))
    missing = [p for p in packages if not any(fnmatch(p, pat) for pat in include)]
    assert not missing, f"packages not in the wheel: {missing}"
    script_pkg = PROJECT["project"]["scripts"]["gpp"].split(".")[0]
    assert script_pkg in packages


def test_the_package_version_is_the_projects():
    import gpp

    assert gpp.VERSION == PROJECT["project"]["version"]
