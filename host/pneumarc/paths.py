"""Where pneumarc finds the project's files and keeps what it builds (README.md, "Folders").

``PNEUMARC_PROJECT``: the checkout with firmware/, sim/, shared/, tools/ (default: the one this
package sits in). ``PNEUMARC_BUILD_DIR``: built boards and images and the virtual rigs' registry
(default: ``<project>/build``). Both are read from the environment when pneumarc is imported.
"""

from __future__ import annotations

import os
from pathlib import Path

CHECKOUT = Path(__file__).resolve().parents[2]  # the checkout this package sits in


def project_dir() -> Path:
    """The project checkout: ``$PNEUMARC_PROJECT``, else the checkout this package sits in."""
    value = os.environ.get("PNEUMARC_PROJECT")
    return Path(value).expanduser().resolve() if value else CHECKOUT


def build_dir() -> Path:
    """Where builds and state go: ``$PNEUMARC_BUILD_DIR``, else ``build/`` in the project."""
    value = os.environ.get("PNEUMARC_BUILD_DIR")
    return Path(value).expanduser().resolve() if value else project_dir() / "build"


REPO = project_dir()
BUILD = build_dir()
SHARED = REPO / "shared"
WIRE_FORMAT = SHARED / "wire_format.json"
GOLDEN_FRAMES = SHARED / "golden" / "frames.tsv"
