"""Package discovery that pyproject.toml cannot express: the folder plugins/ is the package filterkit_plugins."""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["filterkit", "filterkit.*"])
    + ["filterkit_plugins" + p.removeprefix("plugins") for p in find_packages(include=["plugins", "plugins.*"])],
    package_dir={"filterkit_plugins": "plugins"},
)
