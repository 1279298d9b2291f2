"""Every package's public surface (``__all__``) resolves, lazily, to what its module defines."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

PACKAGES = ("bridge", "planner", "ground_station", "sim_vehicle", "panelnav")


@pytest.mark.parametrize("name", PACKAGES)
def test_every_exported_name_resolves_and_is_listed_once(name):
    package = importlib.import_module(name)
    exported = package.__all__
    assert exported and len(set(exported)) == len(exported)
    for member in exported:
        value = getattr(package, member)
        assert getattr(value, "__module__", name).split(".")[0] == name or not callable(value)
        assert member in dir(package)
    with pytest.raises(AttributeError):
        _ = package.no_such_member


def test_importing_a_package_does_not_import_its_heavy_modules():
    code = ("import sys, bridge, ground_station, sim_vehicle, panelnav; "
            "print(sorted(m for m in ('zenoh', 'numba', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
