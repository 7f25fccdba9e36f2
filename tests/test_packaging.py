"""A plain (non-editable) install finds the YAML layers and bundled experiments without a checkout, and
installs the daemons inside the package (``coma_dist.learner``, ``coma_dist.workers``), never as top-level
``learner`` / ``workers`` modules."""

from __future__ import annotations

import configparser
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import json, sys
# hide the editable install of the checkout, so only the unpacked wheel can be imported
sys.meta_path = [f for f in sys.meta_path if "__editable__" not in str(getattr(f, "__module__", ""))]
sys.path.insert(0, sys.argv[1])
import coma_dist.config as c
from coma_dist.loader import load_config
cfg = load_config("configs/3m.yaml", ["algo=de_coma"])
import contextlib, importlib.util, io
daemons = {}
for name in ("coma_dist.learner.cli", "coma_dist.workers.cli"):
    mod = importlib.import_module(name)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            mod.main(["--help"])
    except SystemExit as exc:
        daemons[name] = [mod.__file__, exc.code]
print(json.dumps({"module": c.__file__, "config_dir": str(c.CONFIG_DIR),
                  "epsilon_finish": cfg.exploration.epsilon_finish, "map": cfg.env.map, "daemons": daemons,
                  "top_level": [n for n in ("learner", "workers") if importlib.util.find_spec(n) is not None]}))
"""


def test_wheel_ships_the_config_layers_and_a_plain_install_uses_them(tmp_path):
    source = tmp_path / "src"  # a copy, so the build leaves no build/ folder in the checkout
    skip = shutil.ignore_patterns("__pycache__", "*.egg-info")
    source.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy(ROOT / name, source / name)
    for name in ("coma_dist", "workers", "learner", "configs"):
        shutil.copytree(ROOT / name, source / name, ignore=skip)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(source),
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path / "dist"),
        ],
        check=True,
        cwd=tmp_path,
    )
    wheel = next((tmp_path / "dist").glob("coma_dist-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    shipped = {n for n in names if n.startswith("coma_dist/configs/")}
    expected = {"coma_dist/configs/" + str(p.relative_to(ROOT / "configs")) for p in (ROOT / "configs").rglob("*.yaml")}
    assert expected and expected <= shipped
    assert {n.split("/")[0] for n in names} == {"coma_dist", "coma_dist-0.1.0.dist-info"}  # no top-level daemons
    assert {"coma_dist/learner/service.py", "coma_dist/workers/worker.py"} <= set(names)
    entry = configparser.ConfigParser()
    entry.read_string(zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("entry_points.txt"))).decode())
    assert dict(entry["console_scripts"]) == {
        "coma": "coma_dist.cli:main",
        "coma-learner": "coma_dist.learner.cli:main",
        "coma-worker": "coma_dist.workers.cli:main",
    }
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    out = subprocess.run(
        [sys.executable, "-c", PROBE, str(site)],
        cwd=tmp_path,
        check=True,
        env=_without_checkout(),
        capture_output=True,
        text=True,
    ).stdout
    got = json.loads(out)
    assert got["module"].startswith(str(site))
    assert got["config_dir"] == str(site / "coma_dist" / "configs")
    assert got["epsilon_finish"] == 0.05  # configs/algs/de_coma.yaml (the dataclass default is 0.02)
    assert got["map"] == "3m"
    assert got["daemons"] == {
        name: [str(site / "coma_dist" / folder / "cli.py"), 0]
        for name, folder in (("coma_dist.learner.cli", "learner"), ("coma_dist.workers.cli", "workers"))
    }
    assert got["top_level"] == []  # no `learner` or `workers` module: neither from the wheel nor elsewhere


def _without_checkout() -> dict:
    """The environment without a PYTHONPATH that could put the checkout's top-level folders on sys.path."""
    import os

    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


INSTALLED = """
import importlib.util, json
print(json.dumps({n: getattr(importlib.util.find_spec(n), "origin", None)
                  for n in ("coma_dist.learner.cli", "coma_dist.workers.cli", "learner", "workers")}))
"""


def test_this_install_has_the_daemons_inside_the_package_and_their_commands(tmp_path):
    """The environment the suite runs in (CI: the editable install of scripts/bootstrap.sh) maps learner/ and
    workers/ to coma_dist.learner / coma_dist.workers; outside the checkout no top-level learner or workers."""
    out = subprocess.run(
        [sys.executable, "-c", INSTALLED],
        cwd=tmp_path,
        env=_without_checkout(),
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    got = json.loads(out)
    assert got["learner"] is None and got["workers"] is None
    assert Path(got["coma_dist.learner.cli"]).parts[-2:] in {("learner", "cli.py")}
    assert Path(got["coma_dist.workers.cli"]).parts[-2:] in {("workers", "cli.py")}
    bin_dir = Path(sys.executable).parent
    for command in ("coma", "coma-learner", "coma-worker"):
        run = subprocess.run(
            [str(bin_dir / command), "--help"],
            cwd=tmp_path,
            env=_without_checkout(),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert run.returncode == 0 and run.stdout.startswith(f"usage: {command}"), (command, run.stderr[-2000:])
