"""Where the repository lies, for tests at any depth under tests/."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
