"""Build hook: the repository's arenas/ and missions/ go into the wheel as package data.

They stay at the repository root (the paths README, docs and tests use); at build time they
are copied to imavctl/arenas and imavctl/missions, where imavctl/bundled.py finds them.
All other metadata is in pyproject.toml.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
BUNDLED = {"arenas": "*.toml", "missions": "*.imav"}


class BuildWithBundled(build_py):
    """build_py that also copies the bundled arenas and missions into the package."""

    def run(self) -> None:
        super().run()
        if self.editable_mode:  # an editable install reads them from the checkout
            return
        for folder, pattern in BUNDLED.items():
            target = Path(self.build_lib) / "imavctl" / folder
            target.mkdir(parents=True, exist_ok=True)
            for source in sorted((HERE / folder).glob(pattern)):
                shutil.copyfile(source, target / source.name)


setup(cmdclass={"build_py": BuildWithBundled})
