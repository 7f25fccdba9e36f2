"""Ship the YAML layers of ``configs/`` inside the package (``coma_dist/configs``), and list the packages.

``configs/`` stays at the repository's top level, where people edit it; a plain
(non-editable) install has no checkout beside it, so the build copies the YAML files
into the wheel and ``coma_dist.config`` falls back to that copy.

The packages are every ``coma_dist.*`` one under ``coma_dist/`` plus the daemons,
``coma_dist.learner`` and ``coma_dist.workers``, whose folders stay at the top of the
checkout (``pyproject.toml``'s ``package-dir`` maps them).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import find_namespace_packages, setup
from setuptools.command.build_py import build_py


class BuildPyWithConfigs(build_py):
    def run(self) -> None:
        super().run()
        source = Path(__file__).resolve().parent / "configs"
        target = Path(self.build_lib) / "coma_dist" / "configs"
        for path in sorted(source.rglob("*.yaml")):
            dest = target / path.relative_to(source)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, dest)


PACKAGES = [p for p in find_namespace_packages(include=["coma_dist", "coma_dist.*"]) if "__pycache__" not in p]
setup(cmdclass={"build_py": BuildPyWithConfigs}, packages=[*PACKAGES, "coma_dist.learner", "coma_dist.workers"])
