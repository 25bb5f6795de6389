"""Package list for setuptools: the user's top-level folders, found with their sub-packages, under ``l2m``.

Everything else about the project is in pyproject.toml; only the list of packages
needs code, because ``[tool.setuptools.packages.find]`` cannot map ``sim/`` onto
``l2m.sim``.
"""

from setuptools import find_packages, setup

FOLDERS = ("sim", "datasets", "models", "pipeline")

packages = ["l2m"] + [f"l2m.{folder}" for folder in FOLDERS]
packages += [f"l2m.{name}" for name in find_packages(include=[f"{folder}.*" for folder in FOLDERS])]
setup(packages=packages)
