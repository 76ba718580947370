"""Where the project's shared definitions live (the repository's shared/ folder)."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO / "shared"
WIRE_FORMAT = SHARED / "wire_format.json"
GOLDEN_FRAMES = SHARED / "golden" / "frames.tsv"
