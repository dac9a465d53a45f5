"""mkdocs hook (mkdocs.yml ``hooks:``): adds the pages docs/gen_pages.py writes from the code.

They exist only in the build (no file under docs/ to go stale): the scenes page from the scene files
and the section validators, the command-line page from the argparse parsers.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from mkdocs.structure.files import File

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import gen_pages  # noqa: E402 - after its folder is on the path


def on_files(files, config):
    for path, text in gen_pages.pages().items():
        files.append(File.generated(config, path, content=text))
    return files
