"""The software version recorded in every episode: package version + git commit if known."""

import subprocess
from importlib.metadata import PackageNotFoundError, version

from hw_core.paths import REPO_ROOT


def software_version() -> str:
    try:
        v = version("hapticworld")
    except PackageNotFoundError:
        v = "0+unknown"
    try:
        commit = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, timeout=2).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"{v}+g{commit}" if commit else v
