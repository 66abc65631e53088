"""Package discovery that pyproject.toml cannot express: the folder plugins/ is the package filterkit_plugins, the
folder recipes/ the package filterkit_recipes (its YAML files as package data)."""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["filterkit", "filterkit.*"])
    + ["filterkit_plugins" + p.removeprefix("plugins") for p in find_packages(include=["plugins", "plugins.*"])]
    + ["filterkit_recipes"],
    package_dir={"filterkit_plugins": "plugins", "filterkit_recipes": "recipes"},
    package_data={"filterkit_recipes": ["*/*.yaml", "*/*/*.yaml"]},
)
