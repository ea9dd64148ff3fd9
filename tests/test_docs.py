"""The documentation site builds with ``mkdocs build --strict`` and renders the API pages."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mkdocs_build_strict(tmp_path: Path) -> None:
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    for page in ("index.html", "environments", "design", "extending", "results", "api"):
        path = site / page if page.endswith(".html") else site / page / "index.html"
        assert path.is_file(), f"{path.relative_to(site)} was not built"
    api = (site / "api" / "index.html").read_text(encoding="utf-8")
    # mkdocstrings rendered the three packages and the docstrings of their public objects
    for name in ('id="octscan_env"', 'id="baselines"', 'id="agents"', "EnvConfig", "ConfigError"):
        assert name in api, f"{name} missing from the API page"
    assert (site / "figures" / "fig4.png").is_file()
    assert (site / "results" / "table1.json").is_file()
