#!/usr/bin/env bash
# The image's pinned versions (docker/constraints.txt) from the project's venv: the runtime dependencies of
# pyproject.toml and the viz extra, with everything they pull in, torch excluded (the Dockerfile pins it).
#   bash scripts/freeze_image.sh > docker/constraints.txt
set -euo pipefail
cd "$(dirname "$0")/.."
sed -n '1,5p' docker/constraints.txt
.venv/bin/python - <<'PY'
import importlib.metadata as md
import re
import tomllib

project = tomllib.load(open("pyproject.toml", "rb"))["project"]
roots = project["dependencies"] + project["optional-dependencies"]["viz"]


def norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def wanted(requirement: str) -> bool:
    """A dependency Linux installs: no extra, no other platform's marker."""
    if "extra ==" in requirement:
        return False
    marker = requirement.split(";", 1)[1] if ";" in requirement else ""
    return not any(f'== "{other}"' in marker for other in ("win32", "darwin", "Windows", "Darwin"))


seen: dict[str, str] = {}
stack = [re.split(r"[ ;<>=!~\[(]", r, maxsplit=1)[0] for r in roots]
while stack:
    name = norm(stack.pop())
    if name in seen:
        continue
    try:
        dist = md.distribution(name)
    except md.PackageNotFoundError:
        continue
    seen[name] = dist.version
    stack += [re.split(r"[ ;<>=!~\[(]", r, maxsplit=1)[0] for r in dist.requires or [] if wanted(r)]
for name in sorted(seen):
    if name != "torch":
        print(f"{name}=={seen[name]}")
PY
