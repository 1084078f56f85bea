"""Where the project's own files live (configs, the robot description, shipped models)."""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIGS = REPO_ROOT / "configs"
TASKS = CONFIGS / "tasks"
MODELS = REPO_ROOT / "models"
DATA = REPO_ROOT / "data"
