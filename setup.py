"""Package layout: the top-level folders installed as one import package, ``herdsman``.

``config/`` becomes ``herdsman.config``, and so on, so that site-packages gets no generic
top-level names (``config``, ``controller``, ``drivers``). Everything else about the
distribution is in pyproject.toml; only the package list is computed here, from the
folders, so that a new subpackage cannot be left out of the wheel.
"""

from setuptools import find_packages, setup

FOLDERS = ("config", "controller", "drivers", "sim_backend", "service")

setup(
    packages=["herdsman"]
    + [f"herdsman.{name}" for name in find_packages(include=[f"{f}*" for f in FOLDERS])],
    package_dir={"herdsman": "herdsman"} | {f"herdsman.{f}": f for f in FOLDERS},
)
