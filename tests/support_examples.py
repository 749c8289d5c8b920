"""The example plugin packages under ``examples/``, installed the way a user installs them."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_python(
    args: list[str], env: dict[str, str], cwd: Path | None = None
) -> subprocess.CompletedProcess:
    """``python ARGS`` in a subprocess with ``env``, output captured."""
    return subprocess.run(
        [sys.executable, *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=300
    )


def install_examples(root: Path, *names: str) -> dict[str, str]:
    """Install the example packages ``names`` into ``root/site``; the environment that sees them.

    Each is built from a copy under ``root/<name>`` (an in-tree build would leave
    build/ and *.egg-info in the repository), with no build isolation and no
    index: setuptools comes from this environment and nothing is fetched.
    """
    sources = []
    for name in names:
        source = root / name
        shutil.copytree(
            EXAMPLES / name,
            source,
            ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__", ".ruff_cache"),
        )
        sources.append(str(source))
    site = root / "site"
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "NOVELMAP_DISABLE_PLUGIN_AUTOLOAD")
    }
    install = run_python(
        ["-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
         "--no-cache-dir", "--disable-pip-version-check", "--quiet",
         "--target", str(site), *sources],
        env,
    )  # fmt: skip
    assert install.returncode == 0, install.stdout + install.stderr
    return {**env, "PYTHONPATH": str(site)}
